"""The paper's Sec. VI on any recorded trajectory: bottlenecks, constant offsets, exact margins.

ROS-free. Given a :class:`~singularity_monitor.offline.replay.Trajectory`:

1. Bottlenecks: the joint with the smallest gamma_theta_j (Theorem 1, eq. 9) over the whole
   trajectory and the virtual joint with the smallest gamma_alpha (Theorem 2, eq. 14), with the
   time step of each minimum.
2. Offsets (Figs. 9 and 13): the same trajectory re-evaluated with a constant offset of
   ``factor`` x that bound on that joint (or that virtual joint, eq. 7-8), in the direction in
   which lambda_min falls to first order at the bottleneck step (-sign of lambda'); reports
   whether lambda_min enters the singular region D (eq. 5) and when. Theorem 1/2 say factors
   < 1 cannot enter D at the bottleneck step to first order; factors > 1 may.
3. Exact margins (:mod:`singularity_monitor.core.exact`) at the two bottleneck steps for every
   joint and virtual joint, and on an even subsample of the trajectory: first-order / exact
   ratios and the fraction of steps where the first-order bound was optimistic (larger than
   the exact margin); certified radii (docs/derivation.md §2) against the same exact margins, which
   they must never exceed (a count of the pairs where one does is reported, and is 0).
4. The uncertainty box (docs/derivation.md §4) over every tick: outcome counts, the smallest
   certified scale, and a witness at that tick when the box is not certified there.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from singularity_monitor import interrupt
from singularity_monitor.core.certified import OUTCOMES
from singularity_monitor.core.elements import VIRTUAL_AXES
from singularity_monitor.core.exact import RANGE_ROT, RANGE_TRANS, TOL, ExactSolver
from singularity_monitor.data.loss import describe
from singularity_monitor.data.outdir import StagedDir
from singularity_monitor.offline.outputs import write_json
from singularity_monitor.offline.plots import stated_uncertainty
from singularity_monitor.offline.progress import Progress
from singularity_monitor.offline.replay import Trajectory

__all__ = ["FACTORS", "EXACT_STEPS", "ValidateResult", "validate"]

FACTORS = (0.5, 0.9, 1.1, 2.0)
EXACT_STEPS = 60
OPTIMISTIC_RTOL = 1e-6


@dataclass
class ValidateResult:
    summary: dict
    files: list


def _num(v) -> float | None:
    v = float(v)
    return None if not math.isfinite(v) else v


def _offset_runs(lam_fn, sign: float, gamma: float, factors, lambda_0, t) -> list[dict]:
    runs = []
    for f in factors:
        delta = sign * f * gamma
        lam = lam_fn(delta)
        inside = np.nonzero(lam < lambda_0)[0]
        runs.append({"factor": f, "offset": delta, "min_lambda_min": float(lam.min()),
                     "at_t": float(t[int(np.argmin(lam))]),
                     "enters_singular_region": bool(inside.size),
                     "first_entry_t": float(t[inside[0]]) if inside.size else None,
                     "ticks_inside": int(inside.size), "_lam": lam})
    return runs


def _exact_table(names, gamma, certified, plus, minus) -> list[dict]:
    rows = []
    for name, g, c, p, m in zip(names, gamma, certified, plus, minus):
        e = min(p, m)
        rows.append({"name": name, "first_order": _num(g), "certified": _num(c),
                     "exact": _num(e), "exact_plus": _num(p), "exact_minus": _num(m),
                     "ratio": _num(g / e) if math.isfinite(e) and e > 0 and math.isfinite(g)
                     else None,
                     "optimistic": bool(_optimistic(g, e)),
                     "certified_above_exact": bool(_above(c, e))})
    return rows


def _above(certified: float, exact: float) -> bool:
    """A certified radius beyond the exact margin: a wrong certificate (never expected; the
    exact margin is polished to TOL, hence the slack)."""
    return math.isfinite(exact) and certified > exact * (1 + 1e-9) + TOL


def _box_summary(model, q: np.ndarray, t: np.ndarray) -> tuple[dict, tuple | None]:
    """The uncertainty box (docs/certified.md §4) at every tick, the witness search included (about
    0.1 ms a tick, fine offline): outcome counts, the smallest certified scale, and the first
    tick proven unsafe with its witness (a point of the box inside the region); and the
    (scale, outcome) per tick for the box plot (None when no box is stated)."""
    cert = model.certifier
    if cert is None or not np.any(cert.weights > 0):
        return {"stated": False}, None
    b = cert.evaluate_batch(q, witness=True, keep_witness=True)
    counts = {name: int((b.outcome == k).sum()) for k, name in enumerate(OUTCOMES)}
    scale = np.where(np.isnan(b.box_scale), -np.inf, b.box_scale)
    k = int(np.argmin(scale)) if len(scale) else 0
    out = {"stated": True, "outcome_counts": counts, "reason": cert.box_reason,
           "min_certified_scale": _num(b.box_scale[k]) if len(scale) else None,
           "min_at_tick": k, "min_at_t": float(t[k]) if len(t) else None,
           "first_unsafe": None}
    unsafe = np.flatnonzero(b.outcome == 2)
    if unsafe.size:
        u = int(unsafe[0])
        delta = b.witness_delta[u]
        out["first_unsafe"] = {
            "tick": u, "t": float(t[u]), "lambda_min": float(b.witness_lambda[u]),
            "witness": {e.key: float(v) for e, v in zip(model.elements, delta) if v != 0.0}}
    return out, (b.box_scale, b.outcome)


def _optimistic(gamma: float, exact: float) -> bool:
    """The first-order bound promised more room than there is."""
    if not math.isfinite(exact):
        return False
    return gamma > exact * (1 + OPTIMISTIC_RTOL) + 1e-12


def _group_bottleneck(model, res, outside: np.ndarray, virtual: bool):
    """(bottleneck element index in the model, tick) of a group over the ticks outside D, by
    the shared bottleneck rule; None when every margin of the group is unbounded."""
    margins = res.virtual_margin if virtual else res.joint_margin
    if margins.shape[1] == 0:
        return None
    masked = np.where(outside[:, None], margins, np.inf)
    b = model.bottleneck(masked.min(axis=0), False, virtual=virtual)
    if b is None:
        return None
    offset = model.n_joints if virtual else 0
    return offset + b.index, int(np.argmin(masked[:, b.index]))


def _offset_study(traj: Trajectory, solver: ExactSolver, res, e_index: int, step: int,
                  factors, t: np.ndarray) -> tuple[dict, list[dict]]:
    """The bottleneck entry and the constant-offset runs (Figs. 9, 13) of one element."""
    model = traj.model
    e = model.elements[e_index]
    gamma = float(res["margin"][step, e_index])
    dlam = float(res["dlambda"][step, e_index])
    sign = -1.0 if dlam > 0 else 1.0
    if e.is_virtual:
        ax = VIRTUAL_AXES.index(e.axis)
        location = e.location
        assert location is not None, "a virtual joint sits at a location"

        def lam_fn(delta):
            alpha = np.zeros(6)
            alpha[ax] = delta
            return solver.lambda_min_virtual(traj.q, location, alpha)
    else:
        def lam_fn(delta):
            qp = traj.q.copy()
            qp[:, e_index] += delta
            return solver.lambda_min_joints(qp)

    runs = _offset_runs(lam_fn, sign, gamma, factors, float(model.settings.lambda_0), t)
    entry = {"name": e.key, "margin": gamma, "unit": e.unit, "step": step, "t": float(t[step]),
             "dlambda": dlam, "offset_sign": sign}
    entry.update({"location": e.location, "axis": e.axis} if e.is_virtual else
                 {"index": e_index})
    return entry, runs


#: (summary key of the bottleneck, of its offset runs, plot file, figure of the paper)
_GROUPS = ((False, "bottleneck_joint", "joint_offsets", "offsets_joint.png", "Fig. 9",
            "Constant offset on"),
           (True, "bottleneck_virtual_joint", "virtual_offsets", "offsets_geometry.png",
            "Fig. 13", "Constant geometry error"))


def validate(traj: Trajectory, out_dir, factors: Sequence[float] = FACTORS,
             exact_steps: int = EXACT_STEPS, range_rot: float = RANGE_ROT,
             range_trans: float = RANGE_TRANS, plots: bool = True, progress: bool = False,
             uncertainty: dict | None = None) -> ValidateResult:
    """Run steps 1-3 on ``traj``; writes summary.json, plots and report.html into ``out_dir``
    (``progress``: a bar on stderr over the exact-margin steps; ``uncertainty``: as for
    :func:`~singularity_monitor.offline.replay.replay`, compared in the report).

    The outputs are built in a hidden sibling of ``out_dir`` and swapped into place at the end
    (:class:`~singularity_monitor.data.outdir.StagedDir`): a stop or a failure at any point
    leaves an earlier run's outputs whole; an existing ``out_dir`` that is not ours is refused."""
    with StagedDir(out_dir) as stage:
        result = _validate_into(traj, stage.path, factors, exact_steps, range_rot,
                                range_trans, plots, progress, uncertainty)
        stage.commit()
    return result


