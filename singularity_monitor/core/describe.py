"""What a URDF holds, for a new arm: its link tree, its movable serial chains with suggested
base/tip pairs, and settings for the monitor that fit the chain (the ``describe`` command).

A suggested chain ends at a leaf link (a tool frame, a foot) and starts at the deepest link
above its moving joints where the tree splits into two or more moving branches (PR2's
torso_lift_link, a quadruped's base), or at the root, moved down through fixed joints. A split
into moving fingers (a gripper) also ends a chain: the arm without its fingers. Each suggestion
is extracted with :meth:`Robot.chain`, the loader every command uses, so a pair listed here is
one the monitor accepts.

The suggested settings follow docs/core.md, "Choosing lambda_0 and the scale": ``length_scale``
about the arm's reach (the sum of its link offsets, plus prismatic travel), so lengths are in
units of the arm and the paper's lambda_0 = 0.01 means the same on a small and a large arm; task
rows that the chain can span (six rows need six joints: J J^T of eq. 5 is rank-deficient
otherwise, with lambda_min = 0 everywhere).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from singularity_monitor.core.chain import Chain
from singularity_monitor.core.defaults import DEFAULT_LAMBDA_0
from singularity_monitor.core.urdf import Robot, UrdfError

__all__ = ["ChainSuggestion", "Description", "JointRow", "Settings", "describe",
           "suggest_settings"]

_MOVING = ("revolute", "continuous", "prismatic")
#: joint names of a gripper's jaws or fingers (ranked after the arm without them)
_GRIPPER_WORDS = ("gripper", "finger", "jaw")
#: tip names preferred among leaves fixed to the same last link (a tool frame over a LED frame)
_TOOL_WORDS = ("tool", "tcp", "ee", "end_effector", "eef", "flange", "tip", "foot", "grasp")


@dataclass(frozen=True)
class JointRow:
    """One joint of the URDF, as describe lists it."""

    name: str
    type: str
    parent: str
    child: str
    lower: float
    upper: float
    velocity: float
    mimic: bool


@dataclass(frozen=True)
class Settings:
    """Monitor settings that fit one chain: each accepted by MarginSettings (the test checks)."""

    rows: str
    reference: str
    lambda_0: float
    length_scale: float
    why: str  # one line for the user: why these rows and this scale


@dataclass(frozen=True)
class ChainSuggestion:
    """A movable serial chain, base to tip, with its joints, reach and suggested settings."""

    base_link: str
    tip_link: str
    joints: tuple[str, ...]
    types: tuple[str, ...]
    reach: float  # m: sum of link offsets first joint -> tip at q = 0, plus prismatic travel
    settings: Settings
    other_tips: tuple[str, ...] = ()  # leaves fixed to the same last link (same J up to the tip)


@dataclass(frozen=True)
class Description:
    """A URDF summarised for a new user."""

    robot_name: str
    roots: tuple[str, ...]
    children: dict[str, tuple[str, ...]]  # link -> joint names whose parent it is
    joints: dict[str, JointRow]
    chains: tuple[ChainSuggestion, ...]  # longest first
    refused: tuple[str, ...] = field(default=())  # candidate pairs the loader refused, and why


def reach(chain: Chain) -> float:
    """Sum of the link offsets from the first joint to the tip at q = 0 (the distances between
    successive joint origins, then to the tip), plus each prismatic joint's travel: an upper
    bound on how far the tip gets from the first joint, the L of docs/core.md's table ("reach ~
    sum of link offsets", as bench/lambda_scale_table.py computes it)."""
    points = [chain.frames[i][:3, 3] for i in range(chain.n)] + [chain.tip[:3, 3]]
    total = float(sum(np.linalg.norm(b - a) for a, b in zip(points[:-1], points[1:])))
    for joint in chain.joints:
        if joint.type == "prismatic" and math.isfinite(joint.upper - joint.lower):
            total += joint.upper - joint.lower
    return total


def _round2(value: float) -> float:
    """Two significant digits: a scale to type, not a computed constant."""
    if value <= 0 or not math.isfinite(value):
        return 1.0
    return float(f"{value:.2g}")


def suggest_settings(chain: Chain) -> Settings:
    """Rows, reference, lambda_0 and length_scale that fit ``chain`` (docs/core.md's recipe).

    Six or more joints: the paper's full 6-row spatial J. Three to five: the tool point's
    velocity (rows=translation, which needs reference=end_effector: a spatial J's linear rows
    are the velocity of the point at the base origin). Fewer than three: no row choice has full
    rank, which ``why`` says."""
    length = _round2(reach(chain))
    n = chain.n
    if n >= 6:
        rows, reference = "full", "spatial"
        why = f"{n} joints span the 6 rows of J (the paper's set-up)"
    elif n >= 3:
        rows, reference = "translation", "end_effector"
        why = (f"{n} joints cannot span 6 rows (J J^T would be singular everywhere): the 3 rows "
               "of the tool point's velocity, which need reference=end_effector")
    else:
        rows, reference = "translation", "end_effector"
        why = (f"{n} joints span no 3-row task: lambda_min is 0 everywhere (always singular); "
               "monitor a longer chain")
    why += f"; length_scale {length:g} m ~ the chain's reach, so lambda_0 means the same on any arm"
    return Settings(rows=rows, reference=reference, lambda_0=DEFAULT_LAMBDA_0,
                    length_scale=length, why=why)


