"""The live monitor's window: what the ticks between two diagnostics publishes add up to.

:class:`~singularity_monitor.live.monitor_state.MonitorState` adds every tick's
:class:`~singularity_monitor.core.margins.Margins` and reads the window when it builds the
statuses (:meth:`~singularity_monitor.live.monitor_state.MonitorState.take_statuses`), then
resets it.
"""
from __future__ import annotations

import math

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

    def reset(self) -> None:
        self.ticks = self.singular_ticks = self.skipped = 0
        self.lambda_min = math.inf
        self.minimum.fill(math.inf)
        self.minimum_outside.fill(math.inf)
        self.certified_min.fill(math.inf)
        self.scale_min = math.inf
        self.outcome_worst = -1
