"""The serial chain the margins are computed on: joint metadata and twists at theta = 0."""
from __future__ import annotations

import difflib
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from singularity_monitor.core.elements import BASE, VIRTUAL_AXES, virtual_key
from singularity_monitor.errors import ModelError

#: Most real joints between base and tip (issue 16). A model's tables grow as E^2 with its
#: E = 7 n + 6 elements (joints plus the virtual joints of every uncertainty location): at 100
#: joints one model takes under 1 s and about 40 MB to build (bench/bench_model_size.py, the
#: table in docs/reliability.md "Model size"); 300 took 5 s and 280 MB. Checked when the chain
#: is built, before any table of the model exists.
MAX_CHAIN_JOINTS = 100


def check_joint_count(count: int, base_link: str, tip_link: str) -> None:
    """ModelError (one line) if a chain of ``count`` real joints is over MAX_CHAIN_JOINTS."""
    if count > MAX_CHAIN_JOINTS:
        raise ModelError(f"the chain from {base_link!r} to {tip_link!r} has {count} moving "
                         f"joints, over the limit of {MAX_CHAIN_JOINTS} "
                         "(docs/reliability.md, Model size)")


def closest_names(name: str, known: Iterable[str], count: int = 3) -> str:
    """``"; closest: 'a', 'b'"`` (difflib's closest of ``known``), or ``"; it has: ..."`` with
    the first few names when none is close: the one rule of every "is not in the URDF" message,
    so a typo shows its fix."""
    names = sorted(set(known))
    close = difflib.get_close_matches(name, names, n=count, cutoff=0.6)
    if close:
        return "; closest: " + ", ".join(repr(c) for c in close)
    if not names:
        return ""
    more = f" ... ({len(names)} in all)" if len(names) > 8 else ""
    return "; it has: " + ", ".join(repr(c) for c in names[:8]) + more


@dataclass(frozen=True)
class JointInfo:
    """One moving joint of the chain, base to tip."""

    name: str
    type: str  # revolute | continuous | prismatic
    child_link: str
    lower: float = -math.inf
    upper: float = math.inf
    velocity: float = math.inf
    virtual: bool = False  # a joint of an uncertainty chain (eq. 6), not a real actuator

    @property
    def limited(self) -> bool:
        return self.type != "continuous" and math.isfinite(self.lower) and math.isfinite(self.upper)


@dataclass(frozen=True)
class Chain:
    """An open serial chain from ``base_link`` to ``tip_link``.

    ``twists[i]`` is xi_i = (nu, omega) of joint i at theta = 0 in base coordinates (the twists of
    the product of exponentials, eq. 2); ``frames[i]`` is the pose of joint i's child link at
    theta = 0 (g_{0,i}(0)), and ``tip`` the pose of tip_link at theta = 0 (g_{0,n}(0)).
    """

    robot_name: str
    base_link: str
    tip_link: str
    joints: tuple[JointInfo, ...]
    twists: np.ndarray  # (n, 6)
    frames: np.ndarray  # (n, 4, 4)
    tip: np.ndarray  # (4, 4)

    def __post_init__(self) -> None:
        check_joint_count(sum(1 for j in self.joints if not j.virtual), self.base_link,
                          self.tip_link)

    @property
    def n(self) -> int:
        return len(self.joints)

    @property
    def names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.joints])

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.joints])

    @property
    def velocity(self) -> np.ndarray:
        return np.array([j.velocity for j in self.joints])

    @property
    def is_prismatic(self) -> np.ndarray:
        return np.array([j.type == "prismatic" for j in self.joints])

    @property
    def is_real(self) -> np.ndarray:
        return np.array([not j.virtual for j in self.joints])

    @property
    def real_names(self) -> list[str]:
        return [j.name for j in self.joints if not j.virtual]

    def with_uncertainty_chain(self, location: str) -> Chain:
        """The augmented chain of eq. 16: six virtual joints tx..rz inserted at ``location``.

        Their axes are the axes of the child-link frame of the joint before the location (of
        base_link for 'base'), at alpha = 0 (Remark 5.2). Evaluated with the real joints' columns
        only, its Jacobian is the perturbed J~ of eq. 7-8 for any alpha.
        """
        from singularity_monitor.core.lie import adjoint  # local: chain.py stays dependency-light

        index = self.location_index(location)
        frame = np.eye(4) if index == 0 else self.frames[index - 1]
        unit = np.eye(6)[[0, 1, 2, 3, 4, 5]]  # tx, ty, tz (nu = e), rx, ry, rz (omega = e)
        chis = (adjoint(frame) @ unit.T).T
        names = [virtual_key(location, axis) for axis in VIRTUAL_AXES]
        virtual = tuple(JointInfo(name=name, type="prismatic" if k < 3 else "revolute",
                                  child_link=name, virtual=True)
                        for k, name in enumerate(names))
        return Chain(
            robot_name=self.robot_name, base_link=self.base_link, tip_link=self.tip_link,
            joints=self.joints[:index] + virtual + self.joints[index:],
            twists=np.concatenate([self.twists[:index], chis, self.twists[index:]]),
            frames=np.concatenate([self.frames[:index], np.repeat(frame[None], 6, axis=0),
                                   self.frames[index:]]),
            tip=self.tip,
        )

    def scaled(self, factor: float) -> Chain:
        """The same chain with every length multiplied by ``factor`` (e.g. 1 / length_scale):
        link offsets, axis positions, and the unit of prismatic motion. A prismatic joint's
        position stays in metres (its twist, the axis, is scaled), so J is the physical J with
        its linear rows multiplied by ``factor``, differentiated by the physical joints."""
        twists = self.twists * np.array([factor] * 3 + [1.0] * 3)
        frames = self.frames.copy()
        frames[:, :3, 3] *= factor
        tip = self.tip.copy()
        tip[:3, 3] *= factor
        return Chain(robot_name=self.robot_name, base_link=self.base_link,
                     tip_link=self.tip_link, joints=self.joints, twists=twists, frames=frames,
                     tip=tip)

    @property
    def locations(self) -> list[str]:
        """Every place an uncertainty chain can sit: the base, then after each real joint."""
        return [BASE] + self.real_names

    def location_index(self, location: str) -> int:
        """0 for the base, i for 'after joint i' (1-based column position along the chain,
        counting any virtual joints of an augmented chain)."""
        if location == BASE:
            return 0
        if location not in self.real_names:
            raise ModelError(f"unknown location {location!r}: use 'base' or one of the chain's "
                             f"joints {', '.join(self.real_names)}"
                             f"{closest_names(location, self.locations, 1)}")
        return self.names.index(location) + 1
