"""The top of a report page: what is guaranteed, then the paper's estimate beside it.

* the verdict banner: the singular region (eq. 5), the uncertainty box (every stated error at
  once: certified / not certified / unsafe, docs/certified.md §4) and, per group, the smallest
  certified radius (a guarantee for one error alone, §2) with the stated uncertainty it covers
  or not, the first-order estimate (Theorem 1 eq. 9, Theorem 2 eq. 14) only beside it;
* the bottleneck table: the element with the smallest certified radius and the paper's
  bottleneck (smallest first-order estimate), each with its certified radius, exact margin
  when computed, and first-order estimate;
* the box section (outcome counts, the smallest certified scale, a witness when unsafe; every
  other field of summary.json's ``box`` shown by name, so a field added there appears);
* the region section: the intervals inside D and the closest approach outside them.
"""
from __future__ import annotations

from typing import Any

from singularity_monitor.core.certified import OUTCOMES
from singularity_monitor.offline.plots import QUALIFIERS, element_uncertainty
from singularity_monitor.offline.report.run import Run
from singularity_monitor.offline.report.views import Table, cell, num, row, seconds, table

__all__ = ["GROUPS", "bottleneck_table", "box_section", "region_section", "verdict"]

#: (key of summary.json's bottleneck, what the group is called, virtual?)
GROUPS = (("joint", "joint", False), ("virtual", "geometry", True))
#: The box keys the box section shows in its own rows; any other is listed by name.
_BOX_SHOWN = {"stated", "outcome_counts", "min_certified_scale", "min_at_tick", "min_at_t",
              "min_at_stamp_ns", "first_unsafe", "reason"}
#: How many intervals inside D are listed (the rest are counted).
MAX_INTERVALS = 25


def _certified_name(run: Run) -> str | None:
    return "certified" if run.has_field("certified") else None


def _not_covered(run: Run, virtual: bool) -> list[tuple[str, float, float, str]]:
    """(element, certified radius, stated uncertainty, unit) of every element of the group
    whose smallest certified radius is below its stated uncertainty, worst first."""
    if _certified_name(run) is None:
        return []
    vals, _ = run.minima("certified", virtual)
    out = []
    for e, v in zip(run.group(virtual), vals):
        u = element_uncertainty(e, run.uncertainty)
        if u and e.affects_jacobian and v < u:
            out.append((e.key, float(v), u, e.unit))
    return sorted(out, key=lambda x: x[1] - x[2])


def _box_counts(run: Run) -> dict[str, int] | None:
    box = run.box or {}
    return box.get("outcome_counts") if box.get("stated") else None


def verdict(run: Run) -> dict[str, Any]:
    """{"cls": ok | warn | bad, "lines": [...]} of the banner."""
    l0 = run.lambda_0
    if run.ticks == 0:
        return {"cls": "bad", "lines": ["No tick to evaluate."]}
    lines = []
    if run.singular:
        iv = run.intervals()
        longest = max((i.duration for i in iv), default=0.0)
        lines.append(f"ENTERS the singular region D in {run.singular} of {run.ticks} ticks "
                     f"({len(iv)} interval{'s' if len(iv) != 1 else ''} inside, the longest "
                     f"{longest:.2f} s): smallest λmin {num(run.lam_min)} < λ0 = {l0:g} (at "
                     f"t = {seconds(run.lam_t)}).")
        near = run.closest_approach()
        lines.append("Closest approach outside D (not counting the way into and out of it): "
                     + (f"λmin {num(near[0])} at t = {seconds(near[1])}." if near else
                        "none, every tick outside D is on the way into or out of it."))
    else:
        lines.append(f"Stays outside the singular region D in all {run.ticks} ticks: smallest "
                     f"λmin {num(run.lam_min)} ≥ λ0 = {l0:g} (at t = {seconds(run.lam_t)}).")
    lines.append(_box_line(run))
    bad = bool(run.singular)
    counts = _box_counts(run)
    warn = bool(counts and counts.get("not_certified"))
    bad |= bool(counts and counts.get("unsafe"))
    for key, what, virtual in GROUPS:
        line, short = _group_line(run, key, what, virtual)
        if line:
            lines.append(line)
        warn |= short
    return {"cls": "bad" if bad else ("warn" if warn else "ok"), "lines": lines}


