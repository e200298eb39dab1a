"""What the monitor's joint_states input did since the last publish: the ``inputs`` status.

Everything a publisher can do wrong is counted here, with bounded memory and bounded text:
messages rejected (by reason, at most :data:`MAX_REASONS` distinct reasons kept), messages that
do not decode, messages lost (gaps in the publisher's sequence numbers while one publisher is
matched, and the middleware's message-lost events), complete states skipped because a newer
one was evaluated in their place (the node's backlog rule), input lag (:class:`InputLag`: how late a
message was processed, by the local clock only) and bursts (messages queued at one wake-up),
positions outside the URDF limits, and failures of the margins kernel.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from singularity_monitor.data.loss import SequenceGaps
from singularity_monitor.data.typed_jit import njit
from singularity_monitor.live.text import clean

__all__ = ["InputHealth", "InputLag", "MAX_REASONS"]

#: Distinct rejection reasons kept per window (the rest are counted together).
MAX_REASONS = 8


@njit(cache=True, nogil=True)
def _widen(q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> None:
    """Fold a configuration into the window's per-joint range (lo, hi)."""
    for k in range(q.shape[0]):
        if q[k] < lo[k]:
            lo[k] = q[k]
        if q[k] > hi[k]:
            hi[k] = q[k]


class InputLag:
    """How late a message is processed, in seconds, immune to the skew between the
    publisher's clock and ours (another host's clock 0.1 s off must not read as lag).

    * From the receipt: ``now - received_timestamp``, both by the local clock (the rmw stamps
      a message when it arrives); this shows a flood or an overloaded tick thread.
    * From the send time, while exactly one publisher is matched: ``now - source_timestamp``
      is the clock offset plus the latency plus the lag; its running minimum (rising by at
      most :data:`LEAK` s per s, so a slowly drifting clock is followed) estimates offset +
      latency, and what exceeds it is lag. This shows a stall of the whole process too (the
      middleware's threads stop as well, so messages are stamped received late).

    The lag is the larger of the two (either alone when only one is known)."""

    #: how fast the estimated clock offset may rise (s per s): a drift of the publisher's
    #: clock up to 1 % is followed, a stall of a few seconds still shows in full
    LEAK = 0.01

    def __init__(self) -> None:
        self._offset: float | None = None
        self._at = 0.0

    def __call__(self, info, now_ns: int, one_publisher: bool) -> float | None:
        """The lag of a message with middleware ``info`` processed at ``now_ns`` (wall clock,
        ns); None when the info gives no time."""
        if not isinstance(info, dict):
            return None
        received, sent = info.get("received_timestamp"), info.get("source_timestamp")
        lag = (now_ns - received) * 1e-9 if received else None
        if not (sent and one_publisher):
            self._offset = None  # several publishers (several clocks): learn again later
            return lag
        now, offset = now_ns * 1e-9, (now_ns - sent) * 1e-9
        if self._offset is None or offset < self._offset + self.LEAK * (now - self._at):
            self._offset = offset
        else:
            self._offset += self.LEAK * (now - self._at)
        self._at = now
        late = offset - self._offset
        return late if lag is None else max(lag, late)


@dataclass
class InputHealth:
    """Counts of one window (reset by :meth:`reset`); ``total_*`` keep counting."""

    messages: int = 0
    ticks_total: int = 0
    undecodable: int = 0
    no_chain_joint: int = 0  # messages naming none of the chain's joints (other publishers)
    reasons: dict[str, int] = field(default_factory=dict)
    other_rejections: int = 0
    lost_gaps: int = 0
    lost_events: int = 0
    skipped: int = 0  # complete states not evaluated: too late, a newer one was evaluated
    lag_max_s: float = 0.0
    burst_max: int = 0
    kernel_errors: int = 0
    kernel_error: str | None = None
    publishers: int = -1  # matched publishers, as last seen by the node (-1: unknown)
    _sequence: SequenceGaps = field(default_factory=SequenceGaps)  # the rule record shares
    q_lo: np.ndarray = field(default_factory=lambda: np.zeros(0))
    q_hi: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def track_joints(self, n: int) -> None:
        """Start tracking the range of n chain joints (a new model)."""
        self.q_lo = np.full(n, math.inf)
        self.q_hi = np.full(n, -math.inf)

    # -- per message -------------------------------------------------------------------------
    def reject(self, reason: str) -> None:
        reason = clean(reason)
        if reason in self.reasons:
            self.reasons[reason] += 1
        elif len(self.reasons) < MAX_REASONS:
            self.reasons[reason] = 1
        else:
            self.other_rejections += 1

    def sequence(self, seq: int | None) -> None:
        """The publisher's sequence number of a message: a gap is messages lost on the way
        (counted only while exactly one publisher is matched; with several the numbers of
        different publishers interleave)."""
        self.lost_gaps += self._sequence.see(seq, self.publishers)

    def lag(self, seconds: float) -> None:
        if seconds > self.lag_max_s:
            self.lag_max_s = seconds

    def burst(self, count: int) -> None:
        if count > self.burst_max:
            self.burst_max = count

    def tick(self, q: np.ndarray) -> None:
        self.ticks_total += 1
        if q.shape[0] == self.q_lo.shape[0]:
            _widen(q, self.q_lo, self.q_hi)

    def tick_batch(self, qs: np.ndarray) -> None:
        """:meth:`tick` for every row of qs (N, n), in one pass (the batched tick path)."""
        self.ticks_total += qs.shape[0]
        if qs.shape[1] == self.q_lo.shape[0]:
            # fmin/fmax skip NaN, as _widen's comparisons do
            np.fmin(self.q_lo, np.fmin.reduce(qs, axis=0), out=self.q_lo)
            np.fmax(self.q_hi, np.fmax.reduce(qs, axis=0), out=self.q_hi)

    def kernel_failed(self, reason: str) -> None:
        self.kernel_errors += 1
        self.kernel_error = clean(reason)

    # -- window ------------------------------------------------------------------------------
    @property
    def lost(self) -> int:
        """Messages lost in the window: the larger of the two counts (they see the same loss
        when both are available: a publisher's gaps and the middleware's event)."""
        return max(self.lost_gaps, self.lost_events)

    @property
    def rejected(self) -> int:
        return sum(self.reasons.values()) + self.other_rejections

    def outside_limits(self, names, lower: np.ndarray, upper: np.ndarray,
                       tolerance: float) -> list[str]:
        """'joint value (limits lo..hi)' for every joint the window saw beyond its limits by
        more than ``tolerance``."""
        if self.q_lo.shape[0] != len(names):
            return []
        out = []
        for k, name in enumerate(names):
            lo, hi = self.q_lo[k], self.q_hi[k]
            if not math.isfinite(lo):
                continue
            worst = lo if lower[k] - lo > hi - upper[k] else hi
            if lo < lower[k] - tolerance or hi > upper[k] + tolerance:
                out.append(f"{clean(name, 80)} {worst:.6g} (limits {lower[k]:.6g}..{upper[k]:.6g})")
        return out

    def reset(self) -> None:
        self.messages = self.undecodable = self.other_rejections = self.no_chain_joint = 0
        self.lost_gaps = self.lost_events = self.burst_max = self.kernel_errors = 0
        self.skipped = 0
        self.lag_max_s = 0.0
        self.kernel_error = None
        self.reasons.clear()
        self.q_lo.fill(math.inf)
        self.q_hi.fill(-math.inf)
