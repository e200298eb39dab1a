"""PNG plots of replay and validate results, in the style of the paper's Figs. 7-13.

matplotlib with the Agg backend (no display, no ROS). Conventions shared by every plot:

* labels and units come from the schema (:attr:`OutputField.label`, :meth:`OutputField.unit_of`)
  and the elements' own units, never retyped; the first-order margin is always marked as a
  first-order estimate (:func:`field_label`);
* the singular region D is shaded on every time plot: a horizontal band below λ0 on λmin plots,
  a vertical band over the ticks inside D on margin and sensitivity plots (margins are 0 there,
  which a log axis cannot draw);
* unbounded margins (inf) are gaps and never set the axis scale; margins use a log axis clipped
  to the range that holds the informative part of the data, with an off-scale note when
  something is cut;
* one colour per joint (by its index in the chain) on every plot, one colour per axis x, y, z
  (tx and rx share a hue) on every panel; full element names; legends outside the axes;
* a dotted line at the configured uncertainty (``uncertainty``: ``joint`` in rad (m for a
  prismatic joint), ``translation`` in m, ``rotation`` in rad; None or absent: no line).
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from singularity_monitor.core.elements import Element
from singularity_monitor.core.schema import OutputField
from singularity_monitor.offline.region import away_from_region, runs

__all__ = ["AXIS_COLORS", "D_COLOR", "LAYER_STYLE", "QUALIFIERS", "box_plot",
           "element_uncertainty", "field_label", "joint_color", "lambda_axes", "lambda_unit",
           "margin_limits", "pyplot", "replay_plots", "save", "shade_inside",
           "stated_uncertainty", "text", "wrap_name"]

#: One hue per joint, by chain index (tab10 without its red, which marks the singular region).
JOINT_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf",
                "#bcbd22", "#7f7f7f", "#393b79", "#637939", "#8c6d31")
#: One hue per Cartesian axis: tx and rx share x's, and so on (every geometry panel).
AXIS_COLORS = {"x": "#1f77b4", "y": "#ff7f0e", "z": "#2ca02c"}
#: The singular region D (eq. 5): the λ0 line and the shaded band.
D_COLOR = "#d62728"
UNCERTAINTY_STYLE: dict[str, Any] = {"color": "black", "ls": ":", "lw": 1.6}
#: Qualifiers shown with a field's schema label wherever it appears (plots and report.html).
QUALIFIERS = {"margin": "first-order estimate"}

LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0,
           "fontsize": 8, "frameon": False}


def pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def field_label(f: OutputField) -> str:
    """The field's schema label, with its qualifier ("first-order estimate") when it has one."""
    q = QUALIFIERS.get(f.name)
    return f"{f.label}, {q}" if q and q not in f.label else f.label


def _field(model, name: str) -> OutputField:
    return next(f for f in model.fields if f.name == name)


def _axis_label(f: OutputField, element: Element | None = None, units: str = "") -> str:
    """'<label> [<unit>]' from the schema (the qualifier on a second line); ``units``
    overrides the unit (a group of elements with different units)."""
    q = QUALIFIERS.get(f.name)
    unit = units or f.unit_of(element)
    return f"{f.label}\n{q} [{unit}]" if q and q not in f.label else f"{f.label} [{unit}]"


#: What λmin's unit is made of for each choice of rows: J's translation rows are in m/rad for
#: a revolute joint (1 for a prismatic one), its rotation rows in rad/rad = 1.
_ROWS_UNITS = {"full": "translation rows m²/rad²{p}, rotation rows 1",
               "translation": "m²/rad²{p}", "rotation": "1 (rad²/rad²)"}


def lambda_unit(model) -> str:
    """The unit of λmin: the schema's (J J^T written J Jᵀ) and what it is for these rows."""
    u = _field(model, "lambda_min").unit_of().replace("J^T", "Jᵀ")
    detail = _ROWS_UNITS.get(model.settings.rows)
    if not detail:
        return u
    prismatic = any(e.is_translation for e in model.joint_elements)
    return f"{u}: " + detail.format(p=" (1 from prismatic joints)" if prismatic else "")


