"""The per-element tables of a report page, built from the schema.

Columns come from the model's fields (:data:`~singularity_monitor.core.schema.FIELDS`) and the
per-element entries of summary.json (``min_<field>`` for every summary field, with its time),
so a field added to the schema gets its column with no edit; the guarantees (certified radius,
exact margin) come first, the paper's first-order estimate last. A field that is not summarised
is shown by its ``reduce`` rule over the whole run (``absmax``: the value of largest magnitude).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from singularity_monitor.core.elements import VIRTUAL_AXES, Element
from singularity_monitor.core.schema import OutputField
from singularity_monitor.offline.plots import QUALIFIERS, element_uncertainty, field_label
from singularity_monitor.offline.report.guarantee import GROUPS
from singularity_monitor.offline.report.run import Run
from singularity_monitor.offline.report.views import Table, cell, num, row, seconds, table

__all__ = ["element_sections", "exact_section"]

_REDUCE_TEXT = {"min": "smallest", "max": "largest", "absmax": "largest |·|"}


def _columns(run: Run) -> list[tuple[OutputField, str]]:
    """(field, 'summary' | 'aggregate') for every element field the page can show."""
    return ([(f, "summary") for f in run.summary_fields()]
            + [(f, "aggregate") for f in run.model.element_fields
               if not f.summary and f.name in run.aggregates])


def _header(f: OutputField, how: str, singular: bool) -> str:
    if how == "summary":
        near = "; next to D's boundary: the run enters D" if singular else ""
        return f"smallest {field_label(f)} (outside D{near})"
    return f"{field_label(f)}: {_REDUCE_TEXT.get(f.reduce, f.reduce)} over the run"


def _cells(run: Run, e: Element, k: int) -> list:
    entry = run.entries.get(e.key, {})
    primary = next((f for f in run.model.element_fields if f.summary), None)
    cells = []
    for f, how in _columns(run):
        unit = f.unit_of(e)
        if how == "summary":
            v = entry.get(f"min_{f.name}")
            at = entry if primary is f else (entry.get(f"{f.name}_at") or {})
            u = element_uncertainty(e, run.uncertainty)
            below = u is not None and v is not None and v <= u
            cells.append(cell(num(v, unit), "n below" if below else "n", data_field=f.name,
                              title=f.description))
            cells.append(cell(seconds(at.get("t")), "n", data_field=f"{f.name}_t"))
        else:
            v = float(run.aggregates[f.name][k])
            cells.append(cell(num(v, unit, "—"), "n", data_field=f.name, title=f.description))
    return cells


def _element_table(run: Run, elements: Sequence[tuple[int, Element]], id_: str) -> Table:
    header = ["element"]
    for f, how in _columns(run):
        header.append(_header(f, how, bool(run.singular)))
        if how == "summary":
            header.append("at t")
    hot = _hot(run)
    rows = []
    for k, e in elements:
        name = [e.key] if e.affects_jacobian else [e.key, "(cannot change J)"]
        rows.append(row([cell(name)] + _cells(run, e, k), data_element=e.key,
                        class_="hot" if e.key in hot else None))
    return table(header, rows, id=id_)


def _hot(run: Run) -> set[str]:
    hot = {b["name"] for b in run.bottlenecks.values() if b}
    if run.has_field("certified"):
        for _, _, virtual in GROUPS:
            c = run.smallest("certified", virtual)
            if c:
                hot.add(c[0].key)
    return hot


def element_sections(run: Run) -> list[dict[str, Any]]:
    """[{"title", "table" | "tables", "details"}] of the per-element numbers."""
    m = run.model
    out: list[dict[str, Any]] = [{"title": "Joints (Theorem 1)", "tables": [
        ("", _element_table(run, list(enumerate(m.joint_elements)), "elements-joints"))],
        "details": None}]
    if m.virtual_elements:
        mats = [(f"smallest {field_label(f)} (outside D):", _matrix(run, f))
                for f, how in _columns(run) if how == "summary"]
        out.append({"title": "Geometry errors (Theorem 2): smallest value per location and axis",
                    "tables": mats,
                    "details": (f"every virtual joint ({len(m.virtual_elements)})",
                                _element_table(run, [(m.n_joints + k, e) for k, e in
                                                     enumerate(m.virtual_elements)],
                                               "elements-virtual"))})
    return out


def legend(run: Run) -> str:
    unc = [f"{k} {v:g}" for k, v in run.uncertainty.items()
           if v is not None and not isinstance(v, dict)]
    return ("Highlighted row: a bottleneck (smallest certified radius, or the paper's by its "
            "first-order estimate). " +
            ("Red cell: at or below the stated uncertainty "
             f"({', '.join(unc)}). " if unc else "") +
            "Fields (schema): " + "; ".join(
                f"{field_label(f)} [{f.unit.format(unit='unit of e')}]: {f.description}"
                for f, _ in _columns(run)) + ".")


def _matrix(run: Run, f: OutputField) -> Table:
    m = run.model
    hot = _hot(run)
    rows = []
    for loc in m.locations:
        cells: list[Any] = [loc]
        for axis in VIRTUAL_AXES:
            key = f"{loc}/{axis}"
            e = next((x for x in m.virtual_elements if x.key == key), None)
            if e is None:
                cells.append("")
                continue
            v = run.entries.get(key, {}).get(f"min_{f.name}")
            u = element_uncertainty(e, run.uncertainty)
            cls = "n" + (" below" if u is not None and v is not None and v <= u else "") + \
                (" best" if key in hot else "")
            cells.append(cell(num(v, f.unit_of(e)), cls, data_element=key, data_field=f.name))
        rows.append(cells)
    return table(["after"] + list(VIRTUAL_AXES), rows, id=f"matrix-{f.name}")


# -- validate's exact margins ---------------------------------------------------------------------
def exact_section(run: Run) -> dict[str, Any]:
    """{"text": [(id, paragraph)], "details": [(summary, Table)]}."""
    s = run.summary
    ov = s.get("exact_over_trajectory") or {}
    if not ov:
        return {"text": [("exact-overall", "No exact margins.")], "details": []}
    rng = ov.get("search_range", {})
    cert = ov.get("certified") or {}
    text = []
    if cert.get("pairs_compared"):
        text.append(("certified-overall",
                     f"Certified radius (a guarantee for one error alone): above the exact "
                     f"margin in {cert['above_exact']} of {cert['pairs_compared']} pairs (it "
                     f"must be 0); median certified / exact "
                     f"{num(cert.get('ratio_median'), '', '—')}."))
    text.append(("exact-overall",
                 f"Exact margin: the smallest error along one element at which λmin really "
                 f"reaches λ0 (certified root isolation on the real kinematics, search range "
                 f"{rng.get('rotation_rad', 0):.4g} rad / {rng.get('translation_m', 0):.4g} m), "
                 f"on {len(ov.get('steps', []))} evenly spaced ticks: the paper's first-order "
                 f"estimate was optimistic (larger than the exact margin) in "
                 f"{100 * ov.get('fraction_optimistic', 0):.1f} % of (tick, element) pairs; "
                 f"median first-order / exact {num(ov.get('ratio_median'), '', '—')}; "
                 f"{ov.get('no_crossing_within_range', 0)} of {ov.get('pairs', 0)} pairs "
                 "without a crossing within range."))
    per = sorted(ov.get("per_coordinate", []),
                 key=lambda r: -math.inf if r["ratio_median"] is None else -r["ratio_median"])
    hot = _hot(run)
    rows = [row([r["name"], cell(str(r["steps_with_crossing"]), "n"),
                 cell(num(r.get("certified_ratio_median"), "", "—"), "n"),
                 cell(f"{100 * r['fraction_optimistic']:.0f} %", "n"),
                 cell(num(r["ratio_min"], "", "—"), "n"),
                 cell(num(r["ratio_median"], "", "—"), "n"),
                 cell(num(r["ratio_max"], "", "—"), "n")],
                class_="hot" if r["name"] in hot else None, data_element=r["name"])
            for r in per]
    details = [("certified radius and first-order estimate / exact margin per element, most "
                "optimistic estimate first",
                table(["element", "ticks with a crossing", "certified / exact median",
                       "first-order optimistic", "first-order / exact min", "median", "max"],
                      rows, id="exact-per-element"))]
    units = {e.key: e.unit for e in run.model.elements}
    for step_key, what in (("joint_bottleneck_step", "joint"),
                           ("virtual_bottleneck_step", "geometry")):
        ex = (s.get("exact_at_bottlenecks") or {}).get(step_key)
        if not ex:
            continue
        step_rows: list[Any] = [
            [r["name"], cell(num(r.get("certified"), units.get(r["name"], ""), "—"), "n"),
             cell(num(r["exact"], units.get(r["name"], ""), "no crossing within range"), "n"),
             cell(num(r["first_order"], units.get(r["name"], "")), "n"),
             cell(num(r["ratio"], "", "—"), "n"), "yes" if r["optimistic"] else "no"]
            for r in ex["joints"] + ex["virtual_joints"]]
        details.append((f"every element at the paper's {what} bottleneck's tick {ex['step']} "
                        f"(t = {seconds(ex['t'])})",
                        table(["element", "certified radius", "exact margin",
                               f"first-order margin ({QUALIFIERS['margin']})",
                               "first-order / exact", "optimistic"], step_rows,
                              id=f"exact-at-{what}")))
    return {"text": text, "details": details}