def _box_line(run: Run) -> str:
    box = run.box
    if box is None:
        return "Uncertainty box: not computed for this model (no certificate)."
    if not box.get("stated"):
        return ("Uncertainty box: no uncertainty stated, nothing certified for errors "
                "(state them with --joint-uncertainty, --translation-uncertainty, "
                "--rotation-uncertainty).")
    n = box.get("outcome_counts") or {}
    total = sum(n.values()) or 1
    parts = [f"{n.get(o, 0)} {o.replace('_', ' ')}" for o in OUTCOMES]
    scale = box.get("min_certified_scale")
    head = ("CERTIFIED in every tick" if n.get("certified", 0) == total else
            "NOT certified in every tick")
    text = (f"Uncertainty box (every stated error at once): {head} ({', '.join(parts)} of "
            f"{sum(n.values())} ticks); smallest certified scale "
            f"{num(scale, '', 'none (no certificate)')} at t = {seconds(box.get('min_at_t'))}")
    u = box.get("first_unsafe")
    if u:
        text += (f"; first unsafe tick t = {seconds(u.get('t'))}, a witness inside the region "
                 f"(λmin {num(u.get('lambda_min'))})")
    return text + "."


def _group_line(run: Run, key: str, what: str, virtual: bool) -> tuple[str, bool]:
    """The banner line of a group and whether a stated uncertainty is not covered."""
    first = run.bottlenecks.get(key)
    cert = run.smallest("certified", virtual) if _certified_name(run) else None
    if not first and not cert:
        return "", False
    where = " away from D" if run.singular else ""
    parts = []
    if cert:
        b, t = cert
        unit = run.element(b.key).unit
        parts.append(f"{what.capitalize()} guarantee: smallest certified radius{where} "
                     f"{num(b.value, unit)} ({b.key}, at t = {seconds(t)}): each {what} "
                     f"error alone within it keeps λmin ≥ λ0")
    short = _not_covered(run, virtual)
    stated = [element_uncertainty(e, run.uncertainty) for e in run.group(virtual)]
    if short:
        k, v, u, unit = short[0]
        parts.append(f"the stated uncertainty is NOT covered for {len(short)} element(s), "
                     f"worst {k}: certified {num(v, unit)} < {u:g} {unit}, it may reach D")
    elif any(stated) and cert:
        parts.append("the stated uncertainty is covered for every element")
    est = run.smallest("margin", virtual) if run.has_field("margin") else None
    if est:
        b, t = est
        q = QUALIFIERS.get("margin", "")
        parts.append(f"the paper's {q}: {num(b.value, run.element(b.key).unit)} ({b.key}, at "
                     f"t = {seconds(t)}; no guarantee)" + _estimate_unc(run, b.key, b.value))
    return "; ".join(parts) + ".", bool(short)


def _estimate_unc(run: Run, key: str, value: float) -> str:
    u = element_uncertainty(run.element(key), run.uncertainty)
    if u is None:
        return ""
    unit = run.element(key).unit
    return (f", the stated {u:g} {unit} is not below it: it may reach D" if u >= value else
            f", the stated {u:g} {unit} is below it")