def _is_gripper(joint: str) -> bool:
    """A gripper's or a hand's finger joint, by its name: not part of the arm's chain."""
    name = joint.lower()
    return any(word in name for word in _GRIPPER_WORDS)


def _tool_rank(link: str) -> int:
    """Position of the first tool word in ``link`` (len(_TOOL_WORDS) for none): 'tool0' before
    'ee_link', any tool frame before a camera frame."""
    name = link.lower()
    return next((k for k, word in enumerate(_TOOL_WORDS) if word in name), len(_TOOL_WORDS))


def _joint_rows(robot: Robot) -> dict[str, JointRow]:
    return {j.name: JointRow(name=j.name, type=j.type, parent=j.parent, child=j.child,
                             lower=j.lower, upper=j.upper, velocity=j.velocity, mimic=j.mimic)
            for j in robot.joints.values()}


def describe(robot: Robot) -> Description:
    """The tree, the joints and the suggested chains of ``robot`` (longest first)."""
    children: dict[str, list[str]] = {link: [] for link in robot.links}
    for joint in robot.joints.values():
        children.setdefault(joint.parent, []).append(joint.name)
    roots = sorted(link for link in children if link not in robot.by_child)

    # links top-down from the roots, then "a moving joint below" bottom-up (no recursion: a
    # deep tree is fine; a link in a cycle is never reached and counts as not moving)
    order, stack = [], list(roots)
    while stack:
        link = stack.pop()
        order.append(link)
        stack += [robot.joints[j].child for j in children.get(link, ())]
    moves: dict[str, bool] = {}
    for link in reversed(order):
        moves[link] = any(robot.joints[j].type in _MOVING or moves.get(robot.joints[j].child, False)
                          for j in children.get(link, ()))

    def moving_branches(link: str) -> int:
        return sum(1 for j in children.get(link, ())
                   if robot.joints[j].type in _MOVING or moves.get(robot.joints[j].child, False))

    def path_to(link: str) -> list[str]:
        """Joint names from the root down to ``link``."""
        out, seen = [], set()
        while link in robot.by_child and link not in seen:
            seen.add(link)
            joint = robot.by_child[link]
            out.append(joint.name)
            link = joint.parent
        return out[::-1]

    leaves = [link for link in children if not children[link]]
    # a gripper: a link whose moving branches are all short (its fingers) ends the arm's chain
    splits = [link for link in children if moving_branches(link) >= 2]
    candidates: dict[tuple[str, ...], list[str]] = {}  # moving joints -> tips
    bases: dict[tuple[str, ...], str] = {}
    for tip in leaves + splits:
        path = path_to(tip)
        last = max((k for k, j in enumerate(path) if robot.joints[j].type in _MOVING),
                   default=None)
        if last is None:
            continue
        # the base: the deepest link above the last moving joint where the tree splits into
        # moving branches, or where a joint the chain cannot hold (floating, planar) ends
        start = 0
        for k in range(last + 1):
            joint = robot.joints[path[k]]
            if joint.type in ("floating", "planar") or (
                    k > 0 and moving_branches(joint.parent) >= 2):
                start = k + (1 if joint.type in ("floating", "planar") else 0)
        # down through fixed joints of single-child links: the frame the arm is bolted to
        while start < last and robot.joints[path[start]].type == "fixed" and \
                len(children[robot.joints[path[start]].parent]) == 1:
            start += 1
        if start > last:
            continue
        base = robot.joints[path[start]].parent
        key = tuple(j for j in path[start:last + 1] if robot.joints[j].type in _MOVING)
        candidates.setdefault(key, []).append(tip)
        bases[key] = base
        # a gripper's jaw at the end (Unitree Z1's jointGripper): the arm without it as well
        arm = key
        while arm and _is_gripper(arm[-1]):
            arm = arm[:-1]
        if arm and arm != key:
            candidates.setdefault(arm, []).append(robot.joints[key[len(arm)]].parent)
            bases[arm] = base

    chains: list[ChainSuggestion] = []
    refused: list[str] = []
    for key, tips in candidates.items():
        tips = sorted(set(tips), key=lambda t: (_tool_rank(t), t not in leaves, t))
        base = bases[key]
        try:
            chain = robot.chain(base, tips[0])
        except UrdfError as exc:
            refused.append(f"{base} -> {tips[0]}: {exc}")
            continue
        chains.append(ChainSuggestion(
            base_link=base, tip_link=tips[0], joints=tuple(chain.names),
            types=tuple(j.type for j in chain.joints), reach=reach(chain),
            settings=suggest_settings(chain), other_tips=tuple(tips[1:])))
    # most arm joints first (a gripper's jaw does not count), then the chain without the jaw;
    # among equals the longest reach (an arm before a hand's fingers)
    chains.sort(key=lambda c: (-sum(not _is_gripper(j) for j in c.joints),
                               sum(_is_gripper(j) for j in c.joints), -round(c.reach, 6),
                               c.base_link, c.tip_link))
    return Description(robot_name=robot.name, roots=tuple(roots),
                       children={k: tuple(v) for k, v in sorted(children.items())},
                       joints=_joint_rows(robot), chains=tuple(chains), refused=tuple(refused))