def text(s: str) -> str:
    """A string from the bag as matplotlib text: a '$' cannot start mathtext."""
    return s.replace("$", r"\$")


def wrap_name(name: str, width: int = 26) -> str:
    """An element key as a label, broken at '_' or '/' into lines of about ``width``
    characters (the whole name is kept)."""
    if len(name) <= width:
        return text(name)
    lines, line = [], ""
    for part in _parts(name, width):
        if line and len(line) + len(part) > width:
            lines.append(line)
            line = ""
        line += part
    lines.append(line)
    return text("\n".join(lines))


def _parts(name: str, width: int = 26) -> list[str]:
    out, cur = [], ""
    for ch in name:
        cur += ch
        if ch in "_/" or len(cur) >= width:  # a long run without '_' or '/' is cut too
            out.append(cur)
            cur = ""
    return out + ([cur] if cur else [])


def short_name(name: str, width: int = 60) -> str:
    """``name`` cut to ``width`` characters with an ellipsis (a title's one-line mention)."""
    return text(name if len(name) <= width else name[:width - 1] + "…")


def plot_file_name(prefix: str, name: str) -> str:
    """``<prefix>_<name>.png`` for a name from the bag: unchanged for a plain name
    (letters, digits, ``._-``, up to 80 characters); otherwise those characters (others as
    ``_``, cut to 80) plus a hash of the whole name, so two names never share a file and no
    name makes a path component over the file system's 255 bytes (issue 16)."""
    import hashlib
    import re

    safe = re.sub(r"[^A-Za-z0-9._-]", "_", name)[:80]
    if safe == name:
        return f"{prefix}_{name}.png"
    digest = hashlib.sha1(name.encode("utf-8", "surrogatepass")).hexdigest()[:10]
    return f"{prefix}_{safe}-{digest}.png"


def joint_color(index: int) -> str:
    return JOINT_COLORS[index % len(JOINT_COLORS)]


def element_uncertainty(element: Element, uncertainty: Mapping[str, Any] | None
                        ) -> float | None:
    """The configured uncertainty of ``element`` (its own unit), or None. ``uncertainty``:
    ``joint`` / ``translation`` / ``rotation`` (None: not stated), and ``joints`` {name:
    value} when the joints' uncertainties were given one per joint (:func:`stated_uncertainty`)."""
    if not uncertainty:
        return None
    if not element.is_virtual:
        per = uncertainty.get("joints")
        if per:
            v = per.get(element.key)
            return None if v is None else float(v)
        key = "joint"
    else:
        key = "translation" if element.is_translation else "rotation"
    v = uncertainty.get(key)
    return None if v is None else float(v)


def stated_uncertainty(model) -> dict[str, Any]:
    """The model's stated uncertainties (MarginSettings.uncertainty) for plots, reports and
    summary.json: None where not stated (0)."""
    u = model.settings.uncertainty
    out: dict[str, Any] = {"translation": u.translation or None, "rotation": u.rotation or None}
    if isinstance(u.joint, tuple):
        out["joint"] = None
        out["joints"] = dict(zip(model.joint_names, u.joint))
    else:
        out["joint"] = u.joint or None
    return out


def shade_inside(ax, t: np.ndarray, inside: np.ndarray, label: bool = True) -> None:
    """Vertical bands over the times inside D (a lone point gets half a step each side)."""
    if len(t) == 0 or not inside.any():
        return
    step = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    for k, (a, b) in enumerate(runs(inside)):
        ax.axvspan(t[a] - step / 2, t[b - 1] + step / 2, color=D_COLOR, alpha=0.13, lw=0,
                   label="inside the singular region D (margins 0)" if label and k == 0
                   else None)


