"""The monitor's expensive numbers, off the tick path: exact margins and the box witness.

An exact margin costs about 1 ms per configuration for a 7-joint arm with every location
(docs/derivation.md §1), a witness search about 0.1 ms (§4): too much for every 1 kHz tick. A thread
of its own takes the latest ticked configuration at ``rate`` Hz (default 10), computes them
with the model that ticked it, and keeps the result for the next /diagnostics. The tick only
hands over a reference (:meth:`SlowMargins.submit`: no copy beyond the configuration, no lock
held while computing); the compiled kernels release the GIL, so a tick is never delayed by
this work.
"""
from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from singularity_monitor.errors import one_line

__all__ = ["SlowMargins", "SlowResult"]


@dataclass(frozen=True)
class SlowResult:
    """Exact margins (element order, physical units) and the witness of one configuration."""

    model: Any
    q: np.ndarray
    computed_at: float  # monotonic seconds
    exact: np.ndarray | None
    witness: Any  # core.certified.Witness or None
    error: str | None = None
    submitted_at: float = 0.0  # monotonic seconds: when the tick of ``q`` handed it over


class SlowMargins:
    """Exact margins and the witness search of the latest tick, at ``rate`` Hz (0: off)."""

    def __init__(self, rate: float):
        self.rate = float(rate)
        self._latest: tuple | None = None  # (model, q, outcome, submitted_at) of the latest tick
        self._result: SlowResult | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.computed = 0
        #: numba threads of the kernels this thread calls (set when it starts: 1)
        self.kernel_threads: int | None = None
        self._thread: threading.Thread | None = None
        if self.rate > 0:
            self._thread = threading.Thread(target=self._run, name="slow_margins", daemon=True)
            self._thread.start()

    def submit(self, model, q: np.ndarray, outcome: int) -> None:
        """The latest tick (called by the tick thread; cheap)."""
        if self._thread is None:
            return
        self._latest = (model, np.array(q, dtype=float), int(outcome), time.monotonic())
        self._wake.set()

    def result(self) -> SlowResult | None:
        with self._lock:
            return self._result

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._wake.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)

    def compute(self, model, q: np.ndarray, outcome: int,
                submitted_at: float | None = None) -> SlowResult:
        """The expensive numbers of one configuration (also usable without the thread)."""
        exact = witness = None
        error = None
        try:
            if model.certifier is not None:
                exact = model.certifier.exact(q).value
            if outcome == 1 and model.certifier is not None \
                    and np.any(model.certifier.weights > 0):
                witness = model.witness(q)
        except Exception as exc:  # noqa: BLE001 - reported on the statuses, never raised
            error = one_line(exc)
        now = time.monotonic()
        return SlowResult(model, q, now, exact, witness, error,
                          now if submitted_at is None else submitted_at)

    def _run(self) -> None:
        import numba

        # the witness search is a parallel kernel: on numba's OpenMP pool its second thread
        # spins after every call, on a core the joint_states thread needs (issue 20: exact
        # and witness at 10 Hz cost 3 % of a core per chain instead of 0.3 %)
        numba.set_num_threads(1)  # per calling thread
        self.kernel_threads = numba.get_num_threads()
        period = 1.0 / self.rate
        while not self._stop.is_set():
            self._wake.wait()
            self._wake.clear()
            if self._stop.is_set():
                return
            latest, self._latest = self._latest, None
            if latest is None:
                continue
            started = time.monotonic()
            result = self.compute(*latest)
            with self._lock:
                self._result = result
                self.computed += 1
            rest = period - (time.monotonic() - started)
            if rest > 0 and self._stop.wait(rest):
                return
