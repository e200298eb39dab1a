"""Safe URDF loading and serial-chain extraction.

A ``robot_description`` string arrives from the network, so the parser never expands entities:
any DOCTYPE, entity declaration or processing of external references is refused before a tree is
built. Every refusal raises :class:`UrdfError` with a one-line message that names the problem.

Every number the chain uses is checked against a physical range before it is used (a value
outside it is a broken or hostile URDF, and would give a wrong margin or no margin at all):

* origin ``xyz``: finite, each component within +-MAX_LENGTH_M (10 km);
* origin ``rpy``: finite, each component within +-MAX_ANGLE_RAD (100 rad);
* joint ``axis``: finite and not zero; normalised after scaling by its largest component, so
  ``0 1e308 1e308`` is the unit vector of ``0 1 1`` (no overflow to inf and then to 0);
* ``<limit>``: ``lower``/``upper`` finite where given, within +-MAX_LIMIT (1e16 rad or m: SDF
  converters write +-1e16 for "unlimited") and lower <= upper; ``velocity`` finite,
  0 <= velocity <= MAX_VELOCITY (1e6 rad/s or m/s).

Numbers are decimal literals as urdfdom reads them (``1.5``, ``-2e-3``); ``nan``, ``inf``,
hexadecimal, ``1_000`` and non-ASCII digits (``١٠``) are refused (:func:`parse_number`).
A file is read only if it is a regular file of at most
MAX_URDF_BYTES (:func:`~singularity_monitor.core.files.read_regular_file`).
"""
from __future__ import annotations

import math
import os
import re
import xml.etree.ElementTree as ET
import xml.parsers.expat
from dataclasses import dataclass, field
from typing import NoReturn

import numpy as np

from singularity_monitor.core.chain import Chain, JointInfo, check_joint_count, closest_names
from singularity_monitor.core.files import FileRefused, read_regular_file
from singularity_monitor.core.lie import rpy_matrix, transform
from singularity_monitor.errors import UrdfError

#: Largest URDF accepted, in bytes (the full PR2 description is about 0.4 MB).
MAX_URDF_BYTES = 10 * 1024 * 1024
#: Largest |x|, |y|, |z| of a joint origin, in m.
MAX_LENGTH_M = 1e4
#: Largest |roll|, |pitch|, |yaw| of a joint origin, in rad.
MAX_ANGLE_RAD = 100.0
#: Largest |lower|, |upper| of a joint limit (rad or m). URDFs converted from SDF write
#: +-1e16 for "unlimited" (example-robot-data's iris rotors), so that much is accepted.
MAX_LIMIT = 1e16
#: Largest joint velocity limit (rad/s or m/s).
MAX_VELOCITY = 1e6
#: a decimal literal as urdfdom reads one (C locale): ASCII digits only (``\d`` would take
#: Arabic-Indic and other Unicode digits, which Python's float() reads and urdfdom refuses)
_NUMBER = re.compile(r"[+-]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][+-]?[0-9]+)?")

_MOVING = ("revolute", "continuous", "prismatic")
_REFUSED = ("floating", "planar")


@dataclass
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    origin: np.ndarray  # 4x4 parent link -> joint frame at q = 0
    axis: np.ndarray
    lower: float = -math.inf
    upper: float = math.inf
    velocity: float = math.inf
    mimic: bool = False


@dataclass
class Robot:
    """The parts of a URDF this package uses: robot name, links and joints by child link."""

    name: str
    links: set[str]
    joints: dict[str, _Joint] = field(default_factory=dict)  # by joint name
    by_child: dict[str, _Joint] = field(default_factory=dict)

    def chain(self, base_link: str, tip_link: str) -> Chain:
        """The serial chain from ``base_link`` to ``tip_link`` (fixed joints folded in)."""
        return _extract_chain(self, base_link, tip_link)