def _validate_into(traj: Trajectory, out_dir: Path, factors: Sequence[float],
                   exact_steps: int, range_rot: float, range_trans: float, plots: bool,
                   progress: bool, uncertainty: dict | None) -> ValidateResult:
    """:func:`validate` writing into the staging directory ``out_dir``."""
    model = traj.model
    if uncertainty is None:
        uncertainty = stated_uncertainty(model)
    res = model.evaluate_batch(traj.q)
    t = traj.t
    solver = ExactSolver(model, range_rot, range_trans)
    summary = _summary_head(traj, res, factors)
    notes = _region_notes(res.outside, summary["lambda_0"])
    # 1 + 2: the bottleneck of each group and the offsets beyond its bound
    found, perturbed_plots = _bottleneck_studies(traj, solver, res, factors, summary, notes)
    # 3: exact margins at the bottleneck steps, then over the trajectory (even subsample)
    summary["exact_at_bottlenecks"] = _exact_at_bottlenecks(traj, solver, res, found)
    study = _exact_study(traj, solver, res, exact_steps, progress, notes)
    summary["exact_over_trajectory"] = _exact_summary(study, model, range_rot, range_trans,
                                                      notes)
    # 4: the uncertainty box over every tick
    summary["box"], box_ticks = _box_summary(model, traj.q, t)
    summary["notes"] = notes
    files: list[str] = []
    if plots:
        files += _plots(out_dir, traj, res, summary, perturbed_plots, study, box_ticks,
                        uncertainty)
    from singularity_monitor.offline.report import validate_report

    summary["uncertainty"] = dict(uncertainty)
    files.append(validate_report(out_dir, summary, traj, res, files, uncertainty))
    files.append("summary.json")
    summary["files"] = files
    write_json(out_dir / "summary.json", summary)
    return ValidateResult(summary, files)