def lambda_axes(ax, t, lam, lambda_0, model, label="λmin (recorded)", color="black") -> None:
    ax.plot(t, lam, color=color, lw=1.4, label=label)
    ax.axhline(lambda_0, color=D_COLOR, ls="--", lw=1.2, label=f"λ0 = {lambda_0:g}")
    ax.axhspan(0, lambda_0, color=D_COLOR, alpha=0.10, lw=0,
               label="singular region D: λmin < λ0 (eq. 5)")
    ax.set_xlabel("time [s]")
    import textwrap

    label = f"{_field(model, 'lambda_min').label} [{lambda_unit(model)}]"
    ax.set_ylabel("\n".join(textwrap.wrap(label, 44)), fontsize=9)
    ax.grid(alpha=0.3)


def margin_limits(values: np.ndarray, extra: Sequence[float] = ()) -> tuple[float, float, bool]:
    finite = values[np.isfinite(values) & (values > 0)]
    extra = [float(v) for v in extra if v is not None and v > 0]
    if finite.size == 0:
        lo, hi = 1e-3, 1.0
        if extra:
            lo, hi = min(extra) / 3, max(extra) * 3
        return lo, hi, False
    lo = float(finite.min()) / 2
    hi_data = float(finite.max())
    hi = min(hi_data, float(np.percentile(finite, 90)) * 20)
    hi = max(hi, lo * 100)
    if extra:
        lo = min(lo, min(extra) / 2)
        hi = max(hi, max(extra) * 1.5)
    return lo, hi * 1.5, hi_data > hi * 1.5


#: How each margin series is drawn when several share an axis (one colour per element):
#: the guarantees solid and dotted, the paper's first-order estimate dashed.
LAYER_STYLE: dict[str, dict[str, Any]] = {
    "certified": {"ls": "-", "lw": 1.5},
    "exact": {"ls": (0, (4, 1.5, 1, 1.5)), "lw": 1.4},
    "margin": {"ls": (0, (5, 2.5)), "lw": 1.0, "alpha": 0.85}}
LAYER_TEXT = {"certified": "certified radius (a guarantee)", "exact": "exact margin",
              "margin": "first-order estimate (the paper's)"}


