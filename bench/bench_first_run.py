"""The first run on a fresh machine (issue 19), with cold numba caches (NUMBA_CACHE_DIR set to
an empty directory: what a fresh clone has), each figure printed beside its target:

- per kernel, the seconds numba spent compiling it (its compile lock, per group of the
  warm-up, one fresh process per group), and each group's CPU seconds;
- the warm-up (`python -m singularity_monitor warm-up`) with --jobs 1 and --jobs 2, wall
  seconds side by side (the ratio is what the parallel compile gains on this machine);
- the first `analyze` on a cold cache (CPU s; target <= 20 s) and the second (wall s; target
  <= 1.5 s), with the import time of the heavy modules it loads (python -X importtime);
- the first `demo` after the venv's warm-up (wall s; target <= 60 s).

  AMENT_PREFIX_PATH=$PWD/.venv PYTHONPATH=$PWD .venv/bin/python bench/bench_first_run.py

--colcon adds the first run after a fresh `colcon build` (below). Absolute times move with
the machine's load (the CPU share at the start is printed); compare the ratios.

--colcon: a clean copy of the source (the files git tracks, no __pycache__, so no numba cache
to copy) is built into a new temporary workspace; then each of analyze, replay and validate
(on the installed reference bag) runs twice as the first command in its own copy of that
install tree (a copy made before anything ran: the second run shows what is left once every
cache is warm). Done twice: with the build's numba warm-up switched off
(SINGULARITY_MONITOR_WARM_CACHE=0: what a build gave before setup.py filled the cache) and with
it (today's build). Wall seconds; target: first analyze after the build <= 2 s.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
PACKAGE = "singularity_monitor"
VENV_BIN = Path(sys.executable).parent
SITE = Path("lib") / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
ANALYZE = ("analyze", "--positions", "0.3,0.2,1.0,-1.2,0.5,-0.8,0.1")


def clean_copy(dst: Path) -> Path:
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True,
                           check=True).stdout.split(b"\0")
    for rel in filter(None, files):
        src = REPO / rel.decode()
        if src.is_file():
            (dst / rel.decode()).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel.decode())
    return dst


def build(src: Path, ws: Path, warm: bool) -> float:
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    env["SINGULARITY_MONITOR_WARM_CACHE"] = "1" if warm else "0"
    colcon = shutil.which("colcon", path=str(VENV_BIN)) or "colcon"
    start = time.perf_counter()
    subprocess.run([colcon, "--log-base", str(ws / "log"), "build", "--base-paths", str(src),
                    "--build-base", str(ws / "build"), "--install-base", str(ws / "install"),
                    "--merge-install", "--event-handlers", "console_direct-"],
                   cwd=ws, env=env, check=True, capture_output=True)
    return time.perf_counter() - start


def timed(install: Path, args: tuple[str, ...], cwd: Path) -> float:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_CACHE_DIR")}
    env["PYTHONPATH"] = str(install / SITE)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(install), sys.prefix])
    start = time.perf_counter()
    subprocess.run([str(install / "lib" / PACKAGE / args[0]), *args[1:]], cwd=cwd, env=env,
                   check=True, capture_output=True)
    return time.perf_counter() - start


def measure(src: Path, root: Path, warm: bool) -> dict[str, float]:
    ws = root / ("ws_warm" if warm else "ws_cold")
    ws.mkdir()
    out = {"colcon build": build(src, ws, warm)}
    for name in ("analyze", "replay", "validate"):
        # its own copy of the untouched install tree: this command is the first to run there
        install = ws / f"install_{name}"
        shutil.copytree(ws / "install", install, symlinks=True)
        bag = str(install / "share" / PACKAGE / "bags" / "reference")
        args = {"analyze": ANALYZE, "replay": ("replay", bag, "--out", str(ws / "replay")),
                "validate": ("validate", bag, "--out", str(ws / "validate"))}[name]
        out[f"first {name}"] = timed(install, args, ws)
        out[f"second {name}"] = timed(install, args, ws)
    return out


KERNEL_TIMES = r"""
import json, sys, time
from numba.core import event
from singularity_monitor.commands import warm_up as W

class SelfCpu(event.Listener):
    # CPU seconds of each kernel's own compile: a compile that starts inside another (a
    # callee typed by its caller) is taken out of the caller's time
    def __init__(self):
        self.stack, self.seconds = [], {}
    def on_start(self, ev):
        self.stack.append([time.process_time(), 0.0])
    def on_end(self, ev):
        start, inner = self.stack.pop()
        took = time.process_time() - start
        if self.stack:
            self.stack[-1][1] += took
        f = ev.data["dispatcher"].py_func
        key = f"{f.__module__.split('.', 1)[1]}.{f.__name__}"
        self.seconds[key] = self.seconds.get(key, 0.0) + took - inner

listener = SelfCpu()
with event.install_listener("numba:compile", listener):
    W.JOBS[sys.argv[1]]()
