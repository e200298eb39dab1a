"""Where a run is inside the singular region D, and its closest approach outside it.

Inside D = {λmin < λ0} (eq. 5) every margin is 0, and next to D's boundary every margin is
small only because λmin is about to cross λ0: the smallest margin "outside D" of a run that
enters D is the tick before an entry, which says nothing about how close the arm came
elsewhere. So a run that enters D is described by its intervals inside D (start, end,
duration, ticks, deepest λmin) and by its closest approach outside them: the smallest value
over the ticks that are not on the way into or out of D (the stretch on which λmin falls
monotonically into an entry, or rises monotonically after an exit).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["Interval", "away_from_region", "intervals", "runs"]


@dataclass(frozen=True)
class Interval:
    """One stretch of consecutive points inside D."""

    start_t: float
    end_t: float          # the last point inside
    points: int           # points of the series (ticks, or merged groups of ``stride`` ticks)
    deepest: float        # the smallest λmin inside it

    @property
    def duration(self) -> float:
        return self.end_t - self.start_t


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, stop) index runs where ``mask`` is true."""
    m = np.concatenate([[False], np.asarray(mask, bool), [False]])
    d = np.diff(m.astype(np.int8))
    return [(int(a), int(b)) for a, b in zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0])]


def intervals(t: np.ndarray, lam: np.ndarray, lambda_0: float) -> list[Interval]:
    """The intervals inside D of a λmin series over times ``t``."""
    lam = np.asarray(lam, dtype=float)
    return [Interval(float(t[a]), float(t[b - 1]), b - a, float(lam[a:b].min()))
            for a, b in runs(lam < lambda_0)]


def away_from_region(lam: np.ndarray, lambda_0: float) -> np.ndarray:
    """(N,) bool: outside D and not on a monotone approach to an entry or from an exit. A run
    that never enters D: every point."""
    lam = np.asarray(lam, dtype=float)
    inside = lam < lambda_0
    keep = ~inside
    for a, b in runs(inside):
        k = a - 1  # back from the entry while λmin was falling into it
        while k >= 0 and not inside[k]:
            keep[k] = False
            if k == 0 or lam[k - 1] <= lam[k]:
                break
            k -= 1
        k = b  # on from the exit while λmin keeps rising
        while k < len(lam) and not inside[k]:
            keep[k] = False
            if k + 1 == len(lam) or lam[k + 1] <= lam[k]:
                break
            k += 1
    return keep
