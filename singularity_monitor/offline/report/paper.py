"""The seed paper's Sec. VI results (PR2 left arm) beside this bag, on the report page.

The paper quotes first-order estimates only (Theorems 1 and 2); the comparison is of those,
with the exact margin at the joint bottleneck's tick when validate computed it.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from singularity_monitor.core.elements import VIRTUAL_AXES
from singularity_monitor.core.schema import OutputField
from singularity_monitor.offline.plots import QUALIFIERS
from singularity_monitor.offline.report.guarantee import offsets_text
from singularity_monitor.offline.report.run import Run
from singularity_monitor.offline.report.views import Table, cell, num, seconds, table

__all__ = ["PAPER", "is_pr2", "paper_offsets", "paper_table"]

#: The seed paper's Sec. VI results on the PR2 left arm (its own Lissajous curve, λ0 = 0.01).
#: Joints and locations by their place in the chain: the elbow flex is the 4th joint (θ4); the
#: geometry error "between the third and fourth link" follows the 3rd joint, "between the sixth
#: and seventh link" the 6th.
PAPER: dict[str, Any] = {
    "joint_index": 3, "joint_margin_rad": 0.085, "joint_offset_rad": 0.1,
    "geometry_after_index": 2, "geometry_axis": "tx", "geometry_margin_m": 0.074,
    "geometry_offset_m": 0.10, "little_effect_after_index": 5,
}


def is_pr2(model) -> bool:
    """The PR2 left arm of the paper: its default chain ends and seven joints."""
    from singularity_monitor import resources

    d = resources.pr2_defaults()
    ch = model.chain
    return (ch.base_link == d["base_link"] and ch.tip_link == d["tip_link"]
            and model.n_joints == 7)


def paper_offsets(traj) -> dict:
    """The paper's literal offsets on this trajectory: θ4 ± 0.1 rad and an x-translation of
    ± 10 cm after the 3rd joint; lambda_min over every tick (the real kinematics)."""
    from singularity_monitor.core.exact import ExactSolver

    model = traj.model
    l0 = float(model.settings.lambda_0)
    solver = ExactSolver(model)
    out: dict[str, list] = {"joint": [], "geometry": []}
    j = PAPER["joint_index"]
    for sign in (1.0, -1.0):
        q = traj.q.copy()
        q[:, j] += sign * PAPER["joint_offset_rad"]
        lam = solver.lambda_min_joints(q)
        out["joint"].append((sign * PAPER["joint_offset_rad"], float(lam.min()),
                             int((lam < l0).sum())))
    loc = model.joint_names[PAPER["geometry_after_index"]]
    if loc in model.locations:
        for sign in (1.0, -1.0):
            alpha = np.zeros(6)
            alpha[VIRTUAL_AXES.index(PAPER["geometry_axis"])] = sign * PAPER["geometry_offset_m"]
            lam = solver.lambda_min_virtual(traj.q, loc, alpha)
            out["geometry"].append((sign * PAPER["geometry_offset_m"], float(lam.min()),
                                    int((lam < l0).sum())))
    return out


def _loc_text(run: Run, loc: str, f: OutputField) -> str:
    """The primary field's smallest value per axis at one location, smallest first."""
    vals = []
    for axis in VIRTUAL_AXES:
        e = run.entries.get(f"{loc}/{axis}")
        if e is None:
            continue
        vals.append((axis, e.get(f"min_{f.name}"), e.get("unit", "")))
    bounded = sorted([v for v in vals if v[1] is not None], key=lambda v: v[1])
    text = "; ".join(f"{a} {num(v, u)}" for a, v, u in bounded)
    unb = [a for a, v, _ in vals if v is None]
    if unb:
        text += ("; " if text else "") + "unbounded: " + ", ".join(unb)
    return text


def _offset_lines(what: str, unit: str, runs: list) -> list[str]:
    return [f"{what} {d:+g} {unit}: " + (f"ENTERS D ({n} ticks, min λmin {num(v)})" if n else
                                        f"stays outside (min λmin {num(v)})")
            for d, v, n in runs]


def paper_table(run: Run) -> Table | None:
    """The paper's Sec. VI rows beside this bag's; None without a summarised field."""
    m = run.model
    f = next((x for x in m.element_fields if x.summary), None)
    if f is None:
        return None
    jn = m.joint_names
    j4 = jn[PAPER["joint_index"]]
    bj, bv = run.bottlenecks.get("joint"), run.bottlenecks.get("virtual")
    e4 = run.entries.get(j4, {})
    po = run.paper_offsets

    joint = [f"{bj['name']}, min {num(bj.get(f.name), bj['unit'])} at t = {seconds(bj['t'])}"
             if bj else "none"]
    if bj and bj["name"] != j4:
        joint.append(f"{j4}: {num(e4.get(f'min_{f.name}'), e4.get('unit', 'rad'))}")
    if run.kind == "validate":
        ex = (run.summary.get("exact_at_bottlenecks") or {}).get("joint_bottleneck_step") or {}
        hit = next((r for r in ex.get("joints", []) if bj and r["name"] == bj["name"]), None)
        if hit and hit.get("exact") is not None:
            joint.append(f"exact margin there {num(hit['exact'], 'rad')}")
    rows: list[tuple[str, str, list[str]]] = [
        ("joint bottleneck",
         f"elbow flex (θ4 = {j4}), min γθ4 = {PAPER['joint_margin_rad']:g} rad", joint)]

    if run.kind == "validate":
        runs = run.summary.get("joint_offsets") or []
        offs = [f"{bj['name']} offset by a multiple of its bound: " + offsets_text(runs)] \
            if runs and bj else []
        if po:
            offs += _offset_lines(f"the paper's offset on θ4 ({j4})", "rad", po["joint"])
    else:
        offs = ["not computed by replay: run validate on this bag"]
    rows.append(("joint offset beyond the bound",
                 f"{PAPER['joint_offset_rad']:g} rad enters the singular region", offs))

    loc3 = jn[PAPER["geometry_after_index"]]
    if loc3 in m.locations:
        geo = ["smallest there: " + _loc_text(run, loc3, f)]
        if po and po["geometry"]:
            geo += _offset_lines(f"the paper's error along {PAPER['geometry_axis']}", "m",
                                 po["geometry"])
    else:
        geo = [f"not computed: {loc3} is not among the locations (--locations)"]
    rows.append((f"geometry error between the 3rd and 4th link (after {loc3})",
                 f"x-translation is the bottleneck, {100 * PAPER['geometry_margin_m']:g} cm; "
                 f"{100 * PAPER['geometry_offset_m']:g} cm enters", geo))
    rows.append(("overall geometry bottleneck", "(only two locations shown)",
                 [f"{bv['name']}, {num(bv.get(f.name), bv['unit'])} at t = {seconds(bv['t'])}"
                  if bv else "none"]))
    loc6 = jn[PAPER["little_effect_after_index"]]
    rows.append((f"error between the 6th and 7th link (after {loc6})", "little effect",
                 ["smallest there: " + _loc_text(run, loc6, f)] if loc6 in m.locations else
                 [f"not computed: {loc6} is not among the locations"]))
    q = QUALIFIERS.get(f.name)
    body: list[Any] = [[a, b, cell(c)] for a, b, c in rows]
    return table(["", "paper (Sec. VI)", f"this bag: {f.label}" + (f", {q}" if q else "")],
                 body, id="paper-table")
