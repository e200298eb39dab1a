"""validate's plots: the constant offsets (Figs. 9, 13), first-order / exact ratios, and the
bottlenecks' three margins, in the conventions of :mod:`singularity_monitor.offline.plots`.

Every series stays visible: the offset runs are drawn with their own line style and, below
λmin, as their change from the nominal λmin (offsets of a small bound move λmin by far less
than the line width, so the curves above coincide); the three margins share a log axis with
distinct markers and line styles, the stated uncertainty dotted and the ticks inside D shaded.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from singularity_monitor.offline.plots import (
    D_COLOR,
    LEGEND,
    UNCERTAINTY_STYLE,
    lambda_axes,
    margin_limits,
    pyplot,
    save,
    shade_inside,
    text,
    wrap_name,
)

__all__ = ["exact_ratio_plot", "offset_plot", "three_margins_plot"]

#: One (colour, line style, marker) per offset run, so no two runs look alike.
_RUN_STYLES = (("#1f77b4", "-", "o"), ("#ff7f0e", (0, (5, 2)), "s"),
               ("#9467bd", (0, (1, 1.2)), "^"), ("#8c564b", (0, (6, 2, 1, 2)), "D"),
               ("#17becf", (0, (3, 1, 1, 1, 1, 1)), "v"), ("#e377c2", "-", "x"))


def offset_plot(path: Path, t: np.ndarray, nominal: np.ndarray,
                perturbed: Mapping[str, np.ndarray], lambda_0: float, title: str,
                model) -> str:
    """λmin of the recorded trajectory and of perturbed copies against λ0 (Figs. 9, 13), and
    below, each copy's λmin minus the nominal λmin (how far each offset moved it)."""
    plt = pyplot()
    fig, (ax, dx) = plt.subplots(2, 1, figsize=(11, 7.2), sharex=True,
                                 gridspec_kw={"height_ratios": [1.4, 1]})
    lambda_axes(ax, t, nominal, lambda_0, model, color="black",
                label="nominal" + (" — enters D" if (nominal < lambda_0).any() else ""))
    every = max(len(t) // 12, 1)
    for k, (label, lam) in enumerate(perturbed.items()):
        color, ls, marker = _RUN_STYLES[k % len(_RUN_STYLES)]
        enters = " — enters D" if (lam < lambda_0).any() else ""
        style = {"color": color, "ls": ls, "marker": marker, "ms": 4, "lw": 1.2,
                 "markevery": (k * every // max(len(perturbed), 1), every)}
        ax.plot(t, lam, label=label + enters, **style)
        dx.plot(t, lam - nominal, **style)
    top = max(float(np.max(nominal)), max((float(np.max(v)) for v in perturbed.values()),
                                          default=0.0))
    ax.set_ylim(0, max(top * 1.05, lambda_0 * 2))
    ax.set_xlabel("")
    ax.set_title(text(title), fontsize=10)
    ax.legend(**LEGEND)
    dx.axhline(0, color="black", lw=1.0)
    dx.set_ylabel("λmin − nominal λmin", fontsize=9)
    dx.set_xlabel("time [s]")
    dx.grid(alpha=0.3)
    dx.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
    return save(fig, Path(path))


def exact_ratio_plot(path: Path, names: Sequence[str], ratios: np.ndarray, title: str,
                     highlight: Mapping[str, str] | None = None) -> str:
    """Horizontal box plot of first-order bound / exact margin per element (1 = exact; > 1
    optimistic), sorted by median (largest at the top); ``highlight``: element key -> what it
    is (e.g. "joint bottleneck"), drawn in red and named on its tick label."""
    plt = pyplot()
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
    ax.legend(**LEGEND)
    return save(fig, Path(path))


def three_margins_plot(path: Path, t: np.ndarray,
                       elements: Mapping[str, tuple[np.ndarray, np.ndarray, np.ndarray, str]],
                       stated: Mapping[str, float | None] | None = None,
                       inside: np.ndarray | None = None) -> str:
    """First-order estimate (eq. 9 / 14), certified radius (docs/certified.md §2) and exact
    margin (§1) of each element in ``elements`` (name -> (first, certified, exact, unit)) over
    the ticks ``t``, one panel each, on a log axis: the exact curve is the truth, the
    certified one must stay below it, the first-order one is above it where the paper's
    estimate is unsafe (red dots); ``stated``: name -> the element's stated uncertainty (a
    dotted line); ``inside``: the ticks inside D (margins 0 there, shaded)."""
    plt = pyplot()
    n = len(elements)
    fig, axes = plt.subplots(n, 1, figsize=(11, 3.8 * n), squeeze=False)
    inside = np.zeros(len(t), bool) if inside is None else np.asarray(inside, bool)
    for ax, (name, (first, cert, exact, unit)) in zip(axes[:, 0], elements.items()):
        u = (stated or {}).get(name)
        shade_inside(ax, t, inside)

        def pos(v: np.ndarray) -> np.ndarray:
            return np.where(np.isfinite(v) & (v > 0), v, np.nan)

        ax.plot(t, pos(exact), color="black", lw=2.2, marker="o", ms=4,
                label="exact margin (the truth)")
        ax.plot(t, pos(cert), color="#2ca02c", lw=1.4, marker="^", ms=4, ls=(0, (4, 1.5)),
                label="certified radius (a guarantee: never above the exact margin)")
        ax.plot(t, pos(first), color="#ff7f0e", lw=1.2, marker="x", ms=5, ls=(0, (1, 1.5)),
                label="first-order estimate (the paper's)")
        unsafe = np.isfinite(exact) & (first > exact)
        if unsafe.any():
            ax.scatter(t[unsafe], first[unsafe], s=22, color=D_COLOR, zorder=3,
                       label="first-order above exact: unsafe")
        if u:
            ax.axhline(u, **UNCERTAINTY_STYLE, label=f"stated uncertainty {u:g} {unit}")
        lo, hi, clipped = margin_limits(np.concatenate([first, cert, exact]),
                                        [u] if u else [])
        ax.set_yscale("log")
        ax.set_ylim(lo, hi)
        if clipped:
            ax.plot([], [], ls="none", label="larger values off-scale")
        if not np.isfinite(exact).all():
            ax.plot([], [], ls="none", label="gaps: no crossing within range / unbounded")
        ax.set_ylabel(text(f"margin of {wrap_name(name)}  [{unit}]"), fontsize=9)
        ax.set_title(text(f"{name}: exact margin, certified radius and first-order estimate"),
                     fontsize=10)
        ax.grid(alpha=0.3, which="both")
        ax.legend(**LEGEND)
    axes[-1, 0].set_xlabel("t  [s]")
    return save(fig, Path(path))
