"""Speed of the certified outputs on the PR2 left arm (7 joints, 8 locations = 48 virtual joints),
side by side with the plain margins tick.

Per configuration (one thread): the margins kernel alone (today's tick kernel), the tick kernel
with certified radii of all 55 elements + the box scale, MarginModel.evaluate (today's Python
tick) and CertifiedModel.evaluate (margins + certified, with and without the witness search);
exact margins of all 55 elements; batched throughput (numba threads) of evaluate_batch with and
without the witness search next to MarginModel.evaluate_batch.

Run: AMENT_PREFIX_PATH=$PWD/.venv PYTHONPATH=$PWD .venv/bin/python bench/bench_certified.py
Targets (issue 9 §5): certified radii + box scale add <= 10 us median to a tick; exact margins
for all 55 elements <= 2 ms per configuration; batched certified radii >= 50,000 ticks/s.
Timings are wall-clock medians (best of several passes) on a possibly shared machine.
"""
from __future__ import annotations

import argparse
import os
import platform
import time

import numba
import numpy as np

from singularity_monitor import resources
from singularity_monitor.core import kinematics
from singularity_monitor.core.certified import CertifiedModel, Uncertainty
from singularity_monitor.core.kernels import exact_margins, exact_stepping
from singularity_monitor.core.kernels.tick import tick_kernel
from singularity_monitor.core.margins import MarginModel, MarginSettings
from singularity_monitor.core.urdf import load_urdf


def per_call_us(fn, qs: np.ndarray, passes: int = 3) -> np.ndarray:
    """Per-call wall times (us) of the best pass (lowest median): less noise from neighbours."""
    best = None
    clock = time.perf_counter_ns
    for _ in range(passes):
        out = np.empty(len(qs))
        for k, q in enumerate(qs):
            t0 = clock()
            fn(q)
            out[k] = (clock() - t0) / 1e3
        if best is None or np.median(out) < np.median(best):
            best = out
    return best


def exact_side_by_side(cm: CertifiedModel, qs: np.ndarray, lam0s: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, int, int]:
    """Per-configuration us of the exact margins of all elements: the degree-4 search
    (kernels.exact_margins) and the stepping search it replaces (kernels.exact_stepping), run
    alternately on the same configuration so both see the same machine load; and the
    unresolved (NaN) directions of each."""
    E = cm.size
    which = np.ones(E, dtype=np.bool_)
    tw, f0, t0_, pr, re = cm._arrays
    args = (tw, f0, t0_, pr, re, cm._rows, cm._reference)
    new_us, old_us = np.empty(len(qs)), np.empty(len(qs))
    nan_new = nan_old = 0
    clock = time.perf_counter_ns
    for i, (q, lam0) in enumerate(zip(qs, lam0s)):
        value, lower, upper = (np.empty((E, 2)) for _ in range(3))
        status, steps = np.empty((E, 2), dtype=np.int64), np.empty((E, 2), dtype=np.int64)
        method = np.empty(E, dtype=np.int64)
        t1 = clock()
        exact_margins.exact_kernel(q, *args, lam0, cm._locs, which, cm.cannot_change, np.pi,
                                   1.0, cm.exact_tol, cm.exact_maxit, value, lower, upper,
                                   status, steps, method)
        new_us[i] = (clock() - t1) / 1e3
        plus, minus = np.empty(E), np.empty(E)
        t1 = clock()
        exact_stepping.exact_kernel(q, *args, lam0, cm._locs, which, np.pi, 1.0, cm.exact_tol,
                                    cm.exact_maxit, plus, minus, status, steps)
        old_us[i] = (clock() - t1) / 1e3
        nan_new += int(np.isnan(value).sum())
        nan_old += int(np.isnan(plus).sum() + np.isnan(minus).sum())
    return new_us, old_us, nan_new, nan_old


