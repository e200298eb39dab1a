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

__all__ = ["AXIS_COLORS", "D_COLOR", "QUALIFIERS", "element_uncertainty", "exact_ratio_plot",
           "field_label", "joint_color", "lambda_unit", "offset_plot", "replay_plots",
           "stated_uncertainty", "text", "three_margins_plot", "wrap_name"]

#: One hue per joint, by chain index (tab10 without its red, which marks the singular region).
JOINT_COLORS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#9467bd", "#8c564b", "#e377c2", "#17becf",
                "#bcbd22", "#7f7f7f", "#393b79", "#637939", "#8c6d31")
#: One hue per Cartesian axis: tx and rx share x's, and so on (every geometry panel).
AXIS_COLORS = {"x": "#1f77b4", "y": "#ff7f0e", "z": "#2ca02c"}
#: The singular region D (eq. 5): the λ0 line and the shaded band.
D_COLOR = "#d62728"
UNCERTAINTY_STYLE = {"color": "black", "ls": ":", "lw": 1.6}
#: Qualifiers shown with a field's schema label wherever it appears (plots and report.html).
QUALIFIERS = {"margin": "first-order estimate"}

_LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0,
           "fontsize": 8, "frameon": False}


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def field_label(f: OutputField) -> str:
    """The field's schema label, with its qualifier ("first-order estimate") when it has one."""
    q = QUALIFIERS.get(f.name)
    return f"{f.label}, {q}" if q else f.label


def _field(model, name: str) -> OutputField:
    return next(f for f in model.fields if f.name == name)


def _axis_label(f: OutputField, element: Element | None = None, units: str = "") -> str:
    """'<label> [<unit>]' from the schema (the qualifier on a second line); ``units``
    overrides the unit (a group of elements with different units)."""
    q = QUALIFIERS.get(f.name)
    unit = units or f.unit_of(element)
    return f"{f.label}\n{q} [{unit}]" if q else f"{f.label} [{unit}]"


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


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs where ``mask`` is true."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def _shade_inside(ax, t: np.ndarray, inside: np.ndarray, label: bool = True) -> None:
    """Vertical bands over the times inside D (a lone point gets half a step each side)."""
    if len(t) == 0 or not inside.any():
        return
    step = float(np.median(np.diff(t))) if len(t) > 1 else 1.0
    for k, (a, b) in enumerate(_runs(inside)):
        ax.axvspan(t[a] - step / 2, t[b - 1] + step / 2, color=D_COLOR, alpha=0.13, lw=0,
                   label="inside the singular region D (margins 0)" if label and k == 0
                   else None)


def _lambda_axes(ax, t, lam, lambda_0, model, label="λmin (recorded)", color="black") -> None:
    ax.plot(t, lam, color=color, lw=1.4, label=label)
    ax.axhline(lambda_0, color=D_COLOR, ls="--", lw=1.2, label=f"λ0 = {lambda_0:g}")
    ax.axhspan(0, lambda_0, color=D_COLOR, alpha=0.10, lw=0,
               label="singular region D: λmin < λ0 (eq. 5)")
    ax.set_xlabel("time [s]")
    import textwrap

    label = f"{_field(model, 'lambda_min').label} [{lambda_unit(model)}]"
    ax.set_ylabel("\n".join(textwrap.wrap(label, 44)), fontsize=9)
    ax.grid(alpha=0.3)


def _margin_limits(values: np.ndarray, extra: Sequence[float] = ()) -> tuple[float, float, bool]:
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


