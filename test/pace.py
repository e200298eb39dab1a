"""Deadlines that follow the machine's load (a plain module: tests import it by name).

A test's deadline only says when to give up on something that should have happened: a fixed
number of seconds that is ample on a quiet machine is missed on a busy one (issue 19: analyze
timed out after 120 s at load 4-6). :func:`timeout` stretches a deadline stated for a quiet
machine by how much of a CPU this process gets now (CPU time over wall time of a short busy
loop: 1 when quiet, 1/3 with two busy processes on two cores), re-measured at most once a
minute. The kernels are compiled once per session before any test (conftest.py), so no deadline
has to cover a cold compile.
"""
from __future__ import annotations

import time

#: seconds of busy loop per measurement
PROBE_S = 0.2
#: re-measure after this many seconds
STALE_S = 60.0
#: the share is never taken below this (a deadline at most 20 times the quiet one)
MIN_SHARE = 0.05

_measured: tuple[float, float] | None = None  # (when, share)


def cpu_share() -> float:
    """The fraction of one CPU a busy loop in this process gets now (at most 1)."""
    global _measured
    now = time.monotonic()
    if _measured is None or now - _measured[0] > STALE_S:
        wall0, cpu0 = time.perf_counter(), time.process_time()
        while time.perf_counter() - wall0 < PROBE_S:
            pass
        share = (time.process_time() - cpu0) / (time.perf_counter() - wall0)
        _measured = (time.monotonic(), min(1.0, max(MIN_SHARE, share)))
    return _measured[1]


def timeout(quiet_s: float) -> float:
    """A deadline of quiet_s seconds on a quiet machine, stretched for the load now."""
    return quiet_s / cpu_share()
