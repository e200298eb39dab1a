"""report.html: the outcome of a replay or a validate run on one self-contained page.

It leads with what is guaranteed: the verdict banner and the bottleneck table quote the
certified radius (a guarantee for one error alone) and the uncertainty box (every stated
error at once: certified / not certified / unsafe, with its witness and certified scale over
time), the paper's first-order estimate (Theorem 1 eq. 9, Theorem 2 eq. 14) beside them. Top
to bottom: the verdict, the summary table, the bottlenecks, the uncertainty box, the singular
region (the intervals inside D and the closest approach outside them), the paper's Sec. VI
beside this bag (PR2 left arm only), every plot, the numbers per element and the notes.

Modules by job: :mod:`.run` gathers the numbers, :mod:`.guarantee` the top of the page,
:mod:`.elements` the per-element tables, :mod:`.paper` the paper's comparison, :mod:`.render`
the jinja2 templates (``offline/templates/``, autoescape on: every string from the bag is
escaped) and the atomic write.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from singularity_monitor.offline.plots import field_label, lambda_unit
from singularity_monitor.offline.report import elements, guarantee
from singularity_monitor.offline.report.captions import caption
from singularity_monitor.offline.report.chains import PAGE, chains_report
from singularity_monitor.offline.report.paper import PAPER, is_pr2, paper_offsets, paper_table
from singularity_monitor.offline.report.render import figure, render, write_atomic
from singularity_monitor.offline.report.run import Run, aggregates, given_uncertainty
from singularity_monitor.offline.report.views import num, row, seconds, table

__all__ = ["PAPER", "REPORT_FILE", "chains_report", "replay_report", "validate_report",
           "write_page"]

REPORT_FILE = PAGE


def replay_report(out_dir, summary: dict, model, series, files: Sequence[str],
                  uncertainty: Mapping[str, float | None] | None = None) -> str:
    """Write ``out_dir/report.html`` for a replay (its summary dict, model, decimated series
    and the files it wrote, of which the PNGs are embedded); returns the file name."""
    lam = summary["lambda_min"]
    entries = {**summary.get("joints", {}), **summary.get("virtual_joints", {})}
    values = series.values if series is not None else {}
    run = Run("replay", model, summary, summary["bag"], summary["ticks"],
              float(summary.get("duration_s") or 0.0), lam["min"], lam.get("t"),
              lam.get("tick"), int(lam.get("singular_ticks", 0)), entries,
              aggregates(model, values),
              {"joint": summary.get("bottleneck_joint"),
               "virtual": summary.get("bottleneck_virtual_joint")},
              given_uncertainty(summary, uncertainty), list(files),
              t=series.t if series is not None else np.zeros(0), values=values,
              stride=int(series.stride) if series is not None else 1, box=summary.get("box"),
              notes=list(summary["notes"]))
    sk = summary.get("skipped") or {}
    run.extra_rows = [
        ("joint_states messages", f"{summary['messages']} on {summary['joint_states_topic']}"
         f" ({sum(int(v) for v in sk.values())} skipped: "
         + ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in sk.items()) + ")"),
        ("time base", summary.get("time_base", "")),
        ("URDF", summary.get("urdf_source", "")),
    ]
    if summary.get("read", {}).get("truncated"):
        run.extra_rows.append(("bag truncated", "yes: see the notes"))
    return write_page(Path(out_dir), run)


def validate_report(out_dir, summary: dict, traj, res, files: Sequence[str],
                    uncertainty: Mapping[str, float | None] | None = None) -> str:
    """Write ``out_dir/report.html`` for a validate run (its summary dict, the trajectory, its
    batch margins and the files it wrote); returns the file name."""
    from singularity_monitor.offline.source import time_base
    from singularity_monitor.offline.summary import RunStats

    model = traj.model
    stats = RunStats(model)
    stats.add(traj.log_ns, traj.stamp_ns, res)
    clock = time_base(traj.stamp_ns)
    sec = stats.sections(clock, int(getattr(traj, clock)[0]) if len(traj.t) else None)
    lam = sec["lambda_min"]
    run = Run("validate", model, summary, traj.info["bag"], int(summary["ticks"]),
              float(sec["duration_s"]), lam["min"], lam["t"], lam["tick"],
              int(lam["singular_ticks"]), {**sec["joints"], **sec["virtual_joints"]},
              aggregates(model, res.values),
              {"joint": summary.get("bottleneck_joint"),
               "virtual": summary.get("bottleneck_virtual_joint")},
              given_uncertainty(summary, uncertainty), list(files), t=np.asarray(traj.t),
              values=res.values, box=summary.get("box"), notes=list(summary["notes"]))
    info = traj.info
    sk = info.get("skipped") or {}
    run.extra_rows = [
        ("joint_states messages", f"{info['messages']} on {info['joint_states_topic']}"
         f" ({sum(int(v) for v in sk.values())} skipped)"),
        ("URDF", info.get("urdf_source", "")),
    ]
    run.paper_offsets = paper_offsets(traj) if is_pr2(model) else None
    return write_page(Path(out_dir), run)


def write_page(out_dir: Path, run: Run) -> str:
    """Write the page; its banner is also recorded in ``run.summary["verdict"]`` ({"cls": ok |
    warn | bad, "lines": [...]}), so summary.json and a chains index (:mod:`.chains`) say what
    the page says."""
    context = _context(run, out_dir)
    run.summary["verdict"] = context["verdict"]
    return write_atomic(out_dir / REPORT_FILE, render("report.html", **context))


def _context(run: Run, out_dir: Path) -> dict[str, Any]:
    chain = run.model.chain
    pngs = [f for f in run.files if f.endswith(".png")]
    pr2 = is_pr2(run.model)
    return {
        "kind": run.kind,
        "title": f"{run.kind}: {chain.robot_name or 'robot'} — {Path(run.bag).name or run.bag}",
        "robot": chain.robot_name or "(unnamed robot)", "bag": run.bag,
        "verdict": guarantee.verdict(run), "summary": _summary_table(run),
        "bottlenecks": guarantee.bottleneck_table(run),
        "bottleneck_note": "Certified radius: while this error alone stays within it, λmin ≥ "
                           "λ0 is guaranteed (docs/certified.md §2). First-order estimate: the "
                           "paper's γ (eq. 9, 14), NOT a guarantee. "
                           + ("The run enters D, so each smallest value is taken away from D "
                              "(not on the way into or out of it; see the singular region)."
                              if run.singular else
                              "Smallest over the ticks outside D (inside it every margin is 0)."),
        "box": guarantee.box_section(run), "region": guarantee.region_section(run),
        "paper": paper_table(run) if pr2 else None,
        "paper_note": f"λ0 = {run.lambda_0:g}. The paper's curve is not given, so only the shape "
                      "of the results compares; the geometry axes here are the PR2 URDF's "
                      "child-link frame axes, and the paper's frame for the error after the 3rd "
                      "joint is not stated (docs/replay.md).",
        "figures": [figure((out_dir / name).read_bytes(), name, caption(name)) for name in pngs],
        "elements": elements.element_sections(run), "legend": elements.legend(run),
        "exact": elements.exact_section(run) if run.kind == "validate" else None,
        "notes": run.notes,
        "files": ", ".join(run.files + [f for f in ("summary.json", REPORT_FILE)
                                        if f not in run.files]),
    }


def _summary_table(run: Run):
    m, s = run.model, run.model.settings
    ch = m.chain
    prismatic = any(e.is_translation for e in m.joint_elements)
    unc = [f"{k} {v:g} {'m' if k == 'translation' else 'rad'}"
           + (" (m for prismatic joints)" if k == "joint" and prismatic else "")
           for k, v in run.uncertainty.items() if v is not None and not isinstance(v, dict)]
    per = run.uncertainty.get("joints")
    if isinstance(per, dict):
        unc.append("joints " + ", ".join(f"{k} {v:g}" for k, v in per.items()))
    lam_f = next(f for f in m.fields if f.name == "lambda_min")
    pct = 100.0 * run.singular / run.ticks if run.ticks else 0.0
    rows = [
        ("robot", "robot", ch.robot_name),
        ("chain", "chain", f"{ch.base_link} → {ch.tip_link} ({m.n_joints} joints: "
                           + ", ".join(m.joint_names) + ")"),
        ("lambda_0", "λ0", f"{float(s.lambda_0):g}"),
        ("reference", "Jacobian reference", s.reference),
        ("rows", "rows", s.rows),
        ("ticks", "ticks", str(run.ticks)),
        ("duration", "duration", f"{run.duration:.3f} s"),
        ("lambda_min", f"smallest {lam_f.label}",
         f"{num(run.lam_min)} at t = {seconds(run.lam_t)} (tick {run.lam_tick})"),
        ("lambda_unit", f"unit of {lam_f.label}", lambda_unit(m)),
        ("singular", "ticks in the singular region D", f"{run.singular} of {run.ticks} "
                                                       f"({pct:.1f} %)"),
        ("locations", "geometry-error locations", ", ".join(m.locations) or "none"),
        ("uncertainty", "stated uncertainty", ", ".join(unc) or "none stated"),
        ("fields", "per-element fields", ", ".join(field_label(f) for f in run.summary_fields())),
    ]
    from singularity_monitor.offline.report.views import cell

    body = [row([cell(label, head=True), value], id=f"summary-{key}")
            for key, label, value in rows]
    body += [row([cell(label, head=True), value]) for label, value in run.extra_rows]
    return table([], body, id="summary", class_="kv")
