"""The elements a margin is computed for, and the small rules every consumer shares.

An *element* is one error source: a real joint of the chain (Theorem 1, eq. 9) or a virtual
joint of an uncertainty chain (Theorem 2, eq. 6 and 14) between a joint and the next link. Its
key, unit and whether it can change the Jacobian are decided here, once:

* key: the joint name, or ``"<location>/<axis>"`` for a virtual joint (``location`` is ``base``
  or the joint the uncertainty chain follows, ``axis`` one of tx ty tz rx ry rz); keys are
  unique (:func:`check_unique_keys`): a joint named like a virtual joint of the model (e.g.
  ``base/rz``, ``j1/tx``) is refused, since every output (table columns, JSON, diagnostics)
  is keyed by it;
* unit: ``m`` for prismatic joints and translation axes t*, ``rad`` otherwise (a margin, an
  exact margin and a certified radius are lengths or angles in that unit);
* ``affects_jacobian``: False for an element that provably cannot change the Jacobian of the
  selected rows, by the one rule K_e = 0 of :mod:`~singularity_monitor.core.constants`
  (``ChainConstants.cannot_change``, set by MarginModel): with the spatial reference the last
  joint and a geometry error after it (it moves only the tool frame, which no spatial twist
  depends on), with the end-effector reference the base translations, with rows = rotation
  every translation, ...
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import Enum

from singularity_monitor.errors import ModelError

__all__ = ["BASE", "Element", "ElementKind", "METRE", "RADIAN", "VIRTUAL_AXES", "axis_unit",
           "check_unique_keys", "joint_unit", "split_virtual_key", "virtual_key"]

#: Virtual-joint axes of an uncertainty chain (eq. 6), in the order of its six joints.
VIRTUAL_AXES = ("tx", "ty", "tz", "rx", "ry", "rz")
#: Location name for the uncertainty chain between base_link and the first joint.
BASE = "base"
METRE, RADIAN = "m", "rad"


class ElementKind(str, Enum):
    """A real joint (Theorem 1) or a virtual joint of an uncertainty chain (Theorem 2)."""

    JOINT = "joint"
    VIRTUAL = "virtual_joint"


def virtual_key(location: str, axis: str) -> str:
    """The key of a virtual joint: ``"<location>/<axis>"``, e.g. ``l_elbow_flex_joint/tz``."""
    return f"{location}/{axis}"


def split_virtual_key(key: str) -> tuple[str, str]:
    """(location, axis) of a virtual-joint key (the inverse of :func:`virtual_key`)."""
    location, axis = key.rsplit("/", 1)
    return location, axis


def axis_unit(axis: str) -> str:
    """``m`` for a translation axis (t*), ``rad`` for a rotation axis (r*)."""
    return METRE if axis.startswith("t") else RADIAN


def joint_unit(joint_type: str) -> str:
    """``m`` for a prismatic joint, ``rad`` for a revolute or continuous one."""
    return METRE if joint_type == "prismatic" else RADIAN


@dataclass(frozen=True)
class Element:
    """One error source with its key, unit and place in the model's outputs."""

    key: str
    kind: ElementKind
    unit: str
    location: str | None = None  # virtual joints: base or the joint the chain follows
    axis: str | None = None  # virtual joints: tx..rz
    joint_type: str | None = None  # real joints: revolute | continuous | prismatic
    affects_jacobian: bool = True

    @staticmethod
    def joint(name: str, joint_type: str) -> Element:
        return Element(name, ElementKind.JOINT, joint_unit(joint_type), joint_type=joint_type)

    @staticmethod
    def virtual(location: str, axis: str, affects_jacobian: bool = True) -> Element:
        return Element(virtual_key(location, axis), ElementKind.VIRTUAL, axis_unit(axis),
                       location=location, axis=axis, affects_jacobian=affects_jacobian)

    @property
    def is_virtual(self) -> bool:
        return self.kind is ElementKind.VIRTUAL

    @property
    def is_translation(self) -> bool:
        """A length (prismatic joint or t* axis) rather than an angle."""
        return self.unit == METRE


def check_unique_keys(elements: Sequence[Element]) -> None:
    """ModelError (one line) when two elements share a key: a joint named like a virtual joint
    of the model. Every output is keyed by element, so a shared key would give a table two
    columns of one name (Parquet readers then fail) and the JSON one key twice."""
    seen: dict[str, Element] = {}
    for e in elements:
        other = seen.setdefault(e.key, e)
        if other is e:
            continue
        virtual = e if e.is_virtual else other
        if virtual.is_virtual and not (e.is_virtual and other.is_virtual):
            raise ModelError(f"joint name {e.key!r} is also the key of the virtual joint "
                             f"{virtual.axis} at location {virtual.location!r}: rename the "
                             f"joint, or leave {virtual.location!r} out of the locations")
        raise ModelError(f"element key {e.key!r} appears twice")
