"""The live monitor's window: what the ticks between two diagnostics publishes add up to.

:class:`~singularity_monitor.live.monitor_state.MonitorState` adds every tick's
:class:`~singularity_monitor.core.margins.Margins` and reads the window when it builds the
statuses (:meth:`~singularity_monitor.live.monitor_state.MonitorState.take_statuses`), then
resets it.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from singularity_monitor.core.margins import Margins

__all__ = ["TickWindow"]


class TickWindow:
    """Everything between two publishes: min lambda_min, singular ticks; per element the
    smallest first-order margin over every tick (a dip into D is below any uncertainty) and
    over the ticks outside D (where the bottleneck is sought), and the smallest certified
    radius; the smallest certified box scale and the worst box outcome."""

    def __init__(self, n_elements: int, primary: str, certified: bool):
        self.primary = primary
        self.certified = certified
        self.ticks = self.singular_ticks = 0
        self.skipped = 0  # complete states not evaluated: only their lambda_min counts
        self.lambda_min = math.inf
        self.minimum = np.full(n_elements, math.inf)
        self.minimum_outside = np.full(n_elements, math.inf)
        self.certified_min = np.full(n_elements, math.inf)
        self.scale_min = math.inf
        self.outcome_worst = -1

    def add(self, m: Margins) -> None:
        self.ticks += 1
        if m.lambda_min < self.lambda_min:
            self.lambda_min = m.lambda_min
        values = m[self.primary]
        np.minimum(self.minimum, values, out=self.minimum)
        if m.singular:
            self.singular_ticks += 1
        else:
            np.minimum(self.minimum_outside, values, out=self.minimum_outside)
        if self.certified:
            np.minimum(self.certified_min, m["certified"], out=self.certified_min)
            scale = float(m["certified_scale"])
            # NaN (no certificate) is kept, it is the worst: a later finite scale must not
            # replace it (``not scale >= nan`` alone would)
            if not scale >= self.scale_min and not math.isnan(self.scale_min):
                self.scale_min = scale
            self.outcome_worst = max(self.outcome_worst, int(m["box_outcome"]))

    def add_batch(self, values: Mapping[str, Any], lambda_0: float) -> None:
        """:meth:`add` for every row of a batch's field values (``BatchMargins.values``: a
        leading N axis), in one pass: the same minima (np.minimum's NaN propagation is the
        reduction's), the same NaN-sticky box scale and worst outcome."""
        lam = np.asarray(values["lambda_min"], dtype=float)
        n = lam.shape[0]
        if n == 0:
            return
        self.ticks += n
        low = float(np.fmin.reduce(lam))  # NaN rows skipped, as add's comparison does
        if low < self.lambda_min:
            self.lambda_min = low
        prim = values[self.primary]
        np.minimum(self.minimum, prim.min(axis=0), out=self.minimum)
        singular = lam < lambda_0  # Margins.singular (eq. 5)
        inside = int(np.count_nonzero(singular))
        self.singular_ticks += inside
        if inside < n:
            np.minimum(self.minimum_outside, prim[~singular].min(axis=0),
                       out=self.minimum_outside)
        if self.certified:
            np.minimum(self.certified_min, values["certified"].min(axis=0),
                       out=self.certified_min)
            scales = np.asarray(values["certified_scale"], dtype=float)
            if not math.isnan(self.scale_min):  # a NaN, once seen, stays (as in add)
                self.scale_min = (math.nan if np.isnan(scales).any()
                                  else min(self.scale_min, float(scales.min())))
            self.outcome_worst = max(self.outcome_worst, int(np.max(values["box_outcome"])))

    def reset(self) -> None:
        self.ticks = self.singular_ticks = self.skipped = 0
        self.lambda_min = math.inf
        self.minimum.fill(math.inf)
        self.minimum_outside.fill(math.inf)
        self.certified_min.fill(math.inf)
        self.scale_min = math.inf
        self.outcome_worst = -1