def _summary_head(traj: Trajectory, res, factors: Sequence[float]) -> dict[str, Any]:
    """summary.json's first entries: the trajectory, the settings and the nominal minimum of
    lambda_min (eq. 5)."""
    model, t = traj.model, traj.t
    return {"trajectory": traj.info, "robot": model.chain.robot_name,
            "base_link": model.chain.base_link, "tip_link": model.chain.tip_link,
            "lambda_0": float(model.settings.lambda_0),
            "reference": model.settings.reference, "rows": model.settings.rows,
            "length_scale": float(model.settings.length_scale),
            "locations": list(model.locations), "ticks": int(len(t)),
            "nominal_min_lambda_min": float(res.lambda_min.min()),
            "nominal_min_at_t": float(t[int(np.argmin(res.lambda_min))]),
            "factors": list(factors),
            "units": "rad for revolute joints and r* axes, m for prismatic joints and t* axes"}


def _region_notes(outside: np.ndarray, l0: float) -> list[str]:
    """Notes on the ticks inside the singular region (margins 0 there)."""
    notes = []
    if (~outside).mean() > 0.9:
        notes.append(f"{100 * (~outside).mean():.0f}% of the ticks are inside the singular region: "
                     f"lambda_0 = {l0:g} may not suit this arm's size or units (see "
                     "length_scale, docs/core.md)")
    if not outside.all():
        notes.append(f"the recorded trajectory itself enters the singular region in "
                     f"{int((~outside).sum())} ticks (margins 0 there): bottlenecks are sought "
                     "among the ticks outside it")
    return notes


