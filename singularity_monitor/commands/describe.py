"""What a URDF (or xacro file) holds, and a params file to monitor it: the link tree, the joints
with their types and limits, the movable serial chains with suggested base/tip pairs (longest
first), each chain's reach and the settings that fit it (rows, reference, lambda_0,
length_scale: docs/core.md, "Choosing lambda_0 and the scale").

Example:
  python -m singularity_monitor describe --urdf arm.urdf
  python -m singularity_monitor describe --urdf arm.urdf.xacro --params-out my_arm.yaml
  python -m singularity_monitor monitor --ros-args --params-file my_arm.yaml

The params file holds the first chain (or --base/--tip, or with --chains several) and its
settings; written with --params-out it also holds the URDF (robot_description), so the monitor
needs nothing else.
Printed, or with --no-urdf, robot_description is empty: the node then reads the
robot_description topic, as robot_state_publisher publishes it.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import textwrap
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from singularity_monitor.errors import UsageError, one_line

if TYPE_CHECKING:  # the core loads when the command runs (help stays fast)
    from singularity_monitor.core.describe import ChainSuggestion, JointRow

#: why a parameter is set so, where a user reads it (the params file describe writes and
#: config/monitor_template.yaml); every other parameter's comment is its declaration's
#: description (live/monitor_config.py)
PARAM_COMMENTS = {
    "robot_description": "URDF XML; empty: the robot_description topic (robot_state_publisher)",
    "base_link": "first link of the monitored chain: `python -m singularity_monitor describe "
                 "--urdf FILE` lists the chains",
    "tip_link": "last link of the monitored chain (the tool frame)",
    "lambda_0": "singular region D: lambda_min(J J^T) < lambda_0 (eq. 5); the paper's 0.01",
    "reference": "spatial (the paper's J) | end_effector (the tool point's velocity in base axes)",
    "rows": "full (6 rows: needs 6 or more joints) | translation (with reference end_effector: "
            "for a 3- to 5-joint chain) | rotation",
    "length_scale": "m, about the chain's reach (describe prints it): J's linear rows are "
                    "divided by it, so lambda_0 is in units of the arm and means the same on a "
                    "small and a large arm; 1.0 = the paper's metres (docs/core.md, 'Choosing "
                    "lambda_0 and the scale')",
    "locations": "[all] | [none] | [base, JOINT, ...]: where geometry errors are considered "
                 "(after JOINT; Theorem 2)",
    "joint_uncertainty": "rad (m for a prismatic joint): your joints' stated error (encoder "
                         "offset, calibration); 0 = none stated. The joint margins status "
                         "WARNs where it is not certified; the uncertainty box holds it",
    "translation_uncertainty": "m: your geometry's stated translation error (link lengths, "
                               "mounting); 0 = none stated",
    "rotation_uncertainty": "rad: your geometry's stated rotation error; 0 = none stated",
}


def _comment(spec) -> str:
    if spec.name in PARAM_COMMENTS:
        return PARAM_COMMENTS[spec.name]
    return (f"{spec.unit}: " if spec.unit else "") + spec.description


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--urdf", metavar="FILE", required=True,
                        help="URDF or xacro file (xacro resolves $(find pkg) via the ament index)")
    parser.add_argument("--base", metavar="LINK", help="the chain for the params file: its base "
                        "link (default: the first chain listed)")
    parser.add_argument("--tip", metavar="LINK", help="the chain for the params file: its tip "
                        "link (default: the first chain listed)")
    parser.add_argument("--chains", metavar="NAME=K,...",
                        help="several chains in one monitor (e.g. left=1,right=2: the chains "
                        "listed as 1 and 2, named left and right): the params file runs them "
                        "all on one joint_states (docs/monitor.md, 'Several chains')")
    parser.add_argument("--params-out", metavar="FILE", type=Path,
                        help="write the params file there (default: print it after the "
                        "description)")
    parser.add_argument("--no-urdf", action="store_true",
                        help="leave robot_description empty in the params file (the node then "
                        "reads the robot_description topic)")
    parser.add_argument("--json", action="store_true",
                        help="print the description as JSON (with the params file's text)")


def _limits(lower: float, upper: float, jtype: str) -> str:
    if jtype == "fixed":
        return ""
    if jtype == "continuous" or not (math.isfinite(lower) and math.isfinite(upper)):
        return "unlimited"
    unit = "m" if jtype == "prismatic" else "rad"
    return f"[{lower:.4g}, {upper:.4g}] {unit}"


def _scalar(value: object) -> str:
    """One YAML flow scalar or sequence (JSON is YAML: strings quoted, numbers as they are)."""
    if isinstance(value, float):
        return repr(value)
    return json.dumps(value)


def _block(text: str, indent: str) -> str:
    """``text`` as a YAML literal block (``|``) under ``indent``, or a quoted scalar where a
    literal block cannot hold it exactly (trailing spaces, tabs, a leading blank line)."""
    import yaml

    lines = text.rstrip("\n").split("\n")
    literal = all(line == line.rstrip() and "\t" not in line and "\r" not in line
                  for line in lines) and lines[0].strip() != ""
    if literal:
        out = "|-\n" + "\n".join(f"{indent}{line}" if line else "" for line in lines)
        if yaml.safe_load("v: " + out.replace("\n", "\n  ")) == {"v": "\n".join(lines)}:
            return out
    return json.dumps(text)


def params_yaml(values: Mapping[str, object], header: str,
                chains: Mapping[str, Mapping[str, object]] | None = None) -> str:
    """The monitor's params file: every declared parameter (``values`` over the declaration's
    defaults) with its comment, under ``/**: ros__parameters:`` (any node name), then each
    chain's own parameters (``chains``: name -> values) nested under its name."""
    from singularity_monitor.live.monitor_config import MonitorConfig

    lines = [f"# {line}".rstrip() for line in header.splitlines()]
    lines += ["/**:", "  ros__parameters:"]
    for spec in MonitorConfig.specs():
        value = values.get(spec.name, spec.default)
        value = list(value) if isinstance(value, tuple) else value
        lines += [f"    # {line}" for line in textwrap.wrap(_comment(spec), 92)]
        if spec.name == "robot_description" and value:
            lines.append(f"    {spec.name}: {_block(str(value), '      ')}")
        else:
            lines.append(f"    {spec.name}: {_scalar(value)}")
    for name, own in (chains or {}).items():
        lines += [f"    # chain {name}: its own values (the others: the top-level ones above)",
                  f"    {name}:"]
        lines += [f"      {key}: {_scalar(value)}" for key, value in own.items()]
    return "\n".join(lines) + "\n"


TEMPLATE_HEADER = """singularity_monitor node parameters for any arm (the launch file's default).
Set base_link and tip_link (or launch with base_link:=... tip_link:=...); for a chain of 3 to 5
joints also rows: translation, reference: end_effector; and length_scale to about the arm's
reach. `python -m singularity_monitor describe --urdf FILE --params-out my_arm.yaml` writes all
of these for your URDF. The stated uncertainties are 0 (none): state your arm's own.
ros2 launch singularity_monitor monitor.launch.py params_file:=my_arm.yaml
Generated by singularity_monitor/commands/describe.py (template_text): a test checks it."""


def template_text() -> str:
    """config/monitor_template.yaml: every parameter at its declared default, chain unset."""
    return params_yaml({}, TEMPLATE_HEADER)


def _chain_values(suggestion, urdf_text: str) -> dict[str, str | float]:
    settings = suggestion.settings
    return {"robot_description": urdf_text, "base_link": suggestion.base_link,
            "tip_link": suggestion.tip_link, "lambda_0": settings.lambda_0,
            "reference": settings.reference, "rows": settings.rows,
            "length_scale": settings.length_scale}


def _pick(description, robot, base: str | None, tip: str | None):
    """The suggestion for --base/--tip (any chain the loader accepts), else the first."""
    from singularity_monitor.core.describe import ChainSuggestion, reach, suggest_settings

    if (base is None) != (tip is None):
        raise UsageError("--base and --tip go together (the chain for the params file)")
    if base is None or tip is None:  # both None (checked above)
        if not description.chains:
            raise UsageError(f"{description.robot_name!r} has no movable serial chain the "
                             "monitor can use" + "".join(f"; {r}" for r in description.refused[:1]))
        return description.chains[0]
    chain = robot.chain(base, tip)  # UrdfError naming the closest links
    return ChainSuggestion(base_link=base, tip_link=tip, joints=tuple(chain.names),
                           types=tuple(j.type for j in chain.joints), reach=reach(chain),
                           settings=suggest_settings(chain))


def _chains(spec: str, description) -> dict[str, ChainSuggestion]:
    """``--chains NAME=K,...``: the listed chain K (1-based) under each name, in order."""
    from singularity_monitor.live.chains import check_chain_names

    picked: dict[str, ChainSuggestion] = {}
    for item in spec.split(","):
        name, eq, index = item.strip().partition("=")
        if not eq or not index.strip().isdigit():
            raise UsageError(f"--chains {spec!r}: expected NAME=K,... (K: a chain's number in "
                             "the list describe prints), e.g. left=1,right=2")
        k = int(index)
        if not 1 <= k <= len(description.chains):
            raise UsageError(f"--chains: there is no chain {k} (1 to {len(description.chains)} "
                             "are listed)")
        picked[name.strip()] = description.chains[k - 1]
    try:
        check_chain_names(list(picked))
    except ValueError as exc:
        raise UsageError(f"--chains: {exc}") from None
    if len(picked) < 2:
        raise UsageError("--chains names two chains or more (one chain: --base/--tip)")
    return picked


def _chain_own(suggestion: ChainSuggestion) -> dict[str, object]:
    """A chain's own entries in a several-chain params file."""
    values = _chain_values(suggestion, "")
    return {k: v for k, v in values.items() if k != "robot_description"}


def _tree_lines(description) -> list[str]:
    """The link tree, depth-first, each link with the joint above it (type, limits)."""
    lines: list[str] = []
    stack: list[tuple[str, int, JointRow | None]] = [
        (r, 0, None) for r in reversed(description.roots)]
    while stack:
        link, depth, joint = stack.pop()
        line = "  " * depth + link
        if joint is not None:
            limits = _limits(joint.lower, joint.upper, joint.type)
            line += (f"  <- {joint.name} ({joint.type}{', mimic' if joint.mimic else ''}"
                     f"{', ' + limits if limits else ''})")
        lines.append(line)
        for name in reversed(description.children.get(link, ())):
            below = description.joints[name]
            stack.append((below.child, depth + 1, below))
    return lines


def format_text(description, chosen, params_note: str) -> str:
    n_moving = sum(j.type in ("revolute", "continuous", "prismatic")
                   for j in description.joints.values())
    lines = [f"robot {description.robot_name!r}: {len(description.children)} links, "
             f"{len(description.joints)} joints ({n_moving} moving), root "
             f"{', '.join(description.roots)}", "", "link tree (<- the joint above a link):"]
    lines += ["  " + line for line in _tree_lines(description)]
    lines += ["", "movable serial chains (longest first; --base/--tip pick one):"]
    for k, c in enumerate(description.chains, 1):
        types = ", ".join(f"{t} x{c.types.count(t)}" for t in dict.fromkeys(c.types))
        lines.append(f"  {k}. {c.base_link} -> {c.tip_link}: {len(c.joints)} joints ({types}), "
                     f"reach {c.reach:.3g} m")
        lines.append(f"     joints: {', '.join(c.joints)}")
        if c.other_tips:
            lines.append(f"     same joints, other tips: {', '.join(c.other_tips[:6])}"
                         + (" ..." if len(c.other_tips) > 6 else ""))
        s = c.settings
        lines.append(f"     settings: rows={s.rows} reference={s.reference} "
                     f"lambda_0={s.lambda_0:g} length_scale={s.length_scale:g}")
    if not description.chains:
        lines.append("  (none)")
    for refusal in description.refused:
        lines.append(f"  not usable: {refusal}")
    s = chosen.settings
    lines += ["", f"params file: {chosen.base_link} -> {chosen.tip_link} "
              f"({len(chosen.joints)} joints): {s.why}", params_note]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from singularity_monitor.core.describe import describe
    from singularity_monitor.core.margins import MarginSettings
    from singularity_monitor.core.urdf import load_urdf, read_urdf_file

    try:
        urdf_text = read_urdf_file(args.urdf).decode("utf-8")
    except UnicodeDecodeError as exc:
        raise UsageError(f"{args.urdf}: not UTF-8 text ({exc.reason} at byte {exc.start})") \
            from None
    robot = load_urdf(urdf_text)
    description = describe(robot)
    picked = _chains(args.chains, description) if args.chains else None
    if picked is not None and args.base is not None:
        raise UsageError("--chains and --base/--tip: give one of them")
    chosen = next(iter(picked.values())) if picked else _pick(description, robot, args.base,
                                                              args.tip)
    # printed, the file leaves the URDF out (the topic path; a terminal of XML helps no one)
    embed = not args.no_urdf and args.params_out is not None
    values: dict[str, object] = dict(_chain_values(chosen, urdf_text if embed else ""))
    # the settings written are ones the margins core accepts (one line here, not in the node)
    for checked in ([values] if picked is None else [_chain_own(c) for c in picked.values()]):
        MarginSettings(lambda_0=float(str(checked["lambda_0"])),
                       reference=str(checked["reference"]), rows=str(checked["rows"]),
                       length_scale=float(str(checked["length_scale"])))
    chains = None
    if picked is not None:
        values.update(chains=list(picked), base_link="", tip_link="")
        chains = {name: _chain_own(c) for name, c in picked.items()}
    which = (f"chain {chosen.base_link} -> {chosen.tip_link} ({len(chosen.joints)} joints)"
             if picked is None else "chains " + ", ".join(
                 f"{n} ({c.base_link} -> {c.tip_link})" for n, c in picked.items()))
    header = (f"singularity_monitor parameters for robot {description.robot_name!r}, {which},\n"
              f"written by `python -m singularity_monitor describe --urdf "
              f"{os.path.basename(args.urdf)}`.\n"
              + "\n".join(textwrap.wrap(chosen.settings.why + ".", 96)) + "\n"
              "Run: python -m singularity_monitor monitor --ros-args --params-file THIS_FILE\n"
              "(or: ros2 launch singularity_monitor monitor.launch.py params_file:=THIS_FILE)")
    text = params_yaml(values, header, chains)
    if args.params_out is not None:
        try:
            args.params_out.write_text(text, encoding="utf-8")
        except OSError as exc:
            raise UsageError(f"--params-out {args.params_out}: {exc.strerror or one_line(exc)}") \
                from None
        note = f"written to {args.params_out}"
    else:
        note = "" if args.json else text.rstrip("\n")
    if args.json:
        print(json.dumps(_as_json(description, chosen, text), indent=2))
    else:
        print(format_text(description, chosen, note))
    return 0


def _finite(value: float) -> float | None:
    return value if math.isfinite(value) else None


def _as_json(description, chosen, params_text: str) -> dict:
    return {
        "robot": description.robot_name, "roots": list(description.roots),
        "children": {k: list(v) for k, v in description.children.items()},
        "joints": [{"name": j.name, "type": j.type, "parent": j.parent, "child": j.child,
                    "lower": _finite(j.lower), "upper": _finite(j.upper),
                    "velocity": _finite(j.velocity), "mimic": j.mimic}
                   for j in description.joints.values()],
        "chains": [{"base_link": c.base_link, "tip_link": c.tip_link, "joints": list(c.joints),
                    "types": list(c.types), "reach": c.reach, "other_tips": list(c.other_tips),
                    "settings": {"rows": c.settings.rows, "reference": c.settings.reference,
                                 "lambda_0": c.settings.lambda_0,
                                 "length_scale": c.settings.length_scale, "why": c.settings.why}}
                   for c in description.chains],
        "not_usable": list(description.refused),
        "params": {"base_link": chosen.base_link, "tip_link": chosen.tip_link,
                   "text": params_text},
    }
