"""``fleet_report.html``: the bags ranked by worst margin and histograms across the fleet.

One self-contained file (the figures are PNGs embedded as data URIs, no script, no external
resource), rendered from the package's jinja2 template ``fleet_report.html`` with autoescape
(every string from a bag escaped), with the conventions of the single-bag report.html and
plots (:mod:`singularity_monitor.offline.plots`): the uncertainty box (the guarantee) before
the paper's first-order bottleneck per bag, λ0 and the singular region D in D's red, log
axes for λmin and margins, full joint names.
"""
from __future__ import annotations

import base64
import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from singularity_monitor.core.schema import field
from singularity_monitor.offline.fleet.summary import primary_field, ranked
from singularity_monitor.offline.plots import D_COLOR, field_label
from singularity_monitor.offline.report.render import render, write_atomic
from singularity_monitor.offline.report.views import Row, cell, row, table

__all__ = ["box_sentence", "chain_entry", "verdict", "write_report"]

def _png(fig) -> str:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90, bbox_inches="tight")
    return "data:image/png;base64," + base64.b64encode(buf.getvalue()).decode()


def _fmt(v: Any, digits: int = 4) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        if not math.isfinite(v):
            return "unbounded" if v > 0 else str(v)
        return f"{v:.{digits}g}"
    return str(v)


def _figures(rows: Sequence[dict], hist: np.ndarray | None, lambda_0: float | None,
             bins: np.ndarray) -> str:
    """The four histograms as one PNG data URI."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    p = primary_field()
    ok = [r for r in rows if not r.get("error")]
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5))
    ax = axes[0, 0]
    if hist is not None and hist.sum():
        inner = hist[1:-1]
        ax.bar(bins[:-1], inner, width=np.diff(bins), align="edge", color="C0")
        ax.set_xscale("log")
        used = np.flatnonzero(inner)
        if used.size:  # the occupied decades, and one either side
            ax.set_xlim(bins[max(used[0] - 10, 0)], bins[min(used[-1] + 11, len(bins) - 1)])
        under = int(hist[0])
        ax.set_title(f"λmin of every tick ({int(hist.sum()):,} ticks"
                     + (f"; {under:,} below 1e-8" if under else "") + ")")
    else:
        ax.set_title("λmin of every tick (none)")
    ax.set_xlabel("λmin(J Jᵀ)")
    ax.set_ylabel("ticks")
    for a, key, title, log in ((axes[0, 1], "lambda_min", "smallest λmin per bag", True),
                               (axes[1, 0], f"bottleneck_joint_{p}",
                                "bottleneck joint's smallest margin per bag", True),
                               (axes[1, 1], "singular_fraction",
                                "fraction of ticks in the singular region per bag", False)):
        v = np.array([r[key] for r in ok if r.get(key) is not None], dtype=float)
        v = v[np.isfinite(v)]
        if log:
            v = v[v > 0]
        if v.size:
            edges = np.logspace(math.log10(v.min()) - 0.05, math.log10(v.max()) + 0.05, 31) \
                if log else np.linspace(0, max(float(v.max()), 1e-3), 31)
            a.hist(v, bins=edges, color="C1" if "bottleneck" in key else "C0")
            if log:
                a.set_xscale("log")
        a.set_title(f"{title} ({v.size} bags)")
        a.set_ylabel("bags")
    if lambda_0:
        for a in (axes[0, 0], axes[0, 1]):
            a.axvline(lambda_0, color=D_COLOR, ls="--", lw=1.2, label=f"λ0 = {lambda_0:g}")
            a.legend(fontsize=8)
    units = sorted({str(r["bottleneck_joint_unit"]) for r in ok
                    if r.get("bottleneck_joint_unit")})
    axes[1, 0].set_xlabel(f"{field_label(field(p))} [{', '.join(units) or '-'}]")
    axes[0, 1].set_xlabel("λmin(J Jᵀ)")
    axes[1, 1].set_xlabel("fraction of ticks")
    from matplotlib.ticker import MaxNLocator, NullFormatter

    for a in axes.flat:
        a.grid(alpha=0.3)
        a.xaxis.set_minor_formatter(NullFormatter())
    for a in (axes[0, 1], axes[1, 0], axes[1, 1]):
        a.yaxis.set_major_locator(MaxNLocator(integer=True))
    fig.tight_layout()
    uri = _png(fig)
    plt.close(fig)
    return uri


def _bag_rows(ok: Sequence[dict], p: str) -> list[Row]:
    rows = []
    for k, r in enumerate(ok, 1):
        def margin(prefix: str, r: dict = r) -> str:
            v = r.get(f"{prefix}_{p}")
            return "" if v is None else f"{_fmt(v)} {r.get(f'{prefix}_unit') or ''}".strip()

        stated = r.get("box_certified_ticks") is not None
        rows.append(row([
            cell(str(k), "n"), r["bag"], _fmt(r["robot"]), cell(f"{r['ticks']:,}", "n"),
            cell(_fmt(r["duration_s"]), "n"), cell(_fmt(r["lambda_min"]), "n"),
            cell(_fmt(r["lambda_min_t"]), "n"),
            cell(f"{100 * (r['singular_fraction'] or 0):.2f} %", "n"),
            cell(_box_text(r) if stated else "—", data_field="box"),
            cell(_fmt(r.get("min_certified_scale")) if stated else "—", "n",
                 data_field="min_certified_scale"),
            r["bottleneck_joint"] or "-", cell(margin("bottleneck_joint"), "n"),
            cell(_fmt(r["bottleneck_joint_t"]), "n"), r["bottleneck_geometry"] or "-",
            cell(margin("bottleneck_geometry"), "n"), cell(_fmt(r["bottleneck_geometry_t"]), "n"),
        ], class_="in" if (r.get("singular_ticks") or 0) > 0 else None, data_bag=r["bag"]))
    return rows


def _box_text(r: dict) -> str:
    n = [r.get(f"box_{k}_ticks") or 0 for k in ("certified", "not_certified", "unsafe")]
    head = "certified" if n[1] == n[2] == 0 else ("UNSAFE" if n[2] else "not certified")
    return f"{head}: {n[0]:,} / {n[1]:,} / {n[2]:,}"


def _box_counts(ok: Sequence[dict]) -> tuple[int, int, int]:
    """(bags with unsafe ticks, bags with ticks not certified, bags with a box stated)."""
    return (sum(1 for r in ok if (r.get("box_unsafe_ticks") or 0) > 0),
            sum(1 for r in ok if (r.get("box_not_certified_ticks") or 0) > 0),
            sum(1 for r in ok if r.get("box_certified_ticks") is not None))


def box_sentence(ok: Sequence[dict]) -> str:
    """The fleet's uncertainty-box outcome over the bags read (``ok``), in one sentence."""
    unsafe, not_cert, stated = _box_counts(ok)
    return (f"Uncertainty box (every stated error at once), per bag: {unsafe} of {stated} "
            f"bags have unsafe ticks, {not_cert} have ticks that are not certified."
            if stated else "No bag carries a box certificate.")