def random_configurations(chain, rng: np.random.Generator, count: int) -> np.ndarray:
    lo = np.where(np.isfinite(chain.lower), chain.lower, -np.pi)
    hi = np.where(np.isfinite(chain.upper), chain.upper, np.pi)
    return rng.uniform(lo, hi, size=(count, chain.n))


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ticks", type=int, default=5000)
    parser.add_argument("--exact", type=int, default=300, help="configurations for exact")
    parser.add_argument("--near", type=int, default=40,
                        help="configurations for exact near the boundary (lambda_0 = "
                        "lambda_min / 1.03)")
    parser.add_argument("--batch", type=int, default=200_000)
    parser.add_argument("--reference", default="spatial", choices=("spatial", "end_effector"))
    args = parser.parse_args()

    d = resources.pr2_defaults()
    chain = load_urdf(resources.pr2_urdf()).chain(d["base_link"], d["tip_link"])
    model = MarginModel(chain, MarginSettings(reference=args.reference))
    unc = Uncertainty(joint=0.002, translation=0.001, rotation=0.002)
    cm = CertifiedModel(model, unc)
    rng = np.random.default_rng(1)
    qs = random_configurations(chain, rng, args.ticks)
    outside = qs[model.evaluate_batch(qs).lambda_min >= model.settings.lambda_0]
    batch_qs = random_configurations(chain, rng, args.batch)

    t0 = time.perf_counter()
    cm.evaluate(qs[0])
    cm.evaluate_batch(qs[:64])
    model.evaluate(qs[0])
    model.evaluate_batch(qs[:64])
    warm = time.perf_counter() - t0

    E, nr, m, nl = cm.size, len(cm._rows), chain.n, len(cm._locs)
    eig, dcol, mcol = np.empty(nr), np.empty(m), np.empty(m)
    dloc, mloc = np.empty((nl, 6)), np.empty((nl, 6))
    radius, lamprime, box = np.empty(E), np.empty(E), np.empty(4)
    targs = cm.tick_args()
    tw, f0, t0_, pr, re = cm._arrays

    def margins_kernel(q):
        kinematics.margins_kernel(q, tw, f0, t0_, pr, re, cm._rows, cm._reference, cm.lambda_0,
                                  cm._locs, eig, dcol, mcol, dloc, mloc)

    def tick_call(q):
        tick_kernel(q, *targs, eig, dcol, mcol, dloc, mloc, radius, lamprime, box)

    rows = []
    for label, fn, data in (
            ("margins_kernel (today's tick kernel)", margins_kernel, outside),
            ("tick_kernel: margins + 55 certified radii + box", tick_call, outside),
            ("MarginModel.evaluate (today's tick)", model.evaluate, outside),
            ("CertifiedModel.evaluate, no witness", lambda q: cm.evaluate(
                q, exact=False, witness=False), outside),
            ("CertifiedModel.evaluate + witness search", lambda q: cm.evaluate(
                q, exact=False, witness=True), outside),
            ("margins_kernel, all configurations", margins_kernel, qs),
            ("tick_kernel, all configurations", tick_call, qs)):
        t = per_call_us(fn, data)
        rows.append((label, np.median(t), np.percentile(t, 90)))
    med = {r[0]: r[1] for r in rows}

    ex_ms = []
    steps = []
    for q in outside[:args.exact]:
        t1 = time.perf_counter()
        res = cm.exact(q)
        ex_ms.append((time.perf_counter() - t1) * 1e3)
        steps.append(res.steps.sum())
    ex_ms = np.array(ex_ms)

    lam = model.evaluate_batch(outside).lambda_min
    uni = exact_side_by_side(cm, outside[:args.exact], np.full(args.exact, cm.lambda_0))
    near = exact_side_by_side(cm, outside[:args.near], lam[:args.near] / 1.03)

    def throughput(fn) -> float:
        runs = []
        for _ in range(3):
            t1 = time.perf_counter()
            fn(batch_qs)
            runs.append(time.perf_counter() - t1)
        return args.batch / min(runs)

    thr_m = throughput(model.evaluate_batch)
    thr_c = throughput(lambda x: cm.evaluate_batch(x, witness=False))
    thr_w = throughput(lambda x: cm.evaluate_batch(x, witness=True))
    out = cm.evaluate_batch(batch_qs[:20000])

    print(f"PR2 left arm ({chain.n} joints + {6 * nl} virtual joints, {args.reference} J, "
          f"lambda_0 = {cm.lambda_0}), {platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cores, numba threads {numba.get_num_threads()}, warm-up "
          f"{warm:.1f} s, 1-min load average {os.getloadavg()[0]:.1f}")
    print(f"uncertainty: joints {unc.joint} rad, translations {unc.translation} m, rotations "
          f"{unc.rotation} rad; {len(outside)} of {len(qs)} random configurations outside D")
    print()
    print(f"{'per configuration (one thread), outside D unless stated':<58}{'median':>10}"
          f"{'p90':>10}")
    for label, md, p90 in rows:
        print(f"{label:<58}{md:>7.1f} us{p90:>7.1f} us")
    add = med["tick_kernel: margins + 55 certified radii + box"] - med[
        "margins_kernel (today's tick kernel)"]
    add_py = med["CertifiedModel.evaluate, no witness"] - med[
        "MarginModel.evaluate (today's tick)"]
    print(f"{'  certified radii + box added to the kernel':<58}{add:>7.1f} us   "
          f"(target <= 10 us)")
    print(f"{'  added to the Python tick (evaluate vs evaluate)':<58}{add_py:>7.1f} us")
    print(f"{'exact margins, all 55 elements (one thread)':<58}{np.median(ex_ms):>7.2f} ms"
          f"{np.percentile(ex_ms, 90):>7.2f} ms   (target <= 2 ms; max {ex_ms.max():.2f} ms, "
          f"median {int(np.median(steps))} certified steps)")
    print()
    print(f"{'exact margins kernel, all 55 elements, us per configuration':<58}"
          f"{'degree-4':>12}{'stepping':>12}{'ratio':>8}{'NaN':>10}")
    for label, (new_us, old_us, nan_new, nan_old) in (
            (f"  uniform ({len(uni[0])} configurations)", uni),
            (f"  near the boundary ({len(near[0])}, lambda_min = 1.03 lambda_0)", near)):
        print(f"{label:<58}{np.median(new_us):>9.0f} us{np.median(old_us):>9.0f} us"
              f"{np.median(old_us) / np.median(new_us):>7.1f}x{nan_new:>5}/{nan_old:<4}")
    print(f"{'  (target <= 100 us per configuration for the degree-4 search)':<58}")
    print()
    print(f"{'batched, ' + format(args.batch, ',') + ' configurations':<58}{'ticks/s':>12}")
    print(f"{'MarginModel.evaluate_batch (today)':<58}{thr_m:>12,.0f}")
    print(f"{'CertifiedModel.evaluate_batch, no witness search':<58}{thr_c:>12,.0f}"
          f"   (target >= 50,000)")
    print(f"{'CertifiedModel.evaluate_batch + witness search':<58}{thr_w:>12,.0f}")
    counts = np.bincount(out.outcome, minlength=3)
    print(f"outcomes on 20,000 random configurations: certified {counts[0]}, not certified "
          f"{counts[1]}, unsafe {counts[2]}")
    ok = add <= 10 and np.median(ex_ms) <= 2 and thr_c >= 50_000
    print("all targets met" if ok else "TARGET MISSED (timings are wall-clock on a shared "
          "machine: check the load average)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