# -- the bottleneck table ---------------------------------------------------------------------
def bottleneck_table(run: Run) -> Table:
    has_exact = run.has_field("exact")
    exact_at = run.summary.get("exact_at_bottlenecks") if run.kind == "validate" else None
    where = " (away from D)" if run.singular else " (outside D)"
    header = ["", "element", f"smallest certified radius{where}", "at t"]
    if has_exact:
        header.append(f"smallest exact margin{where}")
    header += [f"the paper's first-order estimate, smallest{where}", "at t",
               "stated uncertainty"]
    if exact_at is not None:
        header += ["exact margin at validate's bottleneck tick (smallest first-order outside D)",
                   "first-order / exact",
                   "constant offsets (× the bound) that enter D"]
    rows = []
    for key, what, virtual in GROUPS:
        picks = []
        cert = run.smallest("certified", virtual) if _certified_name(run) else None
        first = run.smallest("margin", virtual) if run.has_field("margin") else None
        if cert:
            picks.append((f"{what}: smallest certified radius", cert[0].key,
                          f"bottleneck-{key}-certified"))
        if first:
            picks.append((f"{what}: the paper's bottleneck (first-order)", first[0].key,
                          f"bottleneck-{key}"))
        if not picks:
            rows.append(row([what, "none (every margin unbounded)"] + [""] * (len(header) - 2)))
            continue
        for label, name, rid in picks:
            rows.append(_bottleneck_row(run, label, name, virtual, has_exact,
                                        exact_at if rid == f"bottleneck-{key}" else None,
                                        exact_at is not None, key, rid))
    return table(header, rows, id="bottlenecks")


def _bottleneck_row(run: Run, label: str, name: str, virtual: bool, has_exact: bool,
                    exact_at: dict | None, validate: bool, key: str, rid: str):
    e = run.element(name)
    k = [x.key for x in run.group(virtual)].index(name)
    u = element_uncertainty(e, run.uncertainty)
    cells: list[Any] = [label, name]
    c_val, c_t = (run.minima("certified", virtual) if _certified_name(run) else (None, None))
    cv = float(c_val[k]) if c_val is not None else None
    cells += [cell(num(cv, e.unit, "unbounded" if c_val is not None else "—"),
                   "n below" if u and cv is not None and cv < u else "n", data_field="certified"),
              cell(seconds(c_t[k]) if c_t else "—", "n")]
    if has_exact:
        x_val, _ = run.minima("exact", virtual)
        cells.append(cell(num(float(x_val[k]), e.unit), "n", data_field="exact"))
    m_val, m_t = run.minima("margin", virtual)
    cells += [cell(num(float(m_val[k]), e.unit), "n", data_field="margin"),
              cell(seconds(m_t[k]), "n"),
              cell("none stated" if u is None else f"{u:g} {e.unit}", "n")]
    if validate:
        if exact_at is not None:
            step = "virtual_bottleneck_step" if virtual else "joint_bottleneck_step"
            ex = exact_at.get(step) or {}
            hit = next((r for r in ex.get("joints", []) + ex.get("virtual_joints", [])
                        if r["name"] == name), None)
            runs = run.summary.get("virtual_offsets" if virtual else "joint_offsets") or []
            cells += [cell([num(hit["exact"], e.unit, "no crossing within range"),
                            f"(t = {seconds(ex.get('t'))})"] if hit else "—",
                           "n", data_field="exact_at_step"),
                      cell(num(hit["ratio"], "", "—") if hit else "—", "n"),
                      offsets_text(runs)]
        else:
            cells += ["", "", ""]
    return row(cells, id=rid, data_bottleneck=name,
               class_="hot" if rid == f"bottleneck-{key}-certified" else None)


def offsets_text(runs: list) -> str:
    if not runs:
        return "—"
    enter = [f"{r['factor']:g}" for r in runs if r["enters_singular_region"]]
    stay = [f"{r['factor']:g}" for r in runs if not r["enters_singular_region"]]
    return f"enter: {', '.join(enter) or 'none'}; stay outside: {', '.join(stay) or 'none'}"