def _bottleneck_studies(traj: Trajectory, solver: ExactSolver, res, factors: Sequence[float],
                        summary: dict[str, Any], notes: list[str]
                        ) -> tuple[dict[str, tuple[int, int]], list[tuple]]:
    """Steps 1 + 2 per group: its bottleneck and offset runs into ``summary``; the bottlenecks
    found (summary key -> (element, step)) and the offset plots to draw."""
    model, t = traj.model, traj.t
    found = {}
    perturbed_plots = []
    for virtual, key, runs_key, fname, fig, what in _GROUPS:
        b = _group_bottleneck(model, res, res.outside, virtual)
        if b is None:
            summary[key] = None
            if not virtual:
                notes.append("every joint margin is unbounded: no joint bottleneck")
            elif model.locations:
                notes.append("every geometry margin is unbounded: no virtual-joint bottleneck")
            continue
        entry, runs = _offset_study(traj, solver, res, b[0], b[1], factors, t)
        found[key] = b
        summary[key] = entry
        summary[runs_key] = [{x: v for x, v in r.items() if x != "_lam"} for r in runs]
        perturbed_plots.append((fname, runs, entry["unit"],
                                f"{what} {entry['name']} (bound γ = {entry['margin']:.4g} "
                                f"{entry['unit']} at t = {entry['t']:.2f} s), cf. {fig}"))
    return found, perturbed_plots


def _exact_at_bottlenecks(traj: Trajectory, solver: ExactSolver, res,
                          found: dict[str, tuple[int, int]]) -> dict[str, dict]:
    """Step 3 at each bottleneck's step: every element's first-order bound, certified radius
    and exact margins (both signs)."""
    model, t = traj.model, traj.t
    nj = model.n_joints
    exact_at = {}
    for name, key in (("joint_bottleneck_step", "bottleneck_joint"),
                      ("virtual_bottleneck_step", "bottleneck_virtual_joint")):
        if key not in found:
            continue
        k = found[key][1]
        ex = solver.evaluate(traj.q[k])
        exact_at[name] = {"step": k, "t": float(t[k]),
                          "joints": _exact_table(model.joint_names, res.joint_margin[k],
                                                 res["certified"][k, :nj], ex.joint_plus,
                                                 ex.joint_minus),
                          "virtual_joints": _exact_table(model.virtual_keys,
                                                         res.virtual_margin[k],
                                                         res["certified"][k, nj:],
                                                         ex.virtual_plus, ex.virtual_minus)}
    return exact_at


@dataclass
class _ExactStudy:
    """Step 3 over the trajectory: at ``steps``, the first-order bounds ``gam``, certified
    radii ``cert`` and exact margins ``exact`` (steps x elements), their ratios to the exact
    margin and where each is above it."""

    steps: np.ndarray
    gam: np.ndarray
    cert: np.ndarray
    exact: np.ndarray
    ratio: np.ndarray
    cratio: np.ndarray
    optimistic: np.ndarray
    above: np.ndarray
    ticks: int  # of the whole trajectory (the steps are a subsample when fewer)


def _exact_study(traj: Trajectory, solver: ExactSolver, res, exact_steps: int,
                 progress: bool, notes: list[str]) -> _ExactStudy:
    """The exact margins at ``exact_steps`` evenly spread steps, against the bounds."""
    n = len(traj.t)
    steps = np.unique(np.linspace(0, n - 1, min(n, max(int(exact_steps), 1))).round().astype(int))
    if len(steps) < n:
        notes.append(f"exact margins over the trajectory: {len(steps)} of {n} steps, evenly "
                     "subsampled (--exact-steps)")
    gam = res["margin"][steps]
    exact = np.empty_like(gam)
    bar = Progress(len(steps), "validate: exact margins", "steps") if progress else None
    for r, k in enumerate(steps):
        interrupt.check()
        ex = solver.evaluate(traj.q[k])
        exact[r] = np.concatenate([ex.joint, ex.virtual])
        if bar:
            bar.update(r + 1)
    if bar:
        bar.done(len(steps))
    cert = res["certified"][steps]
    finite = np.isfinite(gam) & np.isfinite(exact) & (exact > 0)
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(finite, gam / exact, np.nan)
        cratio = np.where(np.isfinite(exact) & (exact > 0), cert / exact, np.nan)
    opt = np.vectorize(_optimistic)(gam, exact) if gam.size else np.zeros_like(gam, bool)
    above = np.vectorize(_above)(cert, exact) if gam.size else np.zeros_like(gam, bool)
    return _ExactStudy(steps, gam, cert, exact, ratio, cratio, opt, above, n)


