"""Margins of one configuration: lambda_min of J J^T, the per-joint bound on joint-angle errors
(Theorem 1, eq. 9) and the per-virtual-joint bound on geometry errors (Theorem 2, eq. 14).

Example:
  python -m singularity_monitor analyze --positions 0.3,0.2,1.0,-1.2,0.5,-0.8,0.1
  python -m singularity_monitor analyze --urdf arm.urdf --base base_link --tip tool0 \\
      --positions 0,0,0,0,0,0 --json
"""
from __future__ import annotations

import argparse
import json
import math

import numpy as np

from singularity_monitor.commands.common import add_model_arguments, build_model
from singularity_monitor.core.certified import OUTCOMES
from singularity_monitor.core.kernels.common import NOT_CERTIFIED, UNSAFE
from singularity_monitor.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_model_arguments(parser)
    parser.add_argument("--positions", required=True, metavar="Q1,Q2,...",
                        help="positions of the chain's moving joints, base to tip (rad or m)")
    parser.add_argument("--json", action="store_true", help="print JSON instead of a table")


def _positions(text: str, n: int, names: list[str]) -> list[float]:
    from singularity_monitor.core.urdf import parse_number  # the URDF's number rule

    items = [v for v in text.replace(" ", "").split(",") if v != ""]
    if any(v.lower().lstrip("+-") in ("inf", "infinity", "nan") for v in items):
        raise UsageError("--positions: values must be finite (no nan or inf)")
    try:
        values = [parse_number(v) for v in items]
    except ValueError:
        raise UsageError(f"--positions: {text!r} is not a comma-separated list of "
                         "numbers") from None
    if len(values) != n:
        raise UsageError(f"--positions: got {len(values)} values, the chain has {n} moving "
                           f"joints ({', '.join(names)})")
    if not all(math.isfinite(v) for v in values):
        raise UsageError("--positions: values must be finite (no nan or inf)")
    return values


#: table headers that differ from the field names (the JSON keys)
HEADERS = {"margin": "first-order"}


def _fmt(value, field: str = "") -> str:
    if isinstance(value, (bool, np.bool_)):
        return "yes" if value else "no"
    if math.isinf(value):
        return "not reached" if field == "exact" else "unbounded"
    label = _nan_label(field)
    if math.isnan(value) and label is not None:  # e.g. an undecided exact margin: its own word
        return label
    return f"{value:.6g}"


def _nan_label(field: str) -> str | None:
    from singularity_monitor.core import schema

    try:
        return schema.field(field).nan_label
    except KeyError:
        return None


def format_table(result) -> str:
    """A readable report of one Margins result: one column per element field of the schema
    (with the element's unit), a row per joint, then per geometry error."""
    model = result.model
    status = "INSIDE the singular region" if result.singular else "outside the singular region"
    lines = [f"lambda_min = {result.lambda_min:.6g}   lambda_0 = {result.lambda_0:g}   {status}"
             + ("   (lambda_min repeated)" if result.repeated else "")]
    fields = model.element_fields
    for title, group, offset in (("joint", model.joint_elements, 0),
                                 ("geometry error (after/axis)", model.virtual_elements,
                                  model.n_joints)):
        if not group:
            continue
        width = max(len(title), *(len(e.key) for e in group)) + 2
        lines += ["", f"{title:<{width}}{'unit':<6}"
                  + "".join(f"{HEADERS.get(f.name, f.name):>14}" for f in fields)]
        for k, e in enumerate(group, start=offset):
            flag = "" if e.affects_jacobian else "  (no effect on J)"
            lines.append(f"{e.key:<{width}}{e.unit:<6}"
                         + "".join(f"{_fmt(result[f.name][k], f.name):>14}" for f in fields) + flag)
    lines.append("")
    for label, b, group in (("bottleneck joint", result.bottleneck_joint(), model.joint_elements),
                            ("bottleneck geometry error", result.bottleneck_virtual_joint(),
                             model.virtual_elements)):
        if b is not None:
            lines.append(f"{label}: {b.key} ({_fmt(b.value)} {group[b.index].unit})")
    if result.singular:
        lines.append("inside the singular region every first-order margin is 0: no bottleneck")
    lines += [f"{f.name}: {f.description}" for f in fields]
    for note in result.notes:
        lines.append(f"note: {note}")
    return "\n".join(lines)


def box_of(model, result, q) -> dict:
    """The uncertainty box (docs/derivation.md §4): the certified scale, the outcome, and a witness
    (a point of the box inside the region, re-evaluated with the real kinematics) when the
    search finds one."""
    scale = float(result["certified_scale"])
    outcome = int(result["box_outcome"])
    witness = unsafe_scale = None
    if outcome == NOT_CERTIFIED and np.any(model.certifier.weights > 0):
        w = model.witness(q)
        if w is not None and w.inside:  # (a point beyond the box only gives s_u)
            outcome, witness = UNSAFE, w.to_dict()
        unsafe_scale = None if w is None else float(w.scale)
    elif outcome == UNSAFE:  # inside the region: the nominal configuration is the witness
        unsafe_scale = 0.0
        witness = {"joints": [0.0] * model.n_joints,
                   "virtual_joints": [0.0] * len(model.virtual_elements),
                   "lambda_min": float(result.lambda_min)}
    return {"certified_scale": None if not math.isfinite(scale) else scale,
            "unsafe_scale": unsafe_scale, "outcome": OUTCOMES[outcome], "witness": witness,
            "reason": model.certifier.box_reason}


def format_box(box: dict, model) -> list[str]:
    s = box["certified_scale"]
    u = model.settings.uncertainty
    lines = [f"uncertainty box (every error at once; joints {u.joint}, translations "
             f"{u.translation:g} m, rotations {u.rotation:g} rad): {box['outcome']}, certified "
             f"scale {'unbounded (no uncertainty stated)' if s is None else f'{s:.4g}'}"
             + ("" if s is None else " (the whole box is guaranteed outside the region when "
                                     ">= 1)")]
    if box["reason"]:
        lines.append(f"  no certificate: {box['reason']}")
    if box["witness"]:
        lines.append(f"  witness: lambda_min {box['witness']['lambda_min']:.6g} < lambda_0 at "
                     "errors within the box (see --json)")
    elif box.get("unsafe_scale") is not None:
        lines.append(f"  not certified, not proven unsafe: the box scaled by "
                     f"{box['unsafe_scale']:.4g} has a point inside the region (s_u)")
    return lines


def run(args: argparse.Namespace) -> int:
    model = build_model(args, exact=True)
    q = _positions(args.positions, model.chain.n, model.chain.names)
    result = model.evaluate(q)
    box = box_of(model, result, q)
    if args.json:
        print(json.dumps({**result.to_dict(), "box": box}, indent=2))
    else:
        print(format_table(result))
        print("\n".join(format_box(box, model)))
    return 0