def _margin_axes(ax, t, layers: Sequence[tuple[str, np.ndarray]], names: Sequence[str],
                 colors: Sequence[str], ylabel: str, title: str, inside: np.ndarray,
                 uncertainty: float | None = None, unc_label: str = "",
                 minima: Sequence[tuple[float, float] | None] | None = None,
                 away: np.ndarray | None = None) -> bool:
    """Margin series on a log axis, one colour per element and one line style per series
    (``layers``: (field name, (N, k) values), the first the lead); ▼ at each element's
    smallest lead value away from D (``minima``: its exact (value, t) from summary.json when
    the run stays outside D; else the smallest plotted point not on the way into or out of
    D (``away``: :func:`~singularity_monitor.offline.region.away_from_region`), so the markers
    do not pile up on the ticks next to D's boundary). Returns whether larger values are
    off-scale."""
    lead = layers[0][1]
    entered = bool(np.asarray(inside).any())
    if not entered:
        away = None
    extra = [uncertainty] if uncertainty else []
    if not entered:
        extra += [m[0] for m in (minima or []) if m and m[0] > 0]
    lo, hi, clipped = margin_limits(np.concatenate([v.ravel() for _, v in layers]), extra)
    shade_inside(ax, t, inside)
    multi = len(layers) > 1
    for k, name in enumerate(names):
        color = colors[k]
        drawn = False
        for fname, values in layers:
            col = values[:, k]
            masked = np.where(np.isfinite(col) & (col > 0), col, np.nan)
            if np.isnan(masked).all():
                continue
            style = LAYER_STYLE.get(fname, {"ls": "-", "lw": 1.2}) if multi else {"lw": 1.2}
            ax.plot(t, masked, color=color, **style)
            drawn = True
        col = lead[:, k]
        masked = np.where(np.isfinite(col) & (col > 0), col, np.nan)
        if not drawn or np.isnan(masked).all():  # unbounded wherever it is not 0 (inside D)
            what = "unbounded" if np.isinf(col).any() else "0: inside D"
            ax.plot([], [], color=color, label=f"{wrap_name(name)} ({what})")
            continue
        ax.plot([], [], color=color, lw=2, label=wrap_name(name))
        smallest = minima[k] if minima else None
        if not entered and smallest:
            ax.plot(smallest[1], smallest[0], "v", color=color, ms=6)
            continue
        pick = np.where(away, masked, np.nan) if away is not None else masked
        if not np.isnan(pick).all():
            k_min = int(np.nanargmin(pick))
            ax.plot(t[k_min], pick[k_min], "v", color=color, ms=6)
    if multi:
        for fname, _ in layers:
            ax.plot([], [], color="0.3", **LAYER_STYLE.get(fname, {}),
                    label=LAYER_TEXT.get(fname, fname))
    if uncertainty:
        ax.axhline(uncertainty, **UNCERTAINTY_STYLE, label=unc_label)
    lead_text = LAYER_TEXT.get(layers[0][0], layers[0][0]).split(" (")[0]
    ax.plot([], [], "v", color="0.3", ms=6,
            label=f"smallest {lead_text}" + (" away from D" if entered else " outside D"))
    ax.plot([], [], ls="none", label="gaps: unbounded (λ' ≈ 0)"
            + ("\nlarger values off-scale" if clipped else ""))
    ax.set_yscale("log")
    ax.set_ylim(lo, hi)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, which="both")
    return clipped


def _group_units(elements: Sequence[Element]) -> str:
    return " or ".join(sorted({e.unit for e in elements}, reverse=True))


def _unc_label(value: float, what: str, units: str) -> str:
    if " or " in units:  # joints of both kinds: the value is in each joint's own unit
        units = "(rad; m for a prismatic joint)"
    return f"configured {what} uncertainty {value:g} {units}"


def _minima(summary: dict | None, f: OutputField, keys: Sequence[str]
            ) -> list[tuple[float, float] | None] | None:
    """(smallest value outside D, its t) of ``f`` per element key from summary.json."""
    if not summary or not f.summary:
        return None
    entries = {**summary.get("joints", {}), **summary.get("virtual_joints", {})}
    out: list[tuple[float, float] | None] = []
    for key in keys:
        e = entries.get(key, {})
        at = e if f"{f.name}_at" not in e else e[f"{f.name}_at"]  # the primary's at the top
        v, t = e.get(f"min_{f.name}"), (at or {}).get("t")
        out.append((float(v), float(t)) if v is not None and t is not None else None)
    return out