def _exact_summary(study: _ExactStudy, model, range_rot: float, range_trans: float,
                   notes: list[str]) -> dict[str, Any]:
    """summary.json's ``exact_over_trajectory``: the ratios overall and per element."""
    steps, exact, ratio, cratio = study.steps, study.exact, study.ratio, study.cratio
    opt, above = study.optimistic, study.above
    per = []
    for c, name in enumerate(e.key for e in model.elements):
        fr = ratio[:, c][np.isfinite(ratio[:, c])]
        cr = cratio[:, c][np.isfinite(cratio[:, c])]
        per.append({"name": name,
                    "steps_with_crossing": int(np.isfinite(exact[:, c]).sum()),
                    "fraction_optimistic": float(opt[:, c].mean()) if len(steps) else 0.0,
                    "ratio_min": _num(fr.min()) if fr.size else None,
                    "ratio_median": _num(np.median(fr)) if fr.size else None,
                    "ratio_max": _num(fr.max()) if fr.size else None,
                    "certified_ratio_min": _num(cr.min()) if cr.size else None,
                    "certified_ratio_median": _num(np.median(cr)) if cr.size else None,
                    "certified_above_exact": int(above[:, c].sum())})
    fin = ratio[np.isfinite(ratio)]
    cfin = cratio[np.isfinite(cratio)]
    if above.any():
        notes.append(f"BUG: a certified radius exceeds the exact margin in {int(above.sum())} "
                     "(tick, element) pairs; please report it with this bag")
    return {
        "steps": [int(s) for s in steps], "subsampled": bool(len(steps) < study.ticks),
        "search_range": {"rotation_rad": range_rot, "translation_m": range_trans},
        "fraction_optimistic": float(opt.mean()) if opt.size else 0.0,
        "fraction_steps_any_optimistic": float(opt.any(axis=1).mean()) if opt.size else 0.0,
        "ratio_median": _num(np.median(fin)) if fin.size else None,
        "ratio_min": _num(fin.min()) if fin.size else None,
        "ratio_max": _num(fin.max()) if fin.size else None,
        "certified": {"pairs_compared": int(np.isfinite(exact).sum()),
                      "above_exact": int(above.sum()),
                      "ratio_median": _num(np.median(cfin)) if cfin.size else None,
                      "ratio_min": _num(cfin.min()) if cfin.size else None,
                      "ratio_max": _num(cfin.max()) if cfin.size else None},
        "no_crossing_within_range": int((~np.isfinite(exact)).sum()),
        "pairs": int(exact.size),
        "per_coordinate": per,
    }


def _plots(out_dir: Path, traj: Trajectory, res, summary: dict[str, Any],
           perturbed_plots: list[tuple], study: _ExactStudy, box_ticks: tuple | None,
           uncertainty: dict) -> list[str]:
    """The offset, exact-ratio, bottleneck-margins and box plots; their file names."""
    from singularity_monitor.offline import plots, validate_plots

    model, t = traj.model, traj.t
    l0, outside, steps = summary["lambda_0"], res.outside, study.steps
    keys = [e.key for e in model.elements]
    files = []
    for fname, runs, unit, title in perturbed_plots:
        curves = {f"{r['factor']:g} × bound ({r['offset']:+.4g} {unit})": r["_lam"]
                  for r in runs}
        files.append(validate_plots.offset_plot(out_dir / fname, t, res.lambda_min, curves, l0,
                                                title, model))
    files.append(validate_plots.exact_ratio_plot(
        out_dir / "exact_ratio.png", keys, study.ratio,
        f"First-order estimate vs exact margin over {len(steps)} steps (> 1: optimistic)",
        {summary[k]["name"]: w for k, w in (("bottleneck_joint", "joint bottleneck"),
                                            ("bottleneck_virtual_joint", "geometry bottleneck"))
         if summary.get(k)}))
    three = {summary[k]["name"]: (keys.index(summary[k]["name"]),
                                  model.elements[keys.index(summary[k]["name"])].unit)
             for k in ("bottleneck_joint", "bottleneck_virtual_joint") if summary.get(k)}
    if three:
        files.append(validate_plots.three_margins_plot(
            out_dir / "bottleneck_margins.png", t[steps],
            {name: (study.gam[:, c], study.cert[:, c], study.exact[:, c], unit)
             for name, (c, unit) in three.items()},
            {name: plots.element_uncertainty(model.elements[c], uncertainty)
             for name, (c, _) in three.items()}, ~outside[steps]))
    if box_ticks is not None:
        files.append(plots.box_plot(out_dir / "box_scale.png", t, box_ticks[0], box_ticks[1],
                                    ~outside))
    return files