def _margin_axes(ax, t, margins: np.ndarray, names: Sequence[str], colors: Sequence[str],
                 ylabel: str, title: str, inside: np.ndarray,
                 uncertainty: float | None = None, unc_label: str = "",
                 minima: Sequence[tuple[float, float] | None] | None = None) -> bool:
    """The margins on a log axis, ▼ at each one's smallest value outside D (``minima``: the
    exact (value, t) per curve from summary.json; else the smallest plotted point, which a
    decimated series may miss next to D). Returns whether larger values are off-scale."""
    extra = [uncertainty] if uncertainty else []
    extra += [m[0] for m in (minima or []) if m and m[0] > 0]
    lo, hi, clipped = _margin_limits(margins, extra)
    _shade_inside(ax, t, inside)
    for k, name in enumerate(names):
        col = margins[:, k]
        color = colors[k]
        masked = np.where(np.isfinite(col) & (col > 0), col, np.nan)
        if np.isnan(masked).all():  # unbounded wherever it is not 0 (inside D)
            what = "unbounded" if np.isinf(col).any() else "0: inside D"
            ax.plot([], [], color=color, label=f"{wrap_name(name)} ({what})")
            continue
        ax.plot(t, masked, lw=1.2, color=color, label=wrap_name(name))
        if minima and minima[k]:
            ax.plot(minima[k][1], minima[k][0], "v", color=color, ms=6)
        else:
            k_min = int(np.nanargmin(masked))
            ax.plot(t[k_min], masked[k_min], "v", color=color, ms=6)
    if uncertainty:
        ax.axhline(uncertainty, **UNCERTAINTY_STYLE, label=unc_label)
    ax.plot([], [], "v", color="0.3", ms=6, label="smallest outside D")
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
        v, t = e.get(f"min_{f.name}"), e.get("t")
        out.append((float(v), float(t)) if v is not None and t is not None else None)
    return out


def replay_plots(out_dir: Path, model, series, locations: Sequence[str],
                 uncertainty: Mapping[str, float | None] | None = None,
                 summary: dict | None = None) -> list[str]:
    """Write lambda_min.png (Fig. 9), joint_dlambda.png (Fig. 7), joint_margins.png (Fig. 8)
    and geometry_<location>.png (Figs. 10-12) for each location; returns the file names.
    ``summary``: replay's summary dict, whose exact minima place the ▼ markers."""
    plt = _plt()
    out_dir = Path(out_dir)
    files = []
    if series is None or len(series.t) == 0:
        return files
    t, lam = series.t, series["lambda_min"]
    nj = model.n_joints
    dl, mg = series["dlambda"], series["margin"]
    f_dl, f_mg = _field(model, "dlambda"), _field(model, "margin")
    joints = list(model.joint_elements)
    names = list(model.joint_names)
    jcolors = [joint_color(k) for k in range(nj)]
    l0 = model.settings.lambda_0
    inside = lam < l0
    stride = (f"\n(one point per {series.stride} ticks: the smallest λmin and margins, the "
              "largest |λ'|)" if series.stride > 1 else "")
    rows = f"{model.settings.rows} rows, {model.settings.reference} Jacobian"

    fig, ax = plt.subplots(figsize=(11, 4.5))
    _lambda_axes(ax, t, lam, l0, model)
    ax.set_ylim(0, max(float(np.max(lam)) * 1.05, l0 * 2))
    k = int(np.argmin(lam))
    ax.plot(t[k], lam[k], "v", color="black", ms=7,
            label=f"smallest: {lam[k]:.4g} at t = {t[k]:.2f} s")
    ax.set_title(f"Smallest eigenvalue of J Jᵀ over the trajectory ({rows})"
                 f"{stride}",
                 fontsize=10)
    ax.legend(**_LEGEND)
    files.append(_save(fig, out_dir / "lambda_min.png"))

    fig, ax = plt.subplots(figsize=(11, 4.5))
    _shade_inside(ax, t, inside)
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
    ax.legend(**_LEGEND)
    files.append(_save(fig, out_dir / "joint_dlambda.png"))

    fig, ax = plt.subplots(figsize=(11, 4.5))
    units = f_mg.unit.format(unit=_group_units(joints))
    u = element_uncertainty(joints[0], uncertainty) if joints else None
    _margin_axes(ax, t, mg[:, :nj], names, jcolors, _axis_label(f_mg, units=units),
                 f"Joint-error bound γθj = |(λ0 − λmin)/λ'j| (Theorem 1, eq. 9, cf. Fig. 8), "
                 f"{QUALIFIERS['margin']}{stride}", inside, u,
                 _unc_label(u, "joint", units) if u else "", _minima(summary, f_mg, names))
    ax.legend(**_LEGEND)
    files.append(_save(fig, out_dir / "joint_margins.png"))

    for loc in locations:
        idx = [k for k, e in enumerate(model.virtual_elements) if e.location == loc]
        if not idx:
            continue
        files.append(_geometry_plot(plt, out_dir, model, loc, idx, t, dl, mg, inside,
                                    uncertainty, stride, summary))
    return files


