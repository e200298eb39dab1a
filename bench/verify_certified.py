"""Verification of the certified margins at scale (issue 9 §4): Monte Carlo and an adversary.

For each arm (PR2 left arm, Panda, UR5, xArm7, Z1, Kinova, the generated chain) and each Jacobian
reference, on random configurations within the joint limits (lambda_0 = 0.01 as in
docs/derivation.md's table, rows = full):

* Monte Carlo: inside every certified radius (each element alone, [-r, r]) and inside every
  certified box (the configured uncertainty scaled by its certified scale s, all elements at
  once: worst corner, all 2^7 joint-sign vertices, random vertices, uniform points) lambda_min
  is evaluated by the independent numpy harness (test/independent.py). Violations (samples with
  lambda_min < lambda_0) must be 0.
* Adversary: scipy L-BFGS-B minimises lambda_min inside the certified box (from the first-order
  corner, random vertices and the centre; the real kinematics of the chain with every
  uncertainty chain written in, eq. 6-8), and minimize_scalar inside the radius of the
  bottleneck elements; every minimiser is re-evaluated independently. Printed: violations and
  the fraction of lambda - lambda_0 the adversary used (< 1 = never reached lambda_0).
* Tightness: certified / exact margin of the bottleneck joint (the joint with the smallest exact
  margin), overall and near the region (lambda < 1.5 lambda_0), the first-order margin's unsafe
  rate against the exact one, and the box-scale outcomes.

Run: AMENT_PREFIX_PATH=$PWD/.venv PYTHONPATH=$PWD .venv/bin/python bench/verify_certified.py
(--samples 1e7 by default, about 2-3 minutes on a quiet 2-core machine; --quick for a smoke run)
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

from exact_cases import Case
from independent import IndependentArm, box_samples, segment_samples
from robots import arm_case, our_chain, random_configurations

from singularity_monitor.core import kinematics
from singularity_monitor.core.certified import CertifiedModel, Uncertainty
from singularity_monitor.core.margins import MarginModel, MarginSettings

ARMS = ("pr2", "panda", "ur5", "xarm7", "z1", "kinova", "generated")
REFS = ("spatial", "end_effector")


def adversary(cm: CertifiedModel, q: np.ndarray, half: np.ndarray, starts: np.ndarray,
              ia: IndependentArm, ref: str) -> tuple[float, int]:
    """min lambda_min found by L-BFGS-B in |delta| <= half; (its independent value, evals)."""
    from scipy.optimize import minimize

    (twists, frames0, tip0, prismatic, real), col_of, joint_col = cm._augmented()
    mc = twists.shape[0]
    nr = len(cm._rows)
    eig, dcol, mcol = np.empty(nr), np.empty(mc), np.empty(mc)
    none, e6 = np.zeros(0, dtype=np.int64), np.empty((0, 6))
    base = np.zeros(mc)
    base[joint_col] = q

    def f(delta):
        x = base.copy()
        x[col_of] += delta
        kinematics.margins_kernel(x, twists, frames0, tip0, prismatic, real, cm._rows,
                                  cm._reference, cm.lambda_0, none, eig, dcol, mcol, e6, e6)
        return float(eig[0]), dcol[col_of].copy()

    bounds = list(zip(-half, half))
    best, best_x, evals = math.inf, None, 0
    for x0 in starts:
        res = minimize(f, x0, jac=True, method="L-BFGS-B", bounds=bounds,
                       options={"maxiter": 60})
        evals += res.nfev
        if res.fun < best:
            best, best_x = float(res.fun), np.clip(res.x, -half, half)
    n = cm.n
    indep = ia.lambda_min((q + best_x[:n])[None], best_x[None, n:], ref, "full")[0]
    return float(indep), evals


def run_case(name: str, ref: str, args, rng: np.random.Generator, budget: int) -> dict:
    text, base, tip = arm_case(name)
    chain = our_chain(text, base, tip)
    ia = IndependentArm(text, base, tip, chain.locations)
    lam0 = args.lambda0
    model = MarginModel(chain, MarginSettings(lambda_0=lam0, reference=ref))
    size = float(np.linalg.norm(chain.tip[:3, 3]))
    unc = Uncertainty(joint=args.joint, translation=args.translation * size,
                      rotation=args.rotation)
    cm = CertifiedModel(model, unc)
    qs = random_configurations(chain, rng, args.configs)
    bat = cm.evaluate_batch(qs, witness=True, first_order=True)
    outside = np.flatnonzero(bat.lambda_min >= lam0)
    out = {"name": name, "ref": ref, "configs": len(qs), "outside": len(outside),
           "samples": 0, "violations": 0, "adv_violations": 0, "adv_used": [],
           "adv_box": [], "adv_evals": 0}
    # --- tightness on every configuration outside the region: joints' exact margins ---
    n = chain.n
    ratio_all, ratio_near, fo_unsafe, fo_unsafe_bn = [], [], [], []
    for i in outside:
        ex = cm.exact(qs[i], which=range(n)).value[:n]
        fin = np.isfinite(ex) & (ex > 0)
        if not fin.any():
            continue
        j = int(np.argmin(np.where(fin, ex, np.inf)))
        r = bat.radius[i, j] / ex[j]
        ratio_all.append(r)
        if bat.lambda_min[i] < 1.5 * lam0:
            ratio_near.append(r)
        fo = bat.first_order[i, :n]
        fo_unsafe.extend(list(fo[fin] > ex[fin] * (1 + 1e-9)))
        fo_unsafe_bn.append(fo[j] > ex[j] * (1 + 1e-9))
    out.update(ratio_all=ratio_all, ratio_near=ratio_near, fo_unsafe=np.mean(fo_unsafe),
               fo_unsafe_bn=np.mean(fo_unsafe_bn) if fo_unsafe_bn else float("nan"),
               outcomes=np.bincount(bat.outcome[outside], minlength=3),
               box_scale_median=float(np.median(bat.box_scale[outside])))
    # --- Monte Carlo inside every certificate ---
    per = max(budget // max(len(outside), 1), 2000)
    order = rng.permutation(outside)
    for step in range(100 * max(len(order), 1)):  # cycle (new random points) until the budget
        if out["samples"] >= budget or not len(order):
            break
        i = order[step % len(order)]
        q = qs[i]
        parts = [segment_samples(bat.radius[i], 10)]
        s = bat.box_scale[i]
        if math.isfinite(s) and s > 0:
            signs = -np.sign(bat.dlambda[i])
            signs[signs == 0] = 1.0
            k = max(per - len(parts[0]) - 200, 256)
            parts.append(box_samples(s * cm.weights, n, signs, rng, vertices=k // 2,
                                     uniform=k // 2, flips=64))
        d = np.vstack(parts)
        lam = ia.lambda_min_chunked(q + d[:, :n], d[:, n:], ref, "full")
        out["samples"] += len(d)
        out["violations"] += int((lam < lam0).sum())
    # --- the adversary inside boxes and single radii ---
    for i in order[:args.adversary]:
        q = qs[i]
        s = bat.box_scale[i]
        lam_q = bat.lambda_min[i]
        if math.isfinite(s) and s > 0:
            half = s * cm.weights
            signs = -np.sign(bat.dlambda[i])
            signs[signs == 0] = 1.0
            starts = np.vstack([signs * half, np.zeros_like(half),
                                rng.choice([-1.0, 1.0], (2, len(half))) * half])
            val, ev = adversary(cm, q, half, starts, ia, ref)
            out["adv_evals"] += ev
            out["adv_violations"] += int(val < lam0)
            out["adv_box"].append((lam_q - val) / (lam_q - lam0))
        from scipy.optimize import minimize_scalar

        radii = bat.radius[i]
        for e in np.argsort(radii)[:3]:
            r = radii[e]
            if not (math.isfinite(r) and r > 0):
                continue

            def g(x, e=e, q=q):
                dd = np.zeros(cm.size)
                dd[e] = x
                return ia.lambda_min((q + dd[:n])[None], dd[None, n:], ref, "full")[0]

            res = minimize_scalar(g, bounds=(-r, r), method="bounded",
                                  options={"xatol": 1e-12 * max(r, 1e-9)})
            val = min(res.fun, g(r), g(-r))
            out["adv_violations"] += int(val < lam0)
            out["adv_used"].append((lam_q - val) / (lam_q - lam0))
    return out


# ----------------------------------------------------------------------------------------------
# The congruence box certificate (issue 17 §2, core/kernels/congruence.py) on its own


def verify_box(args, rng: np.random.Generator) -> tuple[list[str], int]:
    """Monte Carlo (args.box_samples in all) and the adversary inside the box certified by the
    congruence scale alone (Certified.box_scale_k), on every arm and reference, at random
    configurations and near the region (lambda_min < 3 lambda_0, where it is tight), against
    the independent lambda_min. Returns (printed lines, violations)."""
    cases = [(a, r) for a in ARMS for r in REFS]
    budget = int(args.box_samples) // len(cases) + 1
    lines = [f"{'arm':<10}{'reference':<14}{'samples':>12}{'viol.':>7}{'adv.viol':>9}"
             f"{'adv box':>8}{'s_k med':>9}{'s_k/today':>10}"]
    total = bad = 0
    for name, ref in cases:
        text, base, tip = arm_case(name)
        chain = our_chain(text, base, tip)
        ia = IndependentArm(text, base, tip, chain.locations)
        size = float(np.linalg.norm(chain.tip[:3, 3]))
        unc = Uncertainty(joint=args.joint, translation=args.translation * size,
                          rotation=args.rotation)
        cm = CertifiedModel(MarginModel(chain, MarginSettings(lambda_0=args.lambda0,
                                                              reference=ref)), unc)
        qs = random_configurations(chain, rng, 20 * args.box_configs)
        lam = ia.lambda_min(qs, None, ref, "full")
        near = qs[(lam > args.lambda0) & (lam < 3 * args.lambda0)][:args.box_configs // 2]
        far = qs[lam >= 3 * args.lambda0][:args.box_configs - len(near)]
        n = chain.n
        samples = viol = adv_viol = 0
        used: list[float] = []
        results = [cm.evaluate(q, exact=False, witness=False) for q in np.vstack([near, far])]
        cfgs = [(q, r) for q, r in zip(np.vstack([near, far]), results)
                if math.isfinite(r.box_scale_k) and r.box_scale_k > 0]
        scales = [r.box_scale_k for _, r in cfgs]
        gains = [r.box_scale_k / max(r.box_scale_c, r.box_scale_d) for _, r in cfgs
                 if max(r.box_scale_c, r.box_scale_d) > 0]
        per = max(budget // max(len(cfgs), 1), 1000)
        step = 0
        while samples < budget and cfgs:
            q, res = cfgs[step % len(cfgs)]
            step += 1
            signs = -np.sign(res.dlambda)
            signs[signs == 0] = 1.0
            d = box_samples(res.box_scale_k * cm.weights, n, signs, rng, vertices=per // 2,
                            uniform=per // 2, flips=64)
            got = ia.lambda_min_chunked(q + d[:, :n], d[:, n:], ref, "full")
            samples += len(d)
            viol += int((got < args.lambda0).sum())
        for q, res in cfgs[:args.adversary]:
            half = res.box_scale_k * cm.weights
            signs = -np.sign(res.dlambda)
            signs[signs == 0] = 1.0
            starts = np.vstack([signs * half, rng.choice([-1.0, 1.0], (2, len(half))) * half])
            val, _ = adversary(cm, q, half, starts, ia, ref)
            adv_viol += int(val < args.lambda0)
            used.append((res.lambda_min - val) / (res.lambda_min - args.lambda0))
        total += samples
        bad += viol + adv_viol
        med = lambda v: float(np.median(v)) if len(v) else float("nan")
        lines.append(f"{name:<10}{ref:<14}{samples:>12,}{viol:>7}{adv_viol:>9}"
                     f"{max(used) if used else float('nan'):>8.3f}{med(scales):>9.3f}"
                     f"{med(gains):>10.2f}")
    lines.append(f"congruence box: Monte-Carlo samples {total:,}, violations and adversary "
                 f"violations {bad} (must be 0); s_k med: median congruence scale; s_k/today: "
                 "median gain over max(C, D'); adv box: largest fraction of lambda - lambda_0 "
                 "the adversary consumed")
    return lines, bad


def exact_enclosures(name: str, ref: str, budget: int, rng: np.random.Generator) -> dict:
    """The degree-4 exact margins' enclosures [lo, hi] (docs/certified.md §2): samples of
    [0, lo) of every element and direction (uniform, and geometric up to lo) with an independent
    lambda_min below lambda_0 are violations, as is an hi where it is not below; lambda_0 is
    placed at 0.5 / 0.9 / 0.99 of lambda_min so that crossings are near."""
    case = Case(name, ref, "full")
    n = case.chain.n
    samples = violations = hi_violations = crossings = 0
    while samples < budget:
        q = random_configurations(case.chain, rng, 1)[0]
        lam_q = case.lam(q, 0, np.zeros(1))[0]
        for frac in (0.5, 0.9, 0.99):
            lam0 = frac * lam_q
            value, lower, upper, status, method = case.exact(q, lam0)
            for e in range(case.E):
                rotation = (e >= n and (e - n) % 6 >= 3) or (e < n and
                                                             not case.chain.is_prismatic[e])
                for side, sign in ((0, 1.0), (1, -1.0)):
                    top = min(lower[e, side], math.pi if rotation else 1.0)
                    d = np.concatenate([rng.uniform(0, top, 200),
                                        top * (1 - np.geomspace(1e-12, 0.5, 56))])
                    lam = case.lam(q, e, sign * d)
                    violations += int((lam < lam0 - 1e-11 * max(1.0, lam_q)).sum())
                    samples += len(d)
                    if math.isfinite(upper[e, side]):
                        crossings += 1
                        at = case.lam(q, e, np.array([sign * upper[e, side]]))[0]
                        hi_violations += int(at >= lam0 + 1e-11)
    return {"name": name, "ref": ref, "samples": samples, "violations": violations,
            "hi_violations": hi_violations, "crossings": crossings}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--samples", type=float, default=1e7, help="Monte-Carlo samples in all")
    parser.add_argument("--configs", type=int, default=400, help="configurations per case")
    parser.add_argument("--adversary", type=int, default=15, help="configurations per case")
    parser.add_argument("--lambda0", type=float, default=0.01)
    parser.add_argument("--joint", type=float, default=0.002, help="rad")
    parser.add_argument("--translation", type=float, default=0.001,
                        help="m per m of the arm's zero-pose tip distance")
    parser.add_argument("--rotation", type=float, default=0.002, help="rad")
    parser.add_argument("--exact-samples", type=float, default=1e7,
                        help="Monte-Carlo samples of the exact enclosures in all")
    parser.add_argument("--quick", action="store_true", help="1e5 samples, 60 configurations")
    parser.add_argument("--box-samples", type=float, default=1e7,
                        help="Monte-Carlo samples of the congruence box section in all")
    parser.add_argument("--box-configs", type=int, default=40,
                        help="configurations per case of the congruence box section")
    parser.add_argument("--box-only", action="store_true",
                        help="run the congruence box section alone")
    args = parser.parse_args()
    if args.quick:
        args.samples, args.configs, args.adversary = 1e5, 60, 3
        args.box_samples, args.box_configs = 1e5, 8
        args.exact_samples = 1e5
    if args.box_only:
        lines, bad = verify_box(args, np.random.default_rng(1717))
        print("\n".join(lines))
        return 0 if bad == 0 else 1
    rng = np.random.default_rng(2026)
    cases = [(a, r) for a in ARMS for r in REFS]
    budget = int(args.samples) // len(cases) + 1
    t0 = time.perf_counter()
    results = [run_case(a, r, args, rng, budget) for a, r in cases]
    dt = time.perf_counter() - t0

    print(f"lambda_0 = {args.lambda0}, rows = full; uncertainty: joints {args.joint} rad, "
          f"translations {args.translation} m per m of arm, rotations {args.rotation} rad; "
          f"{args.configs} random configurations per case; {dt:.0f} s, 1-min load average "
          f"{os.getloadavg()[0]:.1f}")
    print()
    head = (f"{'arm':<10}{'reference':<14}{'samples':>11}{'viol.':>7}{'adv.viol':>9}"
            f"{'adv box':>8}{'adv rad':>8}{'cert/exact':>11}{'near':>7}{'1st-ord unsafe':>15}"
            f"{'box s med':>10}{'cert/not/unsafe':>17}")
    print(head)
    tot = viol = adv = 0
    for r in results:
        tot += r["samples"]
        viol += r["violations"]
        adv += r["adv_violations"]
        used = max(r["adv_used"]) if r["adv_used"] else float("nan")
        used_box = max(r["adv_box"]) if r["adv_box"] else float("nan")
        ra = np.median(r["ratio_all"]) if r["ratio_all"] else float("nan")
        rn = np.median(r["ratio_near"]) if r["ratio_near"] else float("nan")
        oc = "/".join(str(int(v)) for v in r["outcomes"])
        print(f"{r['name']:<10}{r['ref']:<14}{r['samples']:>11,}{r['violations']:>7}"
              f"{r['adv_violations']:>9}{used_box:>8.3f}{used:>8.3f}{ra:>11.3f}{rn:>7.3f}"
              f"{100 * r['fo_unsafe']:>9.0f} % {100 * r['fo_unsafe_bn']:>3.0f}%"
              f"{r['box_scale_median']:>10.3f}{oc:>17}")
    print()
    print(f"Monte-Carlo samples: {tot:,}; violations: {viol} (must be 0); adversary "
          f"violations: {adv} (must be 0)")
    print("cert/exact: median certified / exact margin of the bottleneck joint (smallest exact "
          "margin); near: configurations with lambda < 1.5 lambda_0; 1st-ord unsafe: first-order "
          "margin > exact, all joints / bottleneck joint; adv box / adv rad: largest fraction of "
          "lambda - lambda_0 the adversary consumed inside a certified box / a certified radius "
          "(< 1: it never reached lambda_0); cert/not/unsafe: box outcomes outside D")
    ex_cases = [(a, r) for a in ARMS for r in REFS]
    ex_budget = int(args.exact_samples) // len(ex_cases) + 1
    t0 = time.perf_counter()
    exact = [exact_enclosures(a, r, ex_budget, rng) for a, r in ex_cases]
    print()
    print(f"exact enclosures [lo, hi] ({time.perf_counter() - t0:.0f} s)")
    print(f"{'arm':<10}{'reference':<14}{'samples':>12}{'viol.':>7}{'crossings':>10}"
          f"{'hi viol.':>9}")
    ex_viol = 0
    for r in exact:
        ex_viol += r["violations"] + r["hi_violations"]
        print(f"{r['name']:<10}{r['ref']:<14}{r['samples']:>12,}{r['violations']:>7}"
              f"{r['crossings']:>10}{r['hi_violations']:>9}")
    print(f"exact-enclosure samples: {sum(r['samples'] for r in exact):,}; violations: "
          f"{ex_viol} (must be 0)")
    print()
    lines, bad = verify_box(args, np.random.default_rng(1717))
    print("\n".join(lines))
    return 0 if viol == 0 and adv == 0 and ex_viol == 0 and bad == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
