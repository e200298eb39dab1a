"""Cost of one model against the number of joints between base and tip (issue 16).

For each joint count n, a fresh process parses a generated serial URDF of n revolute joints
(skew axes, offsets) and builds the model the monitor and the commands build (all uncertainty
locations: E = 7 n + 6 elements, certified constants and box), then evaluates one tick and, with
``--exact``, one configuration's exact margins. It prints, per n: the URDF's size, the build's
wall time, the peak resident memory the build added (ru_maxrss after minus before), and the
per-tick time. A fresh process per n, so one n's peak does not hide the next one's.

The table in docs/reliability.md ("Model size") is this script's output; MAX_CHAIN_JOINTS in
core/chain.py is derived from it. A joint count over the limit is refused before any table is
built, so its row shows the refusal and the (small) memory it cost.

Run: AMENT_PREFIX_PATH=$PWD/.venv PYTHONPATH=$PWD .venv/bin/python bench/bench_model_size.py
     [--joints 7,25,50,100,150,200] [--exact]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

_CHILD = r"""
import json, resource, sys, time
import numpy as np
n, exact = int(sys.argv[1]), sys.argv[2] == "1"
from singularity_monitor.core.margins import MarginModel, MarginSettings
from singularity_monitor.core.urdf import parse_urdf
from singularity_monitor.errors import SingularityMonitorError

def serial(n):
    links = ['<link name="l0"/>']
    joints = []
    for i in range(1, n + 1):
        axis = ("0 0 1", "0 1 0", "1 0 0", "0.3 -0.5 0.8")[i % 4]
        links.append(f'<link name="l{i}"/>')
        joints.append(f'<joint name="j{i}" type="revolute"><parent link="l{i-1}"/>'
                      f'<child link="l{i}"/><origin xyz="0.01 0.002 0.02" rpy="0.1 0 0.2"/>'
                      f'<axis xyz="{axis}"/><limit lower="-3" upper="3" velocity="1"/></joint>')
    return '<robot name="long">' + "".join(links + joints) + "</robot>"

# warm: numba compiles (or loads its cache) on a small model, outside the figures
warm = MarginModel(parse_urdf(serial(7)).chain("l0", "l7"), MarginSettings(exact=exact))
warm.evaluate(np.full(7, 0.3))
if exact:
    warm.certifier.exact(np.full(7, 0.3))
text = serial(n)
before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
try:
    model = MarginModel(parse_urdf(text).chain("l0", f"l{n}"), MarginSettings(exact=exact))
    build = time.perf_counter() - t0
    q = np.full(n, 0.3)
    model.evaluate(q)
    t1 = time.perf_counter()
    model.evaluate(q)
    tick = time.perf_counter() - t1
    slow = None
    if exact:  # the exact margins of one configuration (the monitor's slow thread)
        t2 = time.perf_counter()
        model.certifier.exact(q)
        slow = time.perf_counter() - t2
    refused = None
except SingularityMonitorError as exc:
    build, tick, slow, refused = time.perf_counter() - t0, None, None, str(exc)
after = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"n": n, "bytes": len(text), "build_s": build, "tick_ms":
                  None if tick is None else tick * 1e3, "peak_mb": (after - before) / 1024,
                  "exact_s": slow,
                  "refused": refused}))
"""


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--joints", default="7,25,50,100,150,200",
                        help="comma-separated joint counts (default: 7,25,50,100,150,200)")
    parser.add_argument("--exact", action="store_true", help="models with exact margins too")
    args = parser.parse_args()
    counts = [int(v) for v in args.joints.split(",") if v.strip()]
    print(f"{'joints':>6} {'elements':>8} {'URDF KB':>8} {'build s':>8} {'peak MB':>8} "
          f"{'tick ms':>8}" + (f" {'exact s':>8}" if args.exact else ""))
    for n in counts:
        done = subprocess.run([sys.executable, "-c", _CHILD, str(n), "1" if args.exact else "0"],
                              capture_output=True, text=True)
        if done.returncode != 0:
            tail = (done.stderr.strip().splitlines() or ["?"])[-1]
            print(f"{n:>6} {7 * n + 6:>8}  failed (exit {done.returncode}): {tail}")
            continue
        row = json.loads(done.stdout.strip().splitlines()[-1])
        tick = "-" if row["tick_ms"] is None else f"{row['tick_ms']:.2f}"
        line = (f"{n:>6} {7 * n + 6:>8} {row['bytes'] / 1024:>8.1f} {row['build_s']:>8.2f} "
                f"{row['peak_mb']:>8.0f} {tick:>8}")
        if args.exact:
            line += " " + ("-" if row["exact_s"] is None else f"{row['exact_s']:.2f}").rjust(8)
        print(line + (f"  refused: {row['refused']}" if row["refused"] else ""), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