def _geometry_plot(plt, out_dir: Path, model, loc: str, idx: list[int], t, dl, mg, inside,
                   uncertainty, stride: str, summary: dict | None) -> str:
    """2 x 2 panels: sensitivity (top) and first-order bound (bottom) of the translation axes
    (left, m) and the rotation axes (right, rad) of the uncertainty chain after ``loc``; one
    legend for all four (the axis colours are shared: tx and rx are both x's)."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    nj = model.n_joints
    f_dl, f_mg = _field(model, "dlambda"), _field(model, "margin")
    els = model.virtual_elements
    fig = plt.figure(figsize=(14, 8.5))
    gs = fig.add_gridspec(2, 3, width_ratios=[1, 1, 0.36])
    a_t = fig.add_subplot(gs[0, 0])
    axes = [[a_t, fig.add_subplot(gs[0, 1], sharex=a_t)],
            [fig.add_subplot(gs[1, 0], sharex=a_t), fig.add_subplot(gs[1, 1], sharex=a_t)]]
    handles = [Line2D([], [], color=AXIS_COLORS[a], lw=1.6, label=f"{a} axis: t{a}, r{a}")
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
        _shade_inside(a1, t, inside)
        for k, color in zip(sel, colors):
            a1.plot(t, dl[:, nj + k], lw=1.2, color=color)
        a1.axhline(0, color="0.4", lw=0.8)
        a1.set_ylabel(_axis_label(f_dl, e0))
        a1.set_title(f"{what}s t*: sensitivity λ̃' (eq. 15-16)" if c == 0 else
                     f"{what}s r*: sensitivity λ̃' (eq. 15-16)", fontsize=10)
        a1.grid(alpha=0.3)
        a1.tick_params(labelbottom=False)
        u = element_uncertainty(e0, uncertainty)
        clipped |= _margin_axes(
            a2, t, mg[:, [nj + k for k in sel]], [els[k].axis for k in sel], colors,
            _axis_label(f_mg, e0),
            f"{what}s: bound γα (Theorem 2, eq. 14{', cf. Fig. 12' if c == 0 else ''})",
            inside, u, "", _minima(summary, f_mg, [els[k].key for k in sel]))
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
    handles.append(Line2D([], [], ls="none", marker="v", color="0.3",
                          label="smallest outside D"))
    handles.append(Line2D([], [], ls="none", label="gaps: unbounded (λ' ≈ 0)"
                          + ("\nlarger values off-scale" if clipped else "")))
    lax = fig.add_subplot(gs[:, 2])
    lax.axis("off")
    lax.legend(handles=handles, loc="upper left", fontsize=9, frameon=False)
    fig.suptitle(f"Geometry error after {short_name(loc)}: uncertainty chain of six virtual "
                 f"joints (eq. 6), first-order estimates{stride}", fontsize=11)
    return _save(fig, out_dir / plot_file_name("geometry", loc))


def offset_plot(path: Path, t: np.ndarray, nominal: np.ndarray,
                perturbed: Mapping[str, np.ndarray], lambda_0: float, title: str,
                model) -> str:
    """λmin of the recorded trajectory and of perturbed copies against λ0 (Figs. 9, 13)."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(11, 4.5))
    colors = ("#1f77b4", "#ff7f0e", "#9467bd", "#8c564b", "#17becf", "#e377c2")
    _lambda_axes(ax, t, nominal, lambda_0, model, color="black",
                 label="nominal" + (" — enters D" if (nominal < lambda_0).any() else ""))
    for k, (label, lam) in enumerate(perturbed.items()):
        inside = lam < lambda_0
        ax.plot(t, lam, lw=1.2, color=colors[k % len(colors)],
                label=label + (" — enters D" if inside.any() else ""))
    top = max(float(np.max(nominal)), max((float(np.max(v)) for v in perturbed.values()),
                                          default=0.0))
    ax.set_ylim(0, max(top * 1.05, lambda_0 * 2))
    ax.set_title(text(title), fontsize=10)
    ax.legend(**_LEGEND)
    return _save(fig, Path(path))