print(json.dumps(listener.seconds))
"""


def env_with_cache(cache: Path) -> dict[str, str]:
    env = dict(os.environ, PYTHONPATH=str(REPO), NUMBA_CACHE_DIR=str(cache))
    env.setdefault("AMENT_PREFIX_PATH", sys.prefix)
    return env


def run_measured(args: list[str], env: dict[str, str], cwd: Path) -> tuple[float, float, str]:
    """(wall s, CPU s of the process and its children, stdout) of one command."""
    start = time.perf_counter()
    proc = subprocess.Popen(args, cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    out, err = proc.communicate()
    wall = time.perf_counter() - start
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args[:4])} failed: {err.strip()[-300:]}")
    return wall, usage.ru_utime + usage.ru_stime, out


class ChildCpu:
    """CPU seconds the children ended since the last call (RUSAGE_CHILDREN is cumulative)."""

    def __init__(self) -> None:
        self.last = 0.0

    def __call__(self, cumulative: float) -> float:
        delta, self.last = cumulative - self.last, cumulative
        return delta


def cpu_share() -> float:
    wall0, cpu0 = time.perf_counter(), time.process_time()
    while time.perf_counter() - wall0 < 0.5:
        pass
    return (time.process_time() - cpu0) / (time.perf_counter() - wall0)


def first_run(root: Path) -> None:
    from singularity_monitor.commands.warm_up import JOBS

    cpu = ChildCpu()
    py = [sys.executable, "-m", PACKAGE]
    print(f"first run, cold numba cache (Python {sys.version.split()[0]}, CPU share at start "
          f"{cpu_share():.2f})")
    # per kernel: each warm-up group in a fresh process, in the warm-up's order, on one cache
    # that starts empty (so the last group shows only what the others left to compile)
    for group in JOBS:
        wall, total, out = run_measured([sys.executable, "-c", KERNEL_TIMES, group],
                                        env_with_cache(root / "cache_groups"), root)
        seconds = json.loads(out.strip().splitlines()[-1])
        print(f"  group {group}: {cpu(total):.1f} s CPU, {wall:.1f} s wall")
        for name, s in sorted(seconds.items(), key=lambda kv: -kv[1]):
            if s > 0.05:
                print(f"    {name:<58} {s:7.1f} s CPU compiling")
    walls = {}
    for jobs in (1, 2):
        wall, total, _ = run_measured(py + ["warm-up", "--jobs", str(jobs)],
                                      env_with_cache(root / f"cache_jobs{jobs}"), root)
        walls[jobs] = wall
        print(f"  warm-up --jobs {jobs}: {wall:.1f} s wall, {cpu(total):.1f} s CPU")
    print(f"  parallel compile: --jobs 2 takes {walls[2] / walls[1]:.2f}x the wall time of "
          f"--jobs 1")
    cold = env_with_cache(root / "cache_analyze")
    wall, total, _ = run_measured(py + list(ANALYZE), cold, root)
    first_cpu = cpu(total)
    print(f"  first analyze: {first_cpu:.1f} s CPU, {wall:.1f} s wall   target <= 20 s CPU: "
          f"{'met' if first_cpu <= 20 else 'NOT met'}")
    wall, total, _ = run_measured(py + list(ANALYZE), cold, root)
    cpu(total)
    print(f"  warm analyze: {wall:.2f} s wall   target <= 1.5 s: "
          f"{'met' if wall <= 1.5 else 'NOT met'}")
    proc = subprocess.run([sys.executable, "-X", "importtime", "-m", PACKAGE, *ANALYZE],
                          env=cold, cwd=root, capture_output=True, text=True, check=True)
    imports = {}
    for line in proc.stderr.splitlines():
        parts = line.split("|")
        if len(parts) == 3 and parts[2].strip() in HEAVY:
            imports[parts[2].strip()] = int(parts[1]) * 1e-6
    print("    of which imports: " + ", ".join(f"{m} {s:.2f} s" for m, s in imports.items()))
    warm = env_with_cache(root / "cache_jobs2")  # what make venv left
    wall, total, _ = run_measured(py + ["demo", "--out", str(root / "demo")], warm, root)
    cpu(total)
    print(f"  first demo after the venv's warm-up: {wall:.1f} s wall   target <= 60 s: "
          f"{'met' if wall <= 60 else 'NOT met'}")


#: the modules whose import time the warm analyze reports (cumulative, seconds)
HEAVY = ("numpy", "numba", "scipy", "scipy.linalg", "matplotlib", "pyarrow", "osqp", "yaml",
         "singularity_monitor.core.kernels.tick", "singularity_monitor.core.kinematics")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--colcon", action="store_true",
                        help="also the first run after a fresh colcon build")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench_first_run_") as tmp:
        first_run(Path(tmp))
    if args.colcon:
        colcon()
    return 0


def colcon() -> None:
    with tempfile.TemporaryDirectory(prefix="bench_first_run_") as tmp:
        root = Path(tmp)
        src = clean_copy(root / "src" / PACKAGE)
        results = {"before (no warm-up)": measure(src, root, warm=False),
                   "now (build fills the cache)": measure(src, root, warm=True)}
    print(f"first run after a fresh colcon build (Python {sys.version.split()[0]}), wall s")
    cols = list(results)
    print(f"{'':<18}" + "".join(f"{c:>30}" for c in cols))
    for row in results[cols[0]]:
        print(f"{row:<18}" + "".join(f"{results[c][row]:>30.2f}" for c in cols))
    first = results[cols[1]]["first analyze"]
    print(f"target: first analyze <= 2 s: {'met' if first <= 2.0 else 'NOT met'} ({first:.2f} s)")


if __name__ == "__main__":
    sys.exit(main())
