"""Messages missing from a stream: the one set of rules the monitor, ``record`` and ``replay``
count loss with (issue 18).

* :class:`SequenceGaps` - the publisher's sequence numbers (DDS ``publication_sequence_number``,
  1, 2, 3 ... per writer): a jump is messages that never reached the reader (its queue
  overflowed, or the network dropped them). Counted only while exactly one publisher is
  matched: the numbers of several writers interleave.
* :class:`StampGaps` - ``header.stamp`` order: a step more than :data:`GAP_FACTOR` times the
  stream's typical period (the median of its recent steps) is a gap, whatever lost the
  messages (the source, the recorder, the network); the largest step is kept. A bag holds no
  sequence numbers, so this is what ``replay`` can see by itself.
* ``loss.json`` (:func:`write_sidecar` / :func:`read_sidecar`) - what ``record`` counted, per
  topic, stored beside the bag's files; ``replay`` reads it back.
"""
from __future__ import annotations

import json
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["GAP_FACTOR", "SIDECAR", "SequenceGaps", "StampGaps", "describe", "read_sidecar",
           "write_sidecar"]

#: a header.stamp step this many times the typical period is a gap (a publisher's jitter at
#: 1 kHz stays below 2x; one lost message makes 2x, so a gap is at least 2 messages lost or
#: one with jitter: deliberately conservative, so a gap reported is a gap)
GAP_FACTOR = 2.5
#: steps the typical period is the median of
_RECENT = 64
SIDECAR = "loss.json"


class SequenceGaps:
    """Messages lost by publisher sequence numbers (module doc)."""

    def __init__(self) -> None:
        self.lost = 0
        self._last: int | None = None

    def see(self, seq: int | None, publishers: int) -> int:
        """One message's sequence number (None or <= 0: unknown); returns the messages it
        shows lost (0 unless exactly one publisher is matched)."""
        if seq is None or seq <= 0:
            return 0
        last, self._last = self._last, seq
        if last is not None and publishers == 1 and seq > last + 1:
            self.lost += seq - last - 1
            return seq - last - 1
        return 0


class StampGaps:
    """Gaps in header.stamp order (module doc): ``gaps`` and ``largest_s`` (the largest step
    between consecutive stamps, s; 0 before two stamps)."""

    def __init__(self) -> None:
        self.gaps = 0
        self.largest_ns = 0
        self._last: int | None = None
        self._steps: deque[int] = deque(maxlen=_RECENT)
        self._typical: float | None = None
        self._samples = 0
        self._first: int | None = None

    @property
    def largest_s(self) -> float:
        return self.largest_ns * 1e-9

    def see(self, stamp_ns: int) -> None:
        if self._first is None:
            self._first = stamp_ns
        last = self._last
        if last is None or stamp_ns <= last:  # the first, a repeat or a step back (kept out
            self._last = stamp_ns if last is None else last  # of order: no step)
            return
        self._last = stamp_ns
        step = stamp_ns - last
        self.largest_ns = max(self.largest_ns, step)
        typical = self._typical
        if typical is not None and step > GAP_FACTOR * typical:
            self.gaps += 1  # not a period sample: a gap must not raise the typical period
            return
        self._steps.append(step)
        self._samples += 1
        # the median once 8 steps are known, then every 16th step (cheap per message)
        if (typical is None and self._samples >= 8) or self._samples % 16 == 0:
            self._typical = float(np.median(self._steps))

    def merge(self, later: StampGaps) -> None:
        """Fold in the gaps of the stretch right after this one (a bag read in chunk ranges):
        the step across the boundary is judged with this stretch's typical period; gaps in
        the first 8 steps of ``later`` (before it knew a period) are not seen."""
        first = later._first
        if first is not None:
            self.see(first)
            self.gaps += later.gaps
            self.largest_ns = max(self.largest_ns, later.largest_ns)
            self._last = later._last
            if later._typical is not None:
                self._typical = later._typical
            if self._first is None:
                self._first = first

    def see_all(self, stamps_ns: np.ndarray) -> None:
        for s in np.asarray(stamps_ns, dtype=np.int64).tolist():
            self.see(s)

    def to_dict(self) -> dict[str, Any]:
        return {"gaps": self.gaps, "largest_dt_s": self.largest_s}


def write_sidecar(bag_dir: Path, topics: dict[str, dict[str, Any]]) -> Path:
    """``loss.json`` in ``bag_dir``: per topic what the recorder counted."""
    path = Path(bag_dir) / SIDECAR
    tmp = path.with_suffix(".json.part")
    tmp.write_text(json.dumps({"version": 1, "topics": topics}, indent=1, sort_keys=True))
    tmp.replace(path)
    return path


def read_sidecar(bag_dir: Path) -> dict[str, dict[str, Any]] | None:
    """The recorder's counts per topic, or None (no sidecar, or one that does not parse:
    loss is then what the bag's stamps show)."""
    path = Path(bag_dir) / SIDECAR
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    topics = doc.get("topics") if isinstance(doc, dict) else None
    if not isinstance(topics, dict):
        return None
    return {str(k): v for k, v in topics.items() if isinstance(v, dict)}


def describe(ticks: int, messages: int, gaps: StampGaps | dict[str, Any],
             recorder_lost: int | None = None) -> str:
    """'N ticks from M messages, K gaps (largest Δt X s)' and what the recorder lost."""
    d = gaps.to_dict() if isinstance(gaps, StampGaps) else gaps
    text = (f"{ticks} ticks from {messages} messages, {d['gaps']} gaps "
            f"(largest Δt {d['largest_dt_s']:.3g} s)")
    if recorder_lost is not None:
        text += f", {recorder_lost} lost before the bag (recorder)"
    return text
