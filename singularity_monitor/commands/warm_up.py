"""Compile the margin kernels once, into numba's on-disk cache, so that the first analyze,
replay, validate or monitor after set-up starts in seconds instead of compiling.

`make venv` and `colcon build` (setup.py) run it; run it again after moving to another CPU
(numba's cache is specific to the CPU it was compiled on). Independent kernels compile in
separate processes at once (--jobs), each filling its part of the cache; then analyze,
replay and validate run once on the package's reference bag, loading what was compiled and
compiling what is left. Prints one progress line with the seconds of CPU each group took.

Example:
  python -m singularity_monitor warm-up
"""
from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import IO

from singularity_monitor.errors import UsageError

#: the progress line's start, printed before anything compiles.
PROGRESS = "compiling the margin kernels once:"


def _certified() -> None:
    """Theorems 1-2's certified radii, the exact margins and the box certificates (the
    congruence kernel's warm-up runs the tick, exact and witness kernels' too)."""
    from singularity_monitor.core.kernels.warm_up import warm_up

    warm_up()


def _kinematics() -> None:
    """lambda_min and the first-order margins (eq. 9, 14), and what parses the inputs: the
    joint_states decoder and merge, the input-health window, the CSV writer."""
    import numpy as np

    from singularity_monitor.core.kinematics import warm_up as warm_up_kinematics
    from singularity_monitor.data import fastcsv, joint_state_merge
    from singularity_monitor.data import joint_state_cdr as CDR
    from singularity_monitor.live.input_health import InputHealth

    warm_up_kinematics()
    joint_state_merge.warm_up()
    raw = bytes.fromhex("0001000000000000000000000100000000000000010000000200000061000000"
                        "01000000000000000000000000000000000000000000000000")
    try:
        CDR.decode_joint_state(raw, CDR.NameCache())
    except CDR.DECODE_ERRORS:
        pass
    health = InputHealth()
    health.track_joints(1)
    health.tick(np.zeros(1))
    fastcsv.format_rows(np.zeros((1, 1), dtype=np.int64), np.zeros((1, 1)))


def _commands() -> None:
    """analyze, replay and validate on the reference bag: loads the groups above from the
    cache and compiles whatever they left (the bag reader's scan, a command's own kernels:
    validate's offset models have no certifier and run the batch margins kernel)."""
    import contextlib
    import io
    import tempfile

    from singularity_monitor import resources
    from singularity_monitor.commands.main import main

    with tempfile.TemporaryDirectory() as out, contextlib.redirect_stdout(io.StringIO()):
        bag = str(resources.reference_bag())
        codes = [main(["analyze", "--positions", "0,0,0,0,0,0,0"]),
                 main(["replay", bag, "--out", f"{out}/replay", "--no-plots", "--csv"]),
                 main(["validate", bag, "--out", f"{out}/validate", "--no-plots",
                       "--exact-steps", "2"])]
    if max(codes):
        raise SystemExit(max(codes))


#: the groups that compile independently of each other (run at once, one process each)
PARALLEL: dict[str, Callable[[], None]] = {"certified": _certified, "kinematics": _kinematics}
#: run after them
LAST: dict[str, Callable[[], None]] = {"commands": _commands}
JOBS = {**PARALLEL, **LAST}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--jobs", type=int, default=min(len(PARALLEL), os.cpu_count() or 1),
                        metavar="N", help="processes compiling at once (default: %(default)s, "
                                          "at most the number of CPUs)")
    parser.add_argument("--job", choices=sorted(JOBS), help=argparse.SUPPRESS)  # one worker


def run(args: argparse.Namespace) -> int:
    if args.job:
        JOBS[args.job]()
        return 0
    if args.jobs < 1:
        raise UsageError(f"--jobs: {args.jobs} is not a positive number of processes")
    print(PROGRESS, end="", flush=True)
    start = time.perf_counter()
    failed = _run_jobs(list(PARALLEL), args.jobs) or _run_jobs(list(LAST), 1)
    wall = time.perf_counter() - start
    if failed:
        print(f" failed in {failed}", flush=True)
        return 1
    print(f"; {wall:.1f} s", flush=True)
    return 0


def _run_jobs(names: list[str], at_once: int) -> str | None:
    """Runs each named job in its own interpreter, at most at_once together, and prints
    '<name> <CPU s>' as each ends (os.wait4: the CPU of that process alone). Returns
    '<name>: <its last error line>' for the first that fails."""
    pending = list(names)
    running: dict[int, tuple[str, subprocess.Popen, IO[str]]] = {}
    while pending or running:
        while pending and len(running) < at_once:
            name = pending.pop(0)
            err: IO[str] = tempfile.TemporaryFile("w+")  # a file, not a pipe: never fills
            proc = subprocess.Popen([sys.executable, "-m", "singularity_monitor", "warm-up",
                                     "--job", name], stdout=subprocess.DEVNULL, stderr=err)
            running[proc.pid] = (name, proc, err)
        ended = _wait_any(list(running))
        if ended is None:
            continue
        pid, status, usage = ended
        name, proc, err = running.pop(pid)
        proc.returncode = os.waitstatus_to_exitcode(status)
        print(f" {name} {usage.ru_utime + usage.ru_stime:.1f} s CPU", end="", flush=True)
        err.seek(0)
        tail = (err.read().strip().splitlines() or [f"exit {proc.returncode}"])[-1]
        err.close()
        if proc.returncode != 0:
            for _other, left, left_err in running.values():
                left.kill()
                left.wait()
                left_err.close()
            return f"{name}: {tail}"
    return None


def _wait_any(pids: list[int]) -> tuple[int, int, resource.struct_rusage] | None:
    """The first of our children to end (pid, status, its resource usage), or None after a
    short wait. Only these pids are waited for: a caller's other children stay its own."""
    for pid in pids:
        pid_done, status, usage = os.wait4(pid, os.WNOHANG)
        if pid_done:
            return pid_done, status, usage
    time.sleep(0.05)
    return None