# -- the box --------------------------------------------------------------------------------
def box_section(run: Run) -> dict[str, Any]:
    """{"text": [...], "table": Table | None, "witness": Table | None, "other": Table | None}."""
    box = run.box
    if box is None:
        return {"text": ["The model gives no box certificate."], "table": None,
                "witness": None, "other": None}
    if not box.get("stated"):
        return {"text": [_box_line(run)], "table": None, "witness": None, "other": None}
    n = box.get("outcome_counts") or {}
    total = sum(n.values())
    meaning = {"certified": "certified scale s ≥ 1: every combination of errors within the "
                            "stated uncertainties keeps λmin ≥ λ0",
               "not_certified": "s < 1 (or no certificate): some combination may reach D",
               "unsafe": "a configuration of the box is inside D (the nominal one, or a "
                         "witness found by validate)"}
    rows = [row([o.replace("_", " "), cell(str(n.get(o, 0)), "n"),
                 cell(f"{100 * n.get(o, 0) / total:.1f} %" if total else "—", "n"),
                 meaning.get(o, "")], id=f"box-{o}") for o in OUTCOMES]
    rows.append(row(["smallest certified scale s", cell(num(box.get("min_certified_scale"), "",
                                                            "none (no certificate)"), "n"),
                     cell(f"t = {seconds(box.get('min_at_t'))}", "n"),
                     f"tick {box.get('min_at_tick')}"], id="box-scale"))
    if box.get("reason"):
        rows.append(row(["why not certifiable", box["reason"], "", ""]))
    witness = None
    u = box.get("first_unsafe")
    if u:
        units = {e.key: e.unit for e in run.model.elements}
        witness = table(["element", "error of the witness"],
                        [[k, cell(num(v, units.get(k, "")), "n")]
                         for k, v in (u.get("witness") or {}).items()], id="box-witness")
    extra = [(k, v) for k, v in box.items() if k not in _BOX_SHOWN]
    other = table(["field", "value"], [[k, _plain(v)] for k, v in extra], id="box-other") \
        if extra else None
    text = [_box_line(run)]
    if run.kind == "replay":
        text.append("replay counts a tick unsafe when its nominal configuration is inside D; "
                    "validate also searches the box for a witness.")
    return {"text": text, "table": table(["outcome", "ticks", "share", "meaning"], rows,
                                          id="box"),
            "witness": witness, "other": other,
            "first_unsafe": (f"first unsafe tick {u.get('tick')} at t = {seconds(u.get('t'))}: "
                             f"λmin {num(u.get('lambda_min'))} at the witness, these errors "
                             "(within the stated uncertainties):") if u else None}


def _plain(v: Any) -> str:
    if isinstance(v, float):
        return num(v, "", "unbounded")
    if isinstance(v, dict):
        return ", ".join(f"{k} {_plain(x)}" for k, x in v.items())
    return str(v)


# -- the region -----------------------------------------------------------------------------
def region_section(run: Run) -> dict[str, Any]:
    """{"text": [...], "table": Table | None} of the intervals inside D."""
    res = (f" (one point per {run.stride} ticks: intervals are to that resolution)"
           if run.stride > 1 else "")
    near = run.closest_approach()
    if not run.singular:
        return {"text": [f"Never inside D: the smallest λmin {num(run.lam_min)} at t = "
                         f"{seconds(run.lam_t)} is its closest approach."], "table": None}
    iv = run.intervals()
    inside_s = sum(i.duration for i in iv)
    text = [f"{len(iv)} interval(s) inside D, {inside_s:.3f} s in all{res}; "
            f"{run.singular} of {run.ticks} ticks."]
    text.append("Closest approach outside D, not counting the way into and out of it (where "
                "every margin falls to 0 only because λmin is crossing λ0): "
                + (f"λmin {num(near[0])} at t = {seconds(near[1])}; the smallest margins "
                   "in the bottleneck table and on the plots' ▼ are taken over these ticks."
                   if near else "none (every tick outside D is on the way into or out of it)."))
    rows = [row([cell(str(k + 1), "n"), cell(seconds(i.start_t), "n"),
                 cell(seconds(i.end_t), "n"), cell(f"{i.duration:.3f} s", "n"),
                 cell(str(i.points), "n"), cell(num(i.deepest), "n")],
                data_interval=str(k))
            for k, i in enumerate(iv[:MAX_INTERVALS])]
    if len(iv) > MAX_INTERVALS:
        text.append(f"The first {MAX_INTERVALS} intervals are listed; {len(iv) - MAX_INTERVALS} "
                    "more are in the plots.")
    points = "ticks" if run.stride == 1 else f"points (× {run.stride} ticks)"
    return {"text": text, "table": table(["#", "enters at", "last inside", "duration", points,
                                          "deepest λmin"], rows, id="region")}


