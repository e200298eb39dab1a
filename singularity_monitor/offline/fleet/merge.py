"""The passes over a bag's chunk ranges, merged into the pass a single replay makes.

Ranges are cut at clean chunk boundaries and each starts from the merged configuration known
there (:func:`~singularity_monitor.offline.source.state_before`), so their ticks, back to back,
are the bag's ticks; their :class:`~singularity_monitor.offline.summary.RunStats` merge exactly
(minima and the tick where each happened, counts, first and last tick: bottlenecks and time in
the singular region follow) and so do their
:class:`~singularity_monitor.offline.source.SourceFacts` (messages, skipped ones, joint names).
What a whole-bag pass would also have reported is taken from the plan: the read report of an
intact file (every byte and chunk read, every message its summary counts; a range that met a
damaged or recovered chunk, or damage between the chunks found when planning, made the bag be
read whole instead) and the expected count.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from singularity_monitor.data.bag import ReadReport
from singularity_monitor.offline.replay import Pass

__all__ = ["LAMBDA_BINS", "lambda_histogram", "merge_histograms", "merge_passes"]


#: log-spaced lambda_min bins of the per-bag histograms (fleet_summary, the report)
LAMBDA_BINS = np.logspace(-8, 1, 91)


def lambda_histogram(lam: np.ndarray) -> np.ndarray:
    """Counts of ``lam`` in [-inf, 1e-8), the LAMBDA_BINS, [10, inf]."""
    idx = np.searchsorted(LAMBDA_BINS, lam, side="right")
    return np.bincount(idx, minlength=len(LAMBDA_BINS) + 1).astype(np.int64)


def merge_passes(plan, passes: Sequence[Pass]) -> Pass:
    """One Pass for the whole bag from its ranges' passes, in order (a single pass as is)."""
    first = passes[0]
    stats, facts = first.stats, first.facts
    for later in passes[1:]:
        stats.merge(later.stats)
        facts.merge(later.facts)
    if plan.ranges is None:
        return first
    facts.report = ReadReport(truncated=False, bytes_total=plan.bytes_total,
                              bytes_read_ok=plan.bytes_total, messages=facts.messages,
                              chunks=plan.chunks_total, counts=dict(plan.read_expected),
                              expected=dict(plan.read_expected), notes=list(plan.read_notes))
    facts.expected = plan.expected
    return Pass(first.model, stats, None, plan.clock, plan.t0, facts)


def merge_histograms(hists) -> np.ndarray | None:
    """The sum of per-range tick histograms (all on the same bins); None when no range has one."""
    hists = [np.asarray(h, dtype=np.int64) for h in hists if h is not None]
    return np.sum(hists, axis=0) if hists else None