def format_table(s: dict) -> str:
    """The short report the validate command prints."""
    out = [f"{s['ticks']} ticks; nominal min lambda_min {s['nominal_min_lambda_min']:.5g} "
           f"(lambda_0 = {s['lambda_0']:g})"]
    traj = s.get("trajectory") or {}
    if "gaps" in traj:  # the bag's loss, as replay reports it
        out.append(describe(traj["ticks"], traj["messages"], traj["gaps"],
                            traj["gaps"]["recorder_lost"]))
    for key, okey, label in (("bottleneck_joint", "joint_offsets", "joint"),
                             ("bottleneck_virtual_joint", "virtual_offsets", "geometry")):
        b = s.get(key)
        if not b:
            continue
        out.append(f"{label} bottleneck: {b['name']}  bound {b['margin']:.5g} at t = "
                   f"{b['t']:.3f} s (step {b['step']})")
        for r in s[okey]:
            what = (f"ENTERS D (min {r['min_lambda_min']:.4g} at t = {r['at_t']:.2f} s)"
                    if r["enters_singular_region"] else
                    f"stays outside (min {r['min_lambda_min']:.4g})")
            out.append(f"  offset {r['factor']:>4g} x bound = {r['offset']:+.5g}: {what}")
    for key, label in (("joint_bottleneck_step", "joint"), ("virtual_bottleneck_step", "geometry")):
        e = s["exact_at_bottlenecks"].get(key)
        b = s.get("bottleneck_joint" if label == "joint" else "bottleneck_virtual_joint")
        if not e or not b:
            continue
        row = next(r for r in e["joints"] + e["virtual_joints"] if r["name"] == b["name"])
        ex = "no crossing within range" if row["exact"] is None else f"{row['exact']:.5g}"
        ratio = "" if row["ratio"] is None else f" (first order / exact = {row['ratio']:.3f})"
        out.append(f"exact margin of {b['name']} at its bottleneck step: {ex}{ratio}")
    ov = s["exact_over_trajectory"]
    med = "n/a" if ov["ratio_median"] is None else f"{ov['ratio_median']:.3f}"
    out.append(f"over {len(ov['steps'])} steps x {len(ov['per_coordinate'])} coordinates: "
               f"first-order/exact median {med}; first-order bound optimistic in "
               f"{100 * ov['fraction_optimistic']:.1f}% of pairs "
               f"({100 * ov['fraction_steps_any_optimistic']:.1f}% of steps for some "
               f"coordinate); {ov['no_crossing_within_range']} of {ov['pairs']} without a "
               "crossing within range")
    c = ov.get("certified") or {}
    if c.get("pairs_compared"):
        med = "n/a" if c["ratio_median"] is None else f"{c['ratio_median']:.3f}"
        verdict = ("never above it" if c["above_exact"] == 0 else
                   f"ABOVE IT IN {c['above_exact']} PAIRS (a bug)")
        out.append(f"certified radius vs exact margin over {c['pairs_compared']} pairs: "
                   f"{verdict}; median certified/exact {med}")
    box = s.get("box") or {}
    if box.get("stated"):
        n = box["outcome_counts"]
        scale = box["min_certified_scale"]
        line = (f"uncertainty box over {sum(n.values())} ticks: {n['certified']} certified, "
                f"{n['not_certified']} not certified, {n['unsafe']} unsafe (a witness inside "
                f"the region); smallest certified scale "
                f"{'n/a' if scale is None else format(scale, '.4g')} at t = "
                f"{box['min_at_t']:.3f} s")
        u = box.get("first_unsafe")
        if u:
            line += (f"; first unsafe tick t = {u['t']:.3f} s (lambda_min {u['lambda_min']:.4g} "
                     "at its witness)")
        out.append(line)
        if box.get("reason"):
            out.append(f"  box not certifiable: {box['reason']}")
    for note in s.get("notes", []):
        out.append(f"note: {note}")
    return "\n".join(out)