def _parse_xml(text: str | bytes) -> ET.Element:
    """Parse XML with expat, refusing DTDs and entities outright (no expansion, ever)."""
    data = text.encode("utf-8") if isinstance(text, str) else bytes(text)
    if len(data) > MAX_URDF_BYTES:
        raise UrdfError(f"URDF is {len(data)} bytes, over the {MAX_URDF_BYTES}-byte limit")
    if not data.strip():
        raise UrdfError("URDF is empty")
    builder = ET.TreeBuilder()
    parser = xml.parsers.expat.ParserCreate()

    def refuse_doctype(*_args: object) -> NoReturn:
        raise UrdfError("URDF contains a DOCTYPE declaration; DTDs and entities are refused")

    def refuse_entity(*_args: object) -> NoReturn:
        raise UrdfError("URDF declares an entity; entities are refused")

    parser.StartDoctypeDeclHandler = refuse_doctype
    parser.EntityDeclHandler = refuse_entity
    parser.UnparsedEntityDeclHandler = refuse_entity
    parser.ExternalEntityRefHandler = lambda *a: refuse_entity()
    parser.StartElementHandler = lambda tag, attrs: builder.start(tag, attrs)
    parser.EndElementHandler = lambda tag: builder.end(tag)
    parser.CharacterDataHandler = builder.data
    try:
        parser.Parse(data, True)
    except xml.parsers.expat.ExpatError as exc:
        raise UrdfError(f"URDF is not well-formed XML: {xml.parsers.expat.ErrorString(exc.code)} "
                        f"at line {exc.lineno}, column {exc.offset}") from None
    except (LookupError, ValueError) as exc:  # e.g. <?xml encoding="ttf-8"?>: unknown encoding
        raise UrdfError(f"URDF cannot be decoded: {exc}".splitlines()[0]) from None
    return builder.close()


def parse_number(text: str) -> float:
    """A decimal literal (urdfdom's syntax) as a float; ValueError for anything else. The one
    number rule of the package: URDF values and command-line numbers
    (:mod:`singularity_monitor.commands.argtypes`) follow it."""
    if not _NUMBER.fullmatch(text):
        raise ValueError(text)
    return float(text)



def _floats(text: str | None, count: int, what: str, default: tuple[float, ...],
            bound: float | None = None, unit: str = "") -> np.ndarray:
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = [parse_number(v) for v in text.split()]
    except ValueError:
        raise UrdfError(f"{what}: {text[:80]!r} is not {count} finite numbers") from None
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise UrdfError(f"{what}: {text[:80]!r} is not {count} finite numbers")
    if bound is not None and any(abs(v) > bound for v in values):
        raise UrdfError(f"{what}: {text[:80]!r} is outside the physical range "
                        f"+-{bound:g} {unit}".rstrip())
    return np.array(values, dtype=float)


def _attr_float(elem: ET.Element | None, key: str, default: float, what: str,
                lower: float = -math.inf, upper: float = math.inf, unit: str = "") -> float:
    raw = None if elem is None else elem.get(key)
    if raw is None:
        return default
    text = raw.strip()
    try:
        value = parse_number(text)
    except ValueError:
        raise UrdfError(f"{what}: {key}={text[:80]!r} is not a number (a finite decimal)") \
            from None
    if not lower <= value <= upper:
        raise UrdfError(f"{what}: {key}={text[:80]!r} is outside the physical range "
                        f"[{lower:g}, {upper:g}] {unit}".rstrip())
    return value


def unit_axis(axis: np.ndarray, what: str = "the joint") -> np.ndarray:
    """``axis`` / |axis|, computed without overflow or underflow: scaled by its largest
    component first. UrdfError for a zero or non-finite axis."""
    axis = np.asarray(axis, dtype=float)
    if not np.isfinite(axis).all():
        raise UrdfError(f"{what} has a non-finite axis")
    scale = float(np.max(np.abs(axis)))
    if scale == 0.0:
        raise UrdfError(f"{what} has a zero axis")
    scaled = axis / scale  # largest component is +-1: the norm is in [1, sqrt(3)]
    return scaled / float(np.linalg.norm(scaled))


