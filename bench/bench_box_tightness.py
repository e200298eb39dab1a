"""How tight is the certified uncertainty box? (issue 17 §2) - a benchmark that prints figures.

For each arm (PR2 left arm, UR10, TIAGo's arm with its prismatic torso, Baxter's left arm; all
from example-robot-data but the PR2 arm of the package) and random configurations within the
joint limits with lambda_min > lambda_0 (lambda_0 = 0.01, spatial J, rows full, every
uncertainty location), with 0.002 rad per joint, 1 mm per translation and 0.002 rad per
rotation:

* s_c: the certified box scale, today's (max of bounds C and D', docs/derivation.md §2), the
  congruence certificate alone (core/kernels/congruence.py) and the published one (the max);
* s_u: the smallest scale at which an adversarial search finds a point inside the region:
  multi-start L-BFGS-B (the first-order worst corner, random vertices) minimising lambda_min
  over the box scaled by s, bracketed from the first-order estimate and bisected on s; every
  point is evaluated by test/independent.py (plain numpy forward kinematics from the URDF text,
  not the package's kernels), so s_u is an upper bound of the true unsafe scale and s_c / s_u
  a lower bound of the true tightness;
* the distribution of s_c / s_u (median, p10, p90) and the violations (s_c > s_u: must be 0);
* the per-tick cost of kernels.tick.tick_kernel (the one the models call: the three box
  certificates from one forward kinematics and eigen-decomposition).

Run: AMENT_PREFIX_PATH=$PWD/.venv PYTHONPATH=$PWD .venv/bin/python bench/bench_box_tightness.py
(--configs 25 per arm by default, a few minutes on a quiet 2-core machine; --quick: 4 configs)
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "test"))

from independent import IndependentArm
from paths import erd_robots
from robots import arm_case, our_chain, random_configurations

from singularity_monitor.core.certified import CertifiedModel, Uncertainty
from singularity_monitor.core.kernels import tick
from singularity_monitor.core.kernels.warm_up import warm_up
from singularity_monitor.core.margins import MarginModel, MarginSettings

LAMBDA_0 = 0.01
#: (name, URDF under example-robot-data's robots/ or None for the package's PR2 arm, base, tip)
ARMS = (("pr2", None, "", ""),
        ("ur10", "ur_description/urdf/ur10_robot.urdf", "base_link", "tool0"),
        ("tiago", "tiago_description/robots/tiago_no_hand.urdf", "torso_fixed_link",
         "arm_tool_link"),
        ("baxter", "baxter_description/urdf/baxter.urdf", "torso", "left_gripper"))


def arm_text(name: str, urdf: str | None, base: str, tip: str) -> tuple[str, str, str]:
    if urdf is None:
        return arm_case(name)
    return (erd_robots() / urdf).read_text(encoding="utf-8"), base, tip


class Adversary:
    """min lambda_min over |delta| <= s w by multi-start L-BFGS-B, on the independent arm."""

    def __init__(self, ia: IndependentArm, q: np.ndarray, w: np.ndarray, n: int):
        self.ia, self.q, self.w, self.n = ia, q, w, n
        self.evals = 0

    def lam(self, d: np.ndarray) -> np.ndarray:
        d = np.atleast_2d(d)
        self.evals += len(d)
        return self.ia.lambda_min(self.q + d[:, :self.n], d[:, self.n:])

    def minimise(self, s: float, starts: np.ndarray) -> tuple[float, np.ndarray]:
        from scipy.optimize import minimize

        E = len(self.w)
        h = 1e-7
        eye = np.eye(E) * h

        def fun(u):
            pts = np.vstack([u, u + eye, u - eye])
            vals = self.lam(pts * (s * self.w))
            grad = (vals[1:E + 1] - vals[E + 1:]) / (2 * h)
            return vals[0], grad

        best, arg = math.inf, np.zeros(E)
        for u0 in starts:
            res = minimize(fun, u0, jac=True, method="L-BFGS-B", bounds=[(-1.0, 1.0)] * E,
                           options={"maxiter": 60})
            u = np.clip(res.x, -1.0, 1.0)
            val = float(self.lam(u * s * self.w)[0])  # re-evaluated at the clipped point
            if val < best:
                best, arg = val, u
            if best < LAMBDA_0:
                break
        return best, arg

    def unsafe_scale(self, s_guess: float, signs: np.ndarray, rng: np.random.Generator,
                     starts: int = 3) -> float:
        """The smallest s found with a point of the box s w inside the region (inf: none up
        to 256 s_guess)."""
        E = len(self.w)
        st = np.vstack([signs, rng.choice([-1.0, 1.0], (starts - 1, E))])
        s = s_guess
        hi = math.inf
        for _ in range(9):  # bracket
            val, u = self.minimise(s, st)
            if val < LAMBDA_0:
                hi = s
                break
            s *= 2.0
        if not math.isfinite(hi):
            return math.inf
        lo = 0.0
        for _ in range(7):  # bisect
            mid = 0.5 * (lo + hi)
            val, u = self.minimise(mid, st)
            if val < LAMBDA_0:
                hi = mid
            else:
                lo = mid
        return hi


def tick_cost(cm: CertifiedModel, qs: np.ndarray, repeat: int) -> float:
    """us per call of kernels.tick.tick_kernel (the one the models call: bounds C, D' and the
    congruence certificate from one forward kinematics) on the configurations."""
    args = cm.tick_args()
    nr, m, nl, E = len(cm._rows), cm.n, len(cm._locs), cm.size
    out = (np.empty(nr), np.empty(m), np.empty(m), np.empty((nl, 6)), np.empty((nl, 6)),
           np.empty(E), np.empty(0), np.empty(5))
    t0 = time.perf_counter()
    for _ in range(repeat):
        for q in qs:
            tick.tick_kernel(q, *args, *out)
    return (time.perf_counter() - t0) / (repeat * len(qs)) * 1e6


def pct(a: np.ndarray) -> str:
    a = a[np.isfinite(a)]
    if not len(a):
        return "n/a"
    return (f"median {np.median(a):.3g}  p10 {np.quantile(a, 0.1):.3g}  "
            f"p90 {np.quantile(a, 0.9):.3g}")


def run_arm(spec, configs: int, seed: int, unc: Uncertainty) -> dict:
    name = spec[0]
    text, base, tip = arm_text(*spec)
    chain = our_chain(text, base, tip)
    ia = IndependentArm(text, base, tip, chain.locations)
    model = MarginModel(chain, MarginSettings(lambda_0=LAMBDA_0, uncertainty=unc))
    cm = CertifiedModel(model, unc)
    rng = np.random.default_rng(seed)
    qs = random_configurations(chain, rng, 40 * configs)
    lam = ia.lambda_min(qs)
    qs = qs[lam > LAMBDA_0][:configs]
    rows = []
    for q in qs:
        res = cm.evaluate(q, exact=False, witness=False)
        old = max(res.box_scale_c, res.box_scale_d)
        fo_sum = float(np.sum(cm.weights * np.abs(res.dlambda)))
        s_fo = (res.lambda_min - LAMBDA_0) / fo_sum if fo_sum > 0 else math.inf
        signs = -np.sign(res.dlambda)
        signs[signs == 0] = 1.0
        adv = Adversary(ia, q, cm.weights, chain.n)
        s_u = adv.unsafe_scale(max(min(s_fo, 100.0), res.box_scale, 1e-3), signs, rng)
        rows.append((res.lambda_min, old, res.box_scale_k, res.box_scale, s_u, s_fo))
    a = np.array(rows)
    return {"name": name, "E": cm.size, "n": chain.n, "rows": a, "us": tick_cost(cm, qs, 20)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--configs", type=int, default=25, help="configurations per arm")
    ap.add_argument("--quick", action="store_true", help="4 configurations per arm")
    ap.add_argument("--arms", default=",".join(a[0] for a in ARMS),
                    help="comma-separated subset of " + ", ".join(a[0] for a in ARMS))
    ap.add_argument("--seed", type=int, default=17)
    args = ap.parse_args(argv)
    configs = 4 if args.quick else args.configs
    if configs < 1:
        ap.error("--configs must be >= 1")
    names = [s.strip() for s in args.arms.split(",") if s.strip()]
    unknown = sorted(set(names) - {a[0] for a in ARMS})
    if unknown:
        ap.error(f"unknown arm(s): {', '.join(unknown)}")
    unc = Uncertainty(joint=0.002, translation=0.001, rotation=0.002)
    warm_up()
    print(f"lambda_0 {LAMBDA_0}, spatial, rows full, every location; joints {unc.joint} rad, "
          f"translations {unc.translation} m, rotations {unc.rotation} rad")
    violations = 0
    for spec in ARMS:
        if spec[0] not in names:
            continue
        t0 = time.perf_counter()
        r = run_arm(spec, configs, args.seed, unc)
        a = r["rows"]
        lam, old, new, pub, s_u, s_fo = a.T
        violations += int(np.sum(pub > s_u))
        print(f"\n{r['name']} ({r['n']} joints, {r['E']} elements, {len(a)} configurations, "
              f"{time.perf_counter() - t0:.0f} s)")
        print(f"  s_c today (C, D')      {pct(old)}")
        print(f"  s_c congruence         {pct(new)}")
        print(f"  s_c published (max)    {pct(pub)}")
        print(f"  s_u (adversary)        {pct(s_u)}   first-order estimate {pct(s_fo)}")
        print(f"  s_c / s_u today        {pct(old / s_u)}")
        print(f"  s_c / s_u published    {pct(pub / s_u)}")
        print(f"  gain published / today {pct(pub / old)}")
        print(f"  violations (s_c > s_u) {int(np.sum(pub > s_u))}")
        print(f"  tick cost: kernels.tick.tick_kernel {r['us']:.1f} us")
    print(f"\nviolations in all: {violations}")
    return 1 if violations else 0


if __name__ == "__main__":
    sys.exit(main())
