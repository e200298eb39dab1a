"""What a replay accumulates over its ticks, and ``summary.json`` built from it.

:class:`RunStats` folds blocks of ticks into counts and running minima (lambda_min over every
tick; each summary field of the schema per element over the ticks outside the singular region,
where the bottleneck is sought: :mod:`singularity_monitor.core.extremes`; the uncertainty box's
outcome per tick, counted, and its smallest certified scale, NaN (no certificate) counting as
the smallest, as validate counts them, without validate's witness search: ``unsafe`` here is
the nominal configuration inside the region). Two RunStats of
consecutive stretches of one bag merge exactly into the RunStats of the whole
(:meth:`RunStats.merge`), which is how a bag split into chunk ranges is summarised.
"""
from __future__ import annotations

import math
from typing import Any

import numpy as np

from singularity_monitor.core.certified import OUTCOMES
from singularity_monitor.core.extremes import RunningMin, bottleneck
from singularity_monitor.core.margins import BatchMargins, MarginModel
from singularity_monitor.core.schema import OutputField
from singularity_monitor.data.loss import StampGaps

__all__ = ["RunStats", "number"]


def number(v: float) -> float | None:
    """A float for JSON: None when not finite (unbounded)."""
    return None if not math.isfinite(v) else float(v)


class RunStats:
    """Counts and minima of a run of ticks of one model (see module doc)."""

    def __init__(self, model: MarginModel):
        self.model = model
        self.fields: list[OutputField] = [f for f in model.element_fields if f.summary]
        self.ticks = 0
        self.singular_ticks = 0
        self.repeated_ticks = 0
        self.lam = RunningMin(1)
        self.elements = RunningMin(len(model.elements) * len(self.fields))
        self.first_ns: tuple[int, int] | None = None  # (log, stamp) of the first tick
        self.last_ns: tuple[int, int] | None = None
        # the uncertainty box per tick (schema fields certified_scale, box_outcome): outcome
        # counts (OUTCOMES order) and the smallest scale (NaN, no certificate, the worst)
        names = {f.name for f in model.fields}
        self.box = {"certified_scale", "box_outcome"} <= names
        cert = getattr(model, "certifier", None)
        self.box_stated = bool(cert is not None and np.any(cert.weights > 0))
        self.box_counts = np.zeros(len(OUTCOMES), dtype=np.int64)
        self.scale = RunningMin(1)
        #: gaps in the ticks' header.stamp order (the rule record and the monitor share)
        self.gaps = StampGaps()

    def add(self, log_ns: np.ndarray, stamp_ns: np.ndarray, res: BatchMargins) -> None:
        """Fold in a block of ticks (their times and margins)."""
        n = len(log_ns)
        if n == 0:
            return
        outside = res.outside
        self.lam.update(res.lambda_min[:, None], self.ticks, log_ns, stamp_ns)
        if self.fields:
            values = np.concatenate([res[f.name] for f in self.fields], axis=1)
            self.elements.update(values, self.ticks, log_ns, stamp_ns, keep=outside)
        self.singular_ticks += int((~outside).sum())
        self.repeated_ticks += int(res.repeated.sum())
        if self.box:
            outcome = np.asarray(res["box_outcome"], dtype=np.int64)
            self.box_counts += np.bincount(outcome, minlength=len(OUTCOMES))[:len(OUTCOMES)]
            scale = np.asarray(res["certified_scale"], dtype=np.float64)
            self.scale.update(np.where(np.isnan(scale), -np.inf, scale)[:, None], self.ticks,
                              log_ns, stamp_ns)
        if self.first_ns is None:
            self.first_ns = (int(log_ns[0]), int(stamp_ns[0]))
        self.last_ns = (int(log_ns[-1]), int(stamp_ns[-1]))
        self.gaps.see_all(stamp_ns)
        self.ticks += n

    def merge(self, later: RunStats) -> None:
        """Fold in the stats of the stretch of ticks right after this one."""
        self.lam.merge(later.lam, self.ticks)
        self.elements.merge(later.elements, self.ticks)
        self.singular_ticks += later.singular_ticks
        self.repeated_ticks += later.repeated_ticks
        self.box_counts += later.box_counts
        self.scale.merge(later.scale, self.ticks)
        if self.first_ns is None:
            self.first_ns = later.first_ns
        if later.last_ns is not None:
            self.last_ns = later.last_ns
        self.gaps.merge(later.gaps)
        self.ticks += later.ticks

    # -- summary.json ---------------------------------------------------------------------
    def sections(self, clock: str, t0: int | None) -> dict[str, Any]:
        """The numeric sections of summary.json: lambda_min, per element minima (every summary
        field), bottlenecks, duration. ``clock``: 'stamp_ns' or 'log_ns'; ``t0`` the first
        tick's time on it (t is in s from there)."""
        model = self.model
        E = len(model.elements)

        def at(minima: RunningMin, k: int) -> dict:
            ok = minima.tick[k] >= 0
            ns = (minima.stamp_ns if clock == "stamp_ns" else minima.log_ns)[k]
            return {"t": (int(ns) - t0) * 1e-9 if ok and t0 is not None else None,
                    "stamp_ns": int(minima.stamp_ns[k]) if ok else None,
                    "tick": int(minima.tick[k]) if ok else None}

        groups: dict[str, dict[str, dict]] = {"joints": {}, "virtual_joints": {}}
        for k, e in enumerate(model.elements):
            entry: dict[str, Any] = {}
            for i, f in enumerate(self.fields):
                c = i * E + k
                entry[f"min_{f.name}"] = number(self.elements.value[c])
                if i == 0:  # the primary field: its time keys at the top level (as ever)
                    entry.update(at(self.elements, c))
                else:
                    entry[f"{f.name}_at"] = at(self.elements, c)
            entry["unit"] = e.unit
            groups["virtual_joints" if e.is_virtual else "joints"][e.key] = entry

        def group_bottleneck(table: dict[str, dict]) -> dict | None:
            if not self.fields:
                return None
            f = self.fields[0]
            keys = list(table)
            b = bottleneck(keys, np.array([math.inf if table[k][f"min_{f.name}"] is None
                                           else table[k][f"min_{f.name}"] for k in keys]))
            if b is None:
                return None
            row = table[b.key]
            return {"name": b.key, f.name: b.value, "unit": row["unit"],
                    **{k: row[k] for k in ("t", "stamp_ns", "tick")}}

        duration = 0.0
        if self.first_ns is not None and self.last_ns is not None:
            i = 1 if clock == "stamp_ns" else 0
            duration = max(0, self.last_ns[i] - self.first_ns[i]) * 1e-9
        box = None
        if self.box:
            where = at(self.scale, 0)
            box = {"stated": self.box_stated,
                   "outcome_counts": {name: int(n) for name, n in
                                      zip(OUTCOMES, self.box_counts)},
                   "min_certified_scale": number(self.scale.value[0]),
                   "min_at_tick": where["tick"], "min_at_t": where["t"],
                   "min_at_stamp_ns": where["stamp_ns"]}
        return {
            "ticks": self.ticks,
            "duration_s": duration,
            "lambda_min": {"min": number(self.lam.value[0]), **at(self.lam, 0),
                           "singular_ticks": self.singular_ticks,
                           "repeated_ticks": self.repeated_ticks},
            "box": box,
            "gaps": self.gaps.to_dict(),
            "joints": groups["joints"],
            "virtual_joints": groups["virtual_joints"],
            "bottleneck_joint": group_bottleneck(groups["joints"]),
            "bottleneck_virtual_joint": group_bottleneck(groups["virtual_joints"]),
        }
