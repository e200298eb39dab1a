"""Core benchmark on the PR2 left arm: per-tick MarginModel.evaluate (lambda_min, 7 joint margins,
48 virtual-joint margins, their dlambda, 55 certified radii and the box scale), batched
evaluate_batch throughput on 200k configurations, and
roboticstoolbox-python's jacobm (gradient of Yoshikawa manipulability) on the same arm and
configurations for comparison.

Run: AMENT_PREFIX_PATH=$PWD/.venv PYTHONPATH=$PWD .venv/bin/python bench/bench_margins.py
Targets: evaluate median <= 25 us (v0.1's 14.3 us without certified radii, + 10 us for them:
issue 9), batch >= 100,000 configs/s, >= 3x faster than jacobm.
"""
from __future__ import annotations

import argparse
import os
import platform
import time
import warnings

import numpy as np

from singularity_monitor import resources
from singularity_monitor.core.margins import MarginModel, MarginSettings
from singularity_monitor.core.urdf import load_urdf


def per_call_us(fn, qs: np.ndarray) -> np.ndarray:
    out = np.empty(len(qs))
    clock = time.perf_counter_ns
    for k, q in enumerate(qs):
        t0 = clock()
        fn(q)
        out[k] = (clock() - t0) / 1e3
    return out


def random_configurations(chain, rng: np.random.Generator, count: int) -> np.ndarray:
    lo = np.where(np.isfinite(chain.lower), chain.lower, -np.pi)
    hi = np.where(np.isfinite(chain.upper), chain.upper, np.pi)
    return rng.uniform(lo, hi, size=(count, chain.n))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=20000, help="configurations for evaluate")
    parser.add_argument("--batch", type=int, default=200_000, help="batch size")
    parser.add_argument("--rtb", type=int, default=3000, help="configurations for rtb jacobm")
    args = parser.parse_args()

    d = resources.pr2_defaults()
    urdf = resources.pr2_urdf()
    chain = load_urdf(urdf).chain(d["base_link"], d["tip_link"])
    model = MarginModel(chain, MarginSettings())
    rng = np.random.default_rng(1)
    qs = random_configurations(chain, rng, max(args.ticks, args.rtb))
    batch_qs = random_configurations(chain, rng, args.batch)

    t0 = time.perf_counter()
    model.evaluate(qs[0])
    model.evaluate_batch(qs[:64])
    warm = time.perf_counter() - t0
    res = model.evaluate(qs[0])
    n_el = len(res.joint_margin) + len(res.virtual_margin)
    outputs = (f"lambda_min + {len(res.joint_margin)} joint + {len(res.virtual_margin)} "
               f"virtual margins, dlambda, {n_el} certified radii, box scale")

    ours = per_call_us(model.evaluate, qs[:args.ticks])
    lam_only = per_call_us(model.lambda_min, qs[:args.ticks])

    runs = []
    for _ in range(3):
        t0 = time.perf_counter()
        model.evaluate_batch(batch_qs)
        runs.append(time.perf_counter() - t0)
    throughput = args.batch / min(runs)

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import roboticstoolbox as rtb

        robot = rtb.Robot.URDF(str(urdf))
    tip = d["tip_link"]
    # Same arm: rtb's base-frame Jacobian equals our end-effector-reference Jacobian.
    from singularity_monitor.core import kinematics

    agree = max(np.abs(robot.jacob0(q, end=tip)
                       - kinematics.jacobian(chain, q, "end_effector")).max() for q in qs[:20])
    robot.jacobm(qs[0], end=tip)
    theirs = per_call_us(lambda q: robot.jacobm(q, end=tip), qs[:args.rtb])

    med, p90 = np.median(ours), np.percentile(ours, 90)
    rmed, rp90 = np.median(theirs), np.percentile(theirs, 90)
    print(f"PR2 left arm ({chain.n} joints, {len(model.locations)} uncertainty locations), "
          f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, "
          f"numba warm-up {warm:.2f} s, 1-min load average {os.getloadavg()[0]:.1f}")
    print(f"rtb jacob0 vs our end-effector J on the same configurations: max |diff| = {agree:.1e}")
    print()
    print(f"{'what':<52}{'median':>12}{'p90':>12}{'target':>14}")
    print(f"{'MarginModel.evaluate (one tick)':<52}{med:>9.1f} us{p90:>9.1f} us{'<= 25 us':>14}")
    print(f"{'  = ' + outputs:<52}")
    print(f"{'MarginModel.lambda_min (no derivatives)':<52}{np.median(lam_only):>9.1f} us"
          f"{np.percentile(lam_only, 90):>9.1f} us{'':>14}")
    print(f"{'rtb Robot.jacobm (manipulability gradient, 7 values)':<52}{rmed:>9.1f} us"
          f"{rp90:>9.1f} us{'':>14}")
    print(f"{'evaluate_batch, ' + format(args.batch, ',') + ' configs':<52}"
          f"{throughput:>12,.0f} configs/s ({min(runs):.2f} s){'':>2}>= 100,000/s")
    print()
    ratio = rmed / med
    print(f"speed-up of evaluate over rtb jacobm (median): {ratio:.1f}x (goal >= 3x) while "
          f"computing {2 + 3 * n_el} outputs instead of "
          f"{chain.n}")
    ok = med <= 25 and throughput >= 100_000 and ratio >= 3
    print("all targets met" if ok else "TARGET MISSED (check the load average: timings are "
          "wall-clock on a shared machine)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