def replay_plots(out_dir: Path, model, series, locations: Sequence[str],
                 uncertainty: Mapping[str, float | None] | None = None,
                 summary: dict | None = None) -> list[str]:
    """Write lambda_min.png (Fig. 9), joint_dlambda.png (Fig. 7), joint_margins.png (Fig. 8)
    and geometry_<location>.png (Figs. 10-12) for each location; returns the file names.
    ``summary``: replay's summary dict, whose exact minima place the ▼ markers."""
    plt = pyplot()
    out_dir = Path(out_dir)
    files: list[str] = []
    if series is None or len(series.t) == 0:
        return files
    t, lam = series.t, series["lambda_min"]
    nj = model.n_joints
    dl = series["dlambda"]
    f_dl, f_mg = _field(model, "dlambda"), _field(model, "margin")
    joints = list(model.joint_elements)
    names = list(model.joint_names)
    jcolors = [joint_color(k) for k in range(nj)]
    l0 = model.settings.lambda_0
    inside = lam < l0
    away = away_from_region(lam, l0)
    stride = (f"\n(one point per {series.stride} ticks: the smallest λmin and margins, the "
              "largest |λ'|)" if series.stride > 1 else "")
    rows = f"{model.settings.rows} rows, {model.settings.reference} Jacobian"

    fig, ax = plt.subplots(figsize=(11, 4.5))
    lambda_axes(ax, t, lam, l0, model)
    ax.set_ylim(0, max(float(np.max(lam)) * 1.05, l0 * 2))
    k = int(np.argmin(lam))
    ax.plot(t[k], lam[k], "v", color="black", ms=7,
            label=f"smallest: {lam[k]:.4g} at t = {t[k]:.2f} s")
    ax.set_title(f"Smallest eigenvalue of J Jᵀ over the trajectory ({rows})"
                 f"{stride}",
                 fontsize=10)
    ax.legend(**LEGEND)
    files.append(save(fig, out_dir / "lambda_min.png"))

    fig, ax = plt.subplots(figsize=(11, 4.5))
    shade_inside(ax, t, inside)
    for j in range(nj):
        d = dl[:, j]
        zero = bool(np.all(np.abs(d) < 1e-12))
        ax.plot(t, d, lw=1.2, color=jcolors[j], label=wrap_name(names[j]) + (" (≡ 0)" if zero
                                                                            else ""))
    ax.axhline(0, color="0.4", lw=0.8)
    ax.set_xlabel("time [s]")
    ax.set_ylabel(_axis_label(f_dl, units=f_dl.unit.format(unit=_group_units(joints))))
    ax.set_title(f"Sensitivity of λmin to each joint λ'j (eq. 11, cf. Fig. 7)"
                 f"{stride}",
                 fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(**LEGEND)
    files.append(save(fig, out_dir / "joint_dlambda.png"))

    fig, ax = plt.subplots(figsize=(11, 4.5))
    units = f_mg.unit.format(unit=_group_units(joints))
    u = element_uncertainty(joints[0], uncertainty) if joints else None
    layers = _layers(series, slice(0, nj))
    lead = _field(model, layers[0][0])
    shown = " and ".join(LAYER_TEXT[n].split(" (")[0] for n, _ in layers[:-1])
    _margin_axes(ax, t, layers, names, jcolors, _axis_label(lead, units=units),
                 (f"{shown.capitalize()} (a guarantee) beside the paper's " if len(layers) > 1
                  else "") + f"γθj = |(λ0 − λmin)/λ'j| (Theorem 1, eq. 9, cf. Fig. 8), "
                 f"{QUALIFIERS['margin']}{stride}", inside, u,
                 _unc_label(u, "joint", units) if u else "", _minima(summary, lead, names),
                 away)
    ax.legend(**LEGEND)
    files.append(save(fig, out_dir / "joint_margins.png"))

    for loc in locations:
        idx = [k for k, e in enumerate(model.virtual_elements) if e.location == loc]
        if not idx:
            continue
        files.append(_geometry_plot(plt, out_dir, model, loc, idx, t, series, inside,
                                    away, uncertainty, stride, summary))
    if "certified_scale" in series.values and ((summary or {}).get("box") or {}).get("stated"):
        files.append(box_plot(out_dir / "box_scale.png", t, series["certified_scale"],
                              series["box_outcome"], inside, stride))
    return files


def _layers(series, part: slice) -> list[tuple[str, np.ndarray]]:
    """The margin series of a group to draw together: the certified radius (the guarantee,
    the lead), the exact margin when computed (replay --exact) and the first-order estimate,
    each present in the series."""
    return [(name, series[name][:, part]) for name in ("certified", "exact", "margin")
            if name in series.values]


def _geometry_plot(plt, out_dir: Path, model, loc: str, idx: list[int], t, series, inside,
                   away, uncertainty, stride: str, summary: dict | None) -> str:
    """2 x 2 panels: sensitivity (top) and margins (bottom: the certified radius beside the
    first-order bound, :func:`_layers`) of the translation axes
    (left, m) and the rotation axes (right, rad) of the uncertainty chain after ``loc``; one
    legend for all four (the axis colours are shared: tx and rx are both x's)."""
    from matplotlib.artist import Artist
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    nj = model.n_joints
    dl, mg = series["dlambda"], series["margin"]
    f_dl = _field(model, "dlambda")
    els = model.virtual_elements
    fig = plt.figure(figsize=(14, 8.5))
    gs = fig.add_gridspec(2, 3, width_ratios=[1, 1, 0.36])
    a_t = fig.add_subplot(gs[0, 0])
    axes = [[a_t, fig.add_subplot(gs[0, 1], sharex=a_t)],
            [fig.add_subplot(gs[1, 0], sharex=a_t), fig.add_subplot(gs[1, 1], sharex=a_t)]]
    handles: list[Artist] = [
        Line2D([], [], color=AXIS_COLORS[a], lw=1.6, label=f"{a} axis: t{a}, r{a}")
        for a in "xyz"]
    clipped = False
    for c, (what, pick) in enumerate((("translation", lambda e: e.is_translation),
                                      ("rotation", lambda e: not e.is_translation))):
        sel = [k for k in idx if pick(els[k])]
        a1, a2 = axes[0][c], axes[1][c]
        if not sel:
            a1.axis("off")
            a2.axis("off")
            continue
        e0 = els[sel[0]]
        colors = [AXIS_COLORS[els[k].axis[1]] for k in sel]
        shade_inside(a1, t, inside)
        for k, color in zip(sel, colors):
            a1.plot(t, dl[:, nj + k], lw=1.2, color=color)
        a1.axhline(0, color="0.4", lw=0.8)
        a1.set_ylabel(_axis_label(f_dl, e0))
        a1.set_title(f"{what}s t*: sensitivity λ̃' (eq. 15-16)" if c == 0 else
                     f"{what}s r*: sensitivity λ̃' (eq. 15-16)", fontsize=10)
        a1.grid(alpha=0.3)
        a1.tick_params(labelbottom=False)
        u = element_uncertainty(e0, uncertainty)
        layers = [(n, v[:, [nj + k for k in sel]]) for n, v in
                  _layers(series, slice(None))]
        lead = _field(model, layers[0][0])
        clipped |= _margin_axes(
            a2, t, layers, [els[k].axis for k in sel], colors, _axis_label(lead, e0),
            f"{what}s: " + ("certified radius, " if len(layers) > 1 else "")
            + f"bound γα (eq. 14{', cf. Fig. 12' if c == 0 else ''})",
            inside, u, "", _minima(summary, lead, [els[k].key for k in sel]), away)
        if u:
            handles.append(Line2D([], [], **UNCERTAINTY_STYLE,
                                  label=f"configured {what} uncertainty {u:g} {e0.unit}"))
        for k in sel:  # unbounded or always-inside axes are named in the legend
            col = mg[:, nj + k]
            if not np.isfinite(col).any():
                handles.append(Line2D([], [], ls="none", label=f"{els[k].axis}: unbounded"))
    if inside.any():
        handles.append(Patch(color=D_COLOR, alpha=0.13,
                             label="inside the singular region D\n(margins 0)"))
    for name, _ in _layers(series, slice(0, 0)):
        handles.append(Line2D([], [], color="0.3", **LAYER_STYLE[name], label=LAYER_TEXT[name]))
    handles.append(Line2D([], [], ls="none", marker="v", color="0.3",
                          label="smallest " + LAYER_TEXT[_layers(series, slice(0, 0))[0][0]]
                          .split(" (")[0] + (" away from D" if inside.any() else
                                              " outside D")))
    handles.append(Line2D([], [], ls="none", label="gaps: unbounded (λ' ≈ 0)"
                          + ("\nlarger values off-scale" if clipped else "")))
    lax = fig.add_subplot(gs[:, 2])
    lax.axis("off")
    lax.legend(handles=handles, loc="upper left", fontsize=9, frameon=False)
    fig.suptitle(f"Geometry error after {short_name(loc)}: uncertainty chain of six virtual "
                 f"joints (eq. 6), certified radii beside first-order estimates{stride}",
                 fontsize=11)
    return save(fig, out_dir / plot_file_name("geometry", loc))


def box_plot(path: Path, t: np.ndarray, scale: np.ndarray, outcome: np.ndarray,
             inside: np.ndarray, stride: str = "") -> str:
    """The uncertainty box over time (docs/certified.md §4): the certified scale s on a log
    axis (s ≥ 1: every combination of the stated errors is certified; below the s = 1 line
    shaded: not certified), unsafe ticks in D's red, no-certificate ticks (NaN) marked at the
    bottom, the ticks inside D shaded."""
    plt = pyplot()
    scale = np.asarray(scale, dtype=float)
    outcome = np.asarray(outcome)
    fig, ax = plt.subplots(figsize=(11, 4.2))
    shade_inside(ax, t, inside)
    good = np.isfinite(scale) & (scale > 0)
    ax.plot(t, np.where(good, scale, np.nan), color="#1f77b4", lw=1.4,
            label="certified scale s of the stated box")
    ax.axhline(1.0, color="black", ls="--", lw=1.1, label="s = 1: the stated errors")
    vals = scale[good]
    lo = min(float(vals.min()) / 2, 0.5) if vals.size else 0.1
    hi = max(float(np.percentile(vals, 95)) * 3, 2.0) if vals.size else 10.0
    ax.axhspan(lo / 10, 1.0, color="#e0a000", alpha=0.10, lw=0,
               label="s < 1: not certified for the stated errors")
    unsafe = outcome == 2
    if unsafe.any():
        ax.plot(t[unsafe], np.full(int(unsafe.sum()), lo * 1.2), "|", color=D_COLOR, ms=10,
                label=f"unsafe ({int(unsafe.sum())} points): a point of the box inside D")
    nan = np.isnan(scale)
    if nan.any():
        ax.plot(t[nan], np.full(int(nan.sum()), lo * 1.5), "x", color="0.3", ms=5,
                label="no certificate")
    counts = [int((outcome == k).sum()) for k in range(3)]
    ax.set_yscale("log")
    ax.set_ylim(lo, hi)
    ax.set_xlabel("time [s]")
    ax.set_ylabel("certified scale s [1]")
    ax.set_title(f"Uncertainty box per point: {counts[0]} certified, {counts[1]} not certified, "
                 f"{counts[2]} unsafe{stride}", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(**LEGEND)
    return save(fig, Path(path))


def save(fig, path: Path) -> str:
    """Write ``fig`` as ``path`` whole or not at all: to ``.<name>.part`` first, renamed
    into place; any failure (a full disk: PIL's error, an OSError) removes the part file and
    raises ReplayError with one line."""
    import matplotlib.pyplot as plt

    from singularity_monitor.errors import ReplayError

    path = Path(path)
    tmp = path.with_name(f".{path.name}.part")
    try:
        fig.tight_layout()
        with open(tmp, "wb") as handle:
            fig.savefig(handle, dpi=110, format=path.suffix.lstrip(".") or "png")
        tmp.replace(path)
    except Exception as exc:  # noqa: BLE001 - PIL/matplotlib wrap the OSError differently
        try:
            tmp.unlink(missing_ok=True)
        except OSError:
            pass
        text = str(exc).strip()
        why = getattr(exc, "strerror", None) or (text.splitlines()[0] if text else
                                                  type(exc).__name__)
        raise ReplayError(f"cannot write {path}: {why}") from None
    finally:
        plt.close(fig)
    return path.name
