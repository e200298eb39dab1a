"""Decimated per-tick series for plots: a bounded number of points however long the bag.

Each field of the schema is kept with its declared ``reduce`` rule when neighbouring ticks are
merged (``min`` for lambda_min and margins, so no dip is lost; ``absmax`` for derivatives;
``max`` for flags).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from singularity_monitor.core.schema import OutputField

__all__ = ["Series"]


def _merge(rule: str, v: np.ndarray, k: int) -> np.ndarray:
    """Merge groups of k neighbouring rows of v ((n, ...), n a multiple of k) by ``rule``."""
    g = v.reshape(-1, k, *v.shape[1:])
    if rule == "min":
        return g.min(axis=1)
    if rule == "max":
        return g.max(axis=1)
    pick = np.abs(g).argmax(axis=1)  # absmax: the value of largest magnitude
    return np.take_along_axis(g, pick[:, None], axis=1)[:, 0]


class Series:
    """At most ``cap`` points per series: when full, neighbouring ticks are merged pairwise by
    each field's rule (:attr:`stride` ticks per point)."""

    def __init__(self, fields: Sequence[OutputField], cap: int = 4000):
        self.cap = cap
        self.rules = {f.name: f.reduce for f in fields}
        self.t = np.zeros(0)
        self.values: dict[str, np.ndarray] = {}
        self.stride = 1

    def __getitem__(self, name: str) -> np.ndarray:
        return self.values[name]

    def add(self, t: np.ndarray, values: dict[str, np.ndarray]) -> None:
        values = {k: np.asarray(values[k]) for k in self.rules}
        if self.stride > 1:
            t, values = self._reduce(self.stride, t, values)
        self.t = np.concatenate([self.t, t])
        for k, v in values.items():
            self.values[k] = np.concatenate([self.values[k], v]) if k in self.values else v
        while len(self.t) > self.cap:
            self.t, self.values = self._reduce(2, self.t, self.values)
            self.stride *= 2

    def _reduce(self, k: int, t: np.ndarray, values: dict[str, np.ndarray]):
        """Groups of ``k`` ticks, each one point at its first tick's time; the ticks left over
        at the end (fewer than ``k``) are one more group, merged by the same rule, so a dip
        among them is kept (the next add starts a new group)."""
        n = (len(t) // k) * k
        m = len(t) - n
        if len(t) == 0:
            return t, values
        out = {}
        for name, v in values.items():
            parts = [_merge(self.rules[name], v[:n], k)] if n else []
            if m:
                parts.append(_merge(self.rules[name], v[n:], m))
            out[name] = np.concatenate(parts)
        return np.concatenate([t[:n:k], t[n:][:1]]), out