def parse_urdf(text: str | bytes) -> Robot:
    """Parse URDF XML text into a :class:`Robot`. Raises :class:`UrdfError`."""
    root = _parse_xml(text)
    if root.tag != "robot":
        raise UrdfError(f"root element is <{root.tag}>, not <robot>")
    robot = Robot(name=root.get("name", ""),
                  links={e.get("name", "") for e in root.findall("link")})
    for elem in root.findall("joint"):
        name = elem.get("name")
        jtype = elem.get("type")
        if not name or not jtype:
            raise UrdfError("a <joint> lacks its name or type attribute")
        parent, child = elem.find("parent"), elem.find("child")
        parent_link = None if parent is None else parent.get("link")
        child_link = None if child is None else child.get("link")
        if not parent_link or not child_link:
            raise UrdfError(f"joint {name!r} lacks <parent link=...> or <child link=...>")
        origin = elem.find("origin")
        xyz = _floats(None if origin is None else origin.get("xyz"), 3,
                      f"joint {name!r} origin xyz", (0, 0, 0), MAX_LENGTH_M, "m")
        rpy = _floats(None if origin is None else origin.get("rpy"), 3,
                      f"joint {name!r} origin rpy", (0, 0, 0), MAX_ANGLE_RAD, "rad")
        axis_el = elem.find("axis")
        axis = _floats(None if axis_el is None else axis_el.get("xyz"), 3, f"joint {name!r} axis",
                       (1, 0, 0))
        limit = elem.find("limit")
        what = f"joint {name!r} limit"
        lower = _attr_float(limit, "lower", -math.inf, what, -MAX_LIMIT, MAX_LIMIT)
        upper = _attr_float(limit, "upper", math.inf, what, -MAX_LIMIT, MAX_LIMIT)
        if jtype == "continuous":
            lower, upper = -math.inf, math.inf
        elif lower > upper:
            raise UrdfError(f"{what}: lower {lower:g} is above upper {upper:g}")
        joint = _Joint(
            name=name, type=jtype, parent=parent_link, child=child_link,
            origin=transform(rpy_matrix(*rpy), xyz), axis=axis, lower=lower, upper=upper,
            velocity=_attr_float(limit, "velocity", math.inf, what, 0.0, MAX_VELOCITY),
            mimic=elem.find("mimic") is not None,
        )
        if jtype in ("revolute", "prismatic") and limit is None:
            raise UrdfError(f"joint {name!r} is {jtype} but has no <limit>")
        if name in robot.joints:
            raise UrdfError(f"joint name {name!r} appears twice")
        if joint.child in robot.by_child:
            raise UrdfError(f"link {joint.child!r} is the child of two joints")
        robot.joints[name] = joint
        robot.by_child[joint.child] = joint
    return robot


def load_urdf(source: str | os.PathLike[str]) -> Robot:
    """Load a URDF from a file path or from an XML string (anything starting with '<', after
    white space and a byte-order mark)."""
    if isinstance(source, str):
        head = source.lstrip().lstrip("\ufeff").lstrip()
        if not head or head.startswith("<"):
            return parse_urdf(source)
        if len(source) > 4096 or any(c in source for c in "\n\r\x00"):
            raise UrdfError(f"the URDF text {source[:40]!r}... does not start with '<' (not XML) "
                            "and is not a file name")
    path = os.fspath(source)
    data = read_urdf_file(path)
    try:
        return parse_urdf(data)
    except UrdfError as exc:
        raise UrdfError(f"{path}: {exc}") from None


def is_xacro(path: str, data: bytes) -> bool:
    """A ``.xacro`` file, or a document with xacro elements or ``${...}`` / ``$(...)``
    expressions. (Many plain URDFs keep an unused ``xmlns:xacro`` declaration: they are
    parsed directly, without the slower xacro pass.)"""
    return path.endswith(".xacro") or any(m in data for m in (b"<xacro:", b"${", b"$("))


def read_urdf_file(path: str, mappings: dict[str, str] | None = None) -> bytes:
    """The URDF in the file ``path`` (a regular file of at most MAX_URDF_BYTES), expanded by
    xacro when it is a xacro file (:func:`is_xacro`), as ``xacro FILE`` would; UrdfError with
    one line naming the file when xacro cannot expand it (an undefined name, a ``$(find pkg)``
    the ament index does not know)."""
    try:
        data = read_regular_file(path, MAX_URDF_BYTES, "URDF")
    except FileRefused as exc:
        raise UrdfError(str(exc)) from None
    if not is_xacro(path, data):
        return data
    try:
        return _expand_xacro(path, mappings or {}).encode("utf-8")
    except UrdfError as exc:
        raise UrdfError(f"{path}: {exc}") from None