def verdict(rows: Sequence[dict]) -> dict[str, Any]:
    """The banner of one fleet run, as the single-bag report's (``{"cls": ok | warn | bad,
    "lines": [...]}``): bad when a bag enters D or has a box witness, warn when a bag could not
    be read or has ticks without a box certificate. The fleet summary has no certified radii
    per element, so no element guarantee enters the level."""
    ok = [r for r in rows if not r.get("error")]
    entering = sum(1 for r in ok if (r.get("singular_ticks") or 0) > 0)
    unsafe, not_cert, _ = _box_counts(ok)
    n, failed = len(rows), len(rows) - len(ok)
    lines = [f"{n} bag{'s' if n != 1 else ''}: {len(ok)} read, {failed} could not be read; "
             f"{entering} of {len(ok)} enter the singular region D.", box_sentence(ok)]
    cls = "bad" if entering or unsafe else ("warn" if len(ok) < len(rows) or not_cert else "ok")
    return {"cls": cls, "lines": lines}


def chain_entry(rows: Sequence[dict]) -> dict[str, Any]:
    """What the chains' page (offline.report.chains) shows of one chain's fleet run."""
    ok = [r for r in rows if not r.get("error")]
    lams = [r["lambda_min"] for r in ok if r.get("lambda_min") is not None]
    first = ok[0] if ok else {}
    return {"base_link": first.get("base_link"), "tip_link": first.get("tip_link"),
            "lambda_0": first.get("lambda_0"),
            "lambda_min": {"min": min(lams) if lams else None}, "verdict": verdict(rows)}


def write_report(out: Path, rows: Sequence[dict], hist: np.ndarray | None,
                 counts: dict[str, int], bins: np.ndarray) -> str:
    """Write ``out/fleet_report.html`` (whole or not at all); its file name."""
    p = primary_field()
    ok = ranked(rows)
    failed = [r for r in rows if r.get("error")]
    lambda_0 = next((r["lambda_0"] for r in ok if r.get("lambda_0") is not None), None)
    ticks = sum(r["ticks"] or 0 for r in ok)
    hours = sum(r["duration_s"] or 0.0 for r in ok) / 3600
    label = field_label(field(p))
    header = ["#", "bag", "robot", "ticks", "duration [s]", "min λmin", "at t [s]",
              "in region", "uncertainty box: certified / not certified / unsafe ticks",
              "smallest certified box scale", "the paper's bottleneck joint", label,
              "at t [s]", "the paper's bottleneck geometry error", label, "at t [s]"]
    bags = table(header, _bag_rows(ok, p), id="bags")
    errors = table(["bag", "error"], [row([r["bag"], r["error"]], class_="err")
                                      for r in failed], id="failed") if failed else None
    text = render(
        "fleet_report.html", title="Fleet report", rows=len(rows), ok=len(ok),
        computed=counts.get("computed", 0), skipped=counts.get("skipped", 0),
        failed=len(failed), ticks=f"{ticks:,}", hours=f"{hours:.2f}",
        lambda_0=None if lambda_0 is None else f"{lambda_0:g}",
        box=box_sentence(ok),
        figure=_figures(rows, hist, lambda_0, bins), label=label, bags=bags, errors=errors)
    return write_atomic(out / "fleet_report.html", text)
