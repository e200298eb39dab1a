"""What verifying a bag's output on resume costs, next to computing it (issue 16).

fleet's resume checks every part's size and SHA-256 and recomputes the row, the tick count,
the smallest lambda_min and the histogram from the parts' lambda_min column
(offline/fleet/resume.py). This prints, for one bag of ``--ticks`` joint_states, the time of
that check and of computing the bag (its tasks in this process, as Dask runs them), measured
side by side, and their ratio: the figure that matters on a shared machine.

    python bench/bench_resume.py [--ticks 20000] [--repeat 3]
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ticks", type=int, default=20_000)
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args()

    from fast_bags import joint_states_bag, smooth_q
    from robots import pr2_arm_text
    from test_fleet_resume import options
    from test_replay import PR2_JOINTS

    from singularity_monitor.offline.fleet.resume import Layout, read_current
    from singularity_monitor.offline.fleet.tasks import finish_bag, forget, plan_bag, run_range

    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        bag = joint_states_bag(work / "arm", pr2_arm_text(), PR2_JOINTS, args.ticks,
                               smooth_q(7, 3))
        out, opts = work / "out", options([])
        compute, verify = [], []
        for _ in range(args.repeat + 1):  # the first round compiles: not counted
            t0 = time.perf_counter()
            plan = plan_bag(str(bag), str(out), opts)
            res = run_range(plan, 0, str(out), opts)
            finish_bag(plan, str(out), opts, res)
            t1 = time.perf_counter()
            assert read_current(Layout(out), plan.bag_id, plan.fingerprint, plan.config)
            t2 = time.perf_counter()
            compute.append(t1 - t0)
            verify.append(t2 - t1)
            size = sum(p.stat().st_size for p in (out / "margins").rglob("*.parquet"))
            forget(Layout(out), plan.bag_id)
        compute, verify = sorted(compute[1:]), sorted(verify[1:])
        c, v = compute[len(compute) // 2], verify[len(verify) // 2]
        print(f"bag of {args.ticks} ticks: compute {c * 1e3:.1f} ms, verify on resume "
              f"{v * 1e3:.1f} ms (median of {args.repeat}); verify/compute = {v / c:.3f}; "
              f"parts {size / 1e6:.1f} MB")


if __name__ == "__main__":
    main()
