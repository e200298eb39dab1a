"""Everything a report page shows, gathered from replay's or validate's results.

:class:`Run` holds summary.json's sections (the same numbers the page quotes), the model (its
schema fields and elements name the columns) and the per-tick series (replay: the decimated
plot series; validate: every tick) from which the intervals inside D, the closest approach
outside them (:mod:`singularity_monitor.offline.region`) and the box scale over time are read.
"""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from singularity_monitor.core.elements import Element
from singularity_monitor.core.extremes import Bottleneck, bottleneck
from singularity_monitor.core.schema import OutputField
from singularity_monitor.offline.plots import QUALIFIERS
from singularity_monitor.offline.region import Interval, away_from_region, intervals

__all__ = ["Run", "aggregates", "given_uncertainty"]


@dataclass
class Run:
    """One replay or validate run, as the page sees it."""

    kind: str                      # "replay" | "validate"
    model: Any                     # MarginModel
    summary: dict
    bag: str
    ticks: int
    duration: float
    lam_min: float
    lam_t: float | None
    lam_tick: int | None
    singular: int
    entries: dict                  # key -> summary.json per-element entry (every element)
    aggregates: dict               # field name -> (E,) whole-run value by the field's reduce
    bottlenecks: dict              # "joint"/"virtual" -> summary.json bottleneck entry or None
    uncertainty: Mapping[str, float | None]
    files: list
    t: np.ndarray                  # the series' times [s] (replay: decimated)
    values: Mapping[str, np.ndarray]  # field name -> the series' values
    stride: int = 1                # ticks per series point
    box: dict | None = None        # summary.json's "box"
    extra_rows: list = field(default_factory=list)
    notes: list = field(default_factory=list)
    paper_offsets: dict | None = None  # validate, PR2: the paper's literal offsets

    @property
    def lambda_0(self) -> float:
        return float(self.model.settings.lambda_0)

    def summary_fields(self) -> list[OutputField]:
        """The summarised element fields, the guarantees first and the paper's first-order
        estimate (a field with a qualifier) last."""
        fields = [f for f in self.model.element_fields if f.summary]
        return [f for f in fields if f.name not in QUALIFIERS] + \
            [f for f in fields if f.name in QUALIFIERS]

    def has_field(self, name: str) -> bool:
        return any(f.name == name and f.summary for f in self.model.element_fields)

    def element(self, key: str) -> Element:
        return next(e for e in self.model.elements if e.key == key)

    def group(self, virtual: bool) -> list[Element]:
        return list(self.model.virtual_elements if virtual else self.model.joint_elements)

    # -- the singular region --------------------------------------------------------------
    def intervals(self) -> list[Interval]:
        if len(self.t) == 0 or "lambda_min" not in self.values:
            return []
        return intervals(self.t, self.values["lambda_min"], self.lambda_0)

    def away(self) -> np.ndarray:
        """Points outside D and not on the way into or out of it."""
        lam = self.values.get("lambda_min")
        return np.zeros(0, bool) if lam is None else away_from_region(lam, self.lambda_0)

    def closest_approach(self) -> tuple[float, float] | None:
        """(λmin, t) of the smallest λmin away from D, or None (no such point)."""
        keep = self.away()
        if not keep.any():
            return None
        lam = np.where(keep, self.values["lambda_min"], np.inf)
        k = int(np.argmin(lam))
        return float(lam[k]), float(self.t[k])

    def minima(self, name: str, virtual: bool) -> tuple[np.ndarray, list[float | None]]:
        """The group's smallest ``name`` per element and when: summary.json's minimum outside
        D, or, when the run enters D, the minimum away from D over the series (outside D it
        is the point next to an entry, which says only that D was entered)."""
        els = self.group(virtual)
        if self.singular and name in self.values and len(self.t):
            offset = self.model.n_joints if virtual else 0
            v = np.asarray(self.values[name], float)[:, offset:offset + len(els)]
            v = np.where(self.away()[:, None], v, np.inf)
            k = v.argmin(axis=0) if len(v) else np.zeros(len(els), int)
            vals = v[k, np.arange(len(els))] if len(v) else np.full(len(els), np.inf)
            return vals, [float(self.t[i]) if np.isfinite(x) else None
                          for i, x in zip(k, vals)]
        primary = next((f for f in self.model.element_fields if f.summary), None)
        vals, times = [], []
        for e in els:
            entry = self.entries.get(e.key, {})
            m = entry.get(f"min_{name}")
            vals.append(np.inf if m is None else float(m))
            at = entry if primary is not None and primary.name == name else \
                (entry.get(f"{name}_at") or {})
            times.append(at.get("t"))
        return np.array(vals, dtype=float), times

    def smallest(self, name: str, virtual: bool) -> tuple[Bottleneck, float | None] | None:
        """The group's element with the smallest ``name`` (:meth:`minima`) and when."""
        els = self.group(virtual)
        if not els:
            return None
        vals, times = self.minima(name, virtual)
        b = bottleneck([e.key for e in els], vals)
        return None if b is None else (b, times[b.index])


def aggregates(model, values: Mapping[str, np.ndarray] | None) -> dict:
    """Each element field that summary.json does not summarise, reduced over every tick by its
    schema rule (a decimated series keeps these exactly: it merges ticks by the same rule)."""
    out: dict[str, np.ndarray] = {}
    if not values:
        return out
    for f in model.element_fields:
        if f.summary or f.name not in values or len(values[f.name]) == 0:
            continue
        v = np.asarray(values[f.name], dtype=float)
        if f.reduce == "max":
            out[f.name] = v.max(axis=0)
        elif f.reduce == "min":
            out[f.name] = v.min(axis=0)
        else:
            k = np.nanargmax(np.where(np.isfinite(v), np.abs(v), -1.0), axis=0)
            out[f.name] = v[k, np.arange(v.shape[1])]
    return out


def given_uncertainty(summary: dict, given: Mapping[str, Any] | None) -> dict:
    u = dict(given or summary.get("uncertainty") or {})
    out = {k: u.get(k) for k in ("joint", "translation", "rotation")}
    if u.get("joints"):
        out["joints"] = u["joints"]
    return out