def _flat(exc: BaseException) -> str:
    """An exception's message on one line (xacro's span several: the error, then where)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def _expand_xacro(path: str, mappings: dict[str, str]) -> str:
    try:
        import xacro  # ROS-free (pip: xacro); imported here, only for a xacro file
    except ImportError:
        raise UrdfError("is a xacro file, and the xacro package is not installed "
                        "(pip install xacro, or apt install ros-jazzy-xacro)") from None
    try:
        return xacro.process_file(path, mappings=mappings).toxml()
    except xacro.XacroException as exc:
        cause = getattr(exc, "exc", None)
        if isinstance(cause, BaseException) and (
                type(cause).__name__ == "PackageNotFoundError"
                or (isinstance(cause, OSError) and "AMENT_PREFIX_PATH" in str(cause))):
            raise UrdfError(f"xacro cannot resolve a $(find ...): {_flat(cause)}; "
                            "$(find pkg) needs pkg in the ament index (source the workspace "
                            "that builds it, or extend AMENT_PREFIX_PATH)") from None
        raise UrdfError(f"xacro cannot expand it: {_flat(exc)}") from None
    except Exception as exc:  # noqa: BLE001 - xacro lets XML and OS errors through
        raise UrdfError(f"xacro cannot expand it: {type(exc).__name__}: {_flat(exc)}") \
            from None


def _extract_chain(robot: Robot, base_link: str, tip_link: str) -> Chain:
    for link in (base_link, tip_link):
        if link not in robot.links:
            raise UrdfError(f"link {link!r} is not in the URDF (robot {robot.name!r})"
                            f"{closest_names(link, robot.links)} (python -m singularity_monitor "
                            "describe lists its chains)")
    # Walk from the tip up to the base through the child -> joint map.
    path: list[_Joint] = []
    link = tip_link
    seen: set[str] = set()
    while link != base_link:
        joint = robot.by_child.get(link)
        if joint is None or link in seen:
            raise UrdfError(f"no chain from {base_link!r} to {tip_link!r}: {tip_link!r} does not "
                            f"descend from {base_link!r}")
        seen.add(link)
        path.append(joint)
        link = joint.parent
    path.reverse()
    # the size limit before any per-joint work (a 10,000-joint URDF is refused in milliseconds)
    check_joint_count(sum(1 for j in path if j.type in _MOVING), base_link, tip_link)

    infos: list[JointInfo] = []
    twists: list[np.ndarray] = []
    frames: list[np.ndarray] = []  # child-link frame of each moving joint at q = 0
    pose = np.eye(4)  # base -> current link frame at q = 0
    for joint in path:
        if joint.type in _REFUSED:
            raise UrdfError(f"joint {joint.name!r} is {joint.type}: only revolute, continuous, "
                            "prismatic and fixed joints are supported in the chain")
        if joint.type not in _MOVING + ("fixed",):
            raise UrdfError(f"joint {joint.name!r} has unknown type {joint.type!r}")
        if joint.mimic and joint.type != "fixed":
            raise UrdfError(f"joint {joint.name!r} mimics another joint; mimic joints in the "
                            "chain are not supported")
        pose = pose @ joint.origin
        if joint.type == "fixed":
            continue
        # unit axis in base coordinates, as urdfdom (normalised without overflow)
        axis = pose[:3, :3] @ unit_axis(joint.axis, f"joint {joint.name!r}")
        point = pose[:3, 3]
        if joint.type == "prismatic":
            twist = np.concatenate([axis, np.zeros(3)])
        else:  # revolute / continuous: nu = -omega x q (eq. 2's twist of a zero-pitch screw)
            twist = np.concatenate([-np.cross(axis, point), axis])
        twists.append(twist)
        frames.append(pose.copy())
        infos.append(JointInfo(
            name=joint.name, type=joint.type, child_link=joint.child,
            lower=joint.lower, upper=joint.upper, velocity=joint.velocity,
        ))
    if not infos:
        raise UrdfError(f"the chain from {base_link!r} to {tip_link!r} has no moving joint")
    return Chain(
        robot_name=robot.name, base_link=base_link, tip_link=tip_link, joints=tuple(infos),
        twists=np.array(twists), frames=np.array(frames), tip=pose.copy(),
    )


__all__ = ["MAX_ANGLE_RAD", "MAX_LENGTH_M", "MAX_LIMIT", "MAX_URDF_BYTES", "MAX_VELOCITY", "Robot",
           "UrdfError", "is_xacro", "load_urdf", "parse_number", "parse_urdf", "read_urdf_file",
           "unit_axis"]