def exact_ratio_plot(path: Path, names: Sequence[str], ratios: np.ndarray, title: str,
                     highlight: Mapping[str, str] | None = None) -> str:
    """Horizontal box plot of first-order bound / exact margin per element (1 = exact; > 1
    optimistic), sorted by median (largest at the top); ``highlight``: element key -> what it
    is (e.g. "joint bottleneck"), drawn in red and named on its tick label."""
    plt = _plt()
    highlight = dict(highlight or {})
    data = [r[np.isfinite(r)] for r in np.asarray(ratios).T]
    keep = [k for k, d in enumerate(data) if d.size]
    keep.sort(key=lambda k: float(np.median(data[k])))
    omitted = len(names) - len(keep)
    fig, ax = plt.subplots(figsize=(11, min(max(3.0, 0.26 * len(keep) + 1.8), 30)))
    if keep:
        bp = ax.boxplot([data[k] for k in keep], orientation="horizontal", showfliers=True,
                        widths=0.6, patch_artist=True, medianprops={"color": "black"},
                        flierprops={"markersize": 3})
        labels = []
        for pos, k in enumerate(keep):
            name = names[k]
            hot = name in highlight
            bp["boxes"][pos].set_facecolor(D_COLOR if hot else "#c6dbef")
            labels.append(text(f"{name}  ({highlight[name]})" if hot else name))
        ax.set_yticks(range(1, len(keep) + 1), labels, fontsize=8)
        for tick, k in zip(ax.get_yticklabels(), keep):
            if names[k] in highlight:
                tick.set_color(D_COLOR)
                tick.set_fontweight("bold")
    ax.axvline(1.0, color="black", ls="--", lw=1, label="first-order estimate = exact")
    ax.axvspan(1.0, ax.get_xlim()[1] if keep else 10, color="0.5", alpha=0.08, lw=0,
               label="> 1: the first-order estimate is optimistic")
    ax.set_xscale("log")
    ax.set_xlabel("first-order estimate / exact margin  [dimensionless; 1 = exact]")
    omit = f"; {omitted} without a crossing in range omitted" if omitted else ""
    ax.set_title(text(title) + omit, fontsize=10)
    ax.grid(alpha=0.3, which="both", axis="x")
    ax.legend(**_LEGEND)
    return _save(fig, Path(path))


def three_margins_plot(path: Path, t: np.ndarray,
                       elements: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray, str]],
                       stated: Mapping[str, float | None] | None = None) -> str:
    """First-order estimate (eq. 9 / 14), certified radius (docs/derivation.md §2) and exact margin
    (§1) of each element in ``elements`` (name -> (first, certified, exact, unit)) over the
    ticks ``t``, one panel each: the exact curve is the truth, the certified one must stay
    below it, the first-order one is above it where the paper's estimate is unsafe;
    ``stated``: name -> the element's stated uncertainty (a dotted line), if any."""
    plt = _plt()
    n = len(elements)
    fig, axes = plt.subplots(n, 1, figsize=(11, 3.6 * n), squeeze=False)
    for ax, (name, (first, cert, exact, unit)) in zip(axes[:, 0], elements.items()):
        ax.plot(t, exact, color="black", lw=1.8, label="exact margin (the truth)")
        ax.plot(t, first, color="#ff7f0e", lw=1.2, ls="--",
                label="first-order estimate (the paper's)")
        ax.plot(t, cert, color="#2ca02c", lw=1.4, label="certified radius (a guarantee)")
        unsafe = np.isfinite(exact) & (first > exact)
        if unsafe.any():
            ax.scatter(t[unsafe], first[unsafe], s=12, color=D_COLOR, zorder=3,
                       label="first-order above exact: unsafe")
        u = (stated or {}).get(name)
        if u:
            ax.axhline(u, **UNCERTAINTY_STYLE, label=f"stated uncertainty {u:g} {unit}")
        finite = np.concatenate([v[np.isfinite(v)] for v in (first, cert, exact)] +
                                [np.array([u]) if u else np.zeros(0)])
        if finite.size:
            ax.set_ylim(0, float(finite.max()) * 1.08 or 1.0)
        ax.set_ylabel(text(f"margin of {wrap_name(name)}  [{unit}]"), fontsize=9)
        ax.set_title(text(f"{name}: first-order, certified and exact margins"), fontsize=10)
        ax.grid(alpha=0.3)
        ax.legend(**_LEGEND)
    axes[-1, 0].set_xlabel("t  [s]")
    return _save(fig, Path(path))


def _save(fig, path: Path) -> str:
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
