"""The degree-4 exact margins (docs/certified.md §2) and their certified enclosures [lo, hi],
against independent kinematics (test/independent.py: plain numpy from the URDF text).

* Monte Carlo (>= 10^5 samples): no sample of [0, lo) is inside the region, lambda_min < lambda_0
  at hi, on every arm and reference of the certified tests, every row choice, prismatic joints,
  length_scale != 1, lambda_0 placed just below lambda_min (crossings nearby).
* issue 16: at translation_range 1000 the stepping search's whole-range interpolant skipped the
  first crossing (l_elbow_flex_joint/ty 0.8085 where the dense scan gives 0.67675); a dense
  independent scan over every accepted range (1 mm, 1 m, 1000 m) now agrees.
* constructed tangential touches (lambda_0 = a local minimum of lambda_min along the path) and
  repeated eigenvalues.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from exact_cases import Case
from independent import IndependentArm
from robots import ERD_ARMS, our_chain, pr2_arm_text, random_configurations

from singularity_monitor.core import kinematics as K
from singularity_monitor.core.exact import ExactSolver
from singularity_monitor.core.kernels.common import EXACT_FOUND, EXACT_NOT_REACHED
from singularity_monitor.core.kernels.exact_margins import METHOD_STEPPING
from singularity_monitor.core.margins import MarginModel, MarginSettings

pytestmark = pytest.mark.slow

BASE, TIP = "torso_lift_link", "l_gripper_tool_frame"
Q_ISSUE = np.array([0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1])
#: the independent lambda_min's rounding next to the package's (both ~1e-16 relative)
ROUND = 1e-11
MC_CASES = ([("pr2", r, "full") for r in ("spatial", "end_effector")]
            + [("generated", r, "full") for r in ("spatial", "end_effector")]
            + [("pr2", "end_effector", "translation"), ("pr2", "spatial", "rotation"),
               ("generated", "end_effector", "translation")]
            + [(a.name, "end_effector", "full") for a in ERD_ARMS[:2]])
_TALLY = {"samples": 0}


@pytest.mark.parametrize("name,ref,rows", MC_CASES)
def test_enclosures_hold_against_independent_kinematics(name, ref, rows):
    """Per element and direction: samples of [0, lo) (uniform, and geometric up to lo) all have
    lambda_min >= lambda_0; lambda_min(hi) < lambda_0; no crossing reported means none on
    [0, R]; lo <= value <= hi."""
    case = Case(name, ref, rows, length_scale=0.5 if name == "generated" else 1.0)
    rng = np.random.default_rng(abs(hash((name, ref, rows))) % 2**32)
    samples = crossings = 0
    for q in random_configurations(case.chain, rng, 4):
        lam_q = case.lam(q, 0, np.zeros(1))[0]
        for frac in (0.5, 0.95):
            lam0 = frac * lam_q
            value, lower, upper, status, method = case.exact(q, lam0)
            assert not (method == METHOD_STEPPING).any()
            for e in range(case.E):
                for side, sign in ((0, 1.0), (1, -1.0)):
                    lo, v, hi = lower[e, side], value[e, side], upper[e, side]
                    assert lo <= v <= hi, (e, side, lo, v, hi)
                    n = case.chain.n
                    rotation = (e >= n and (e - n) % 6 >= 3) or (e < n and
                                                                 not case.chain.is_prismatic[e])
                    reach = math.pi if rotation else 1.0  # the search ranges (physical units)
                    top = min(lo, reach)
                    d = np.concatenate([rng.uniform(0, top, 120),
                                        top * (1 - np.geomspace(1e-12, 0.5, 40))])
                    got = case.lam(q, e, sign * d)
                    assert got.min() >= lam0 - ROUND * max(1.0, lam_q), \
                        (name, e, side, lo, d[np.argmin(got)], got.min(), lam0)
                    samples += len(d)
                    if math.isfinite(hi):
                        crossings += 1
                        assert case.lam(q, e, np.array([sign * hi]))[0] < lam0 + ROUND, \
                            (e, side, hi)
    _TALLY["samples"] += samples
    assert samples >= 10_000 and crossings >= 20


def test_monte_carlo_total():
    """The cases above together took >= 10^5 independent samples (run after them)."""
    if _TALLY["samples"] == 0:
        pytest.skip("run with the Monte Carlo cases")
    assert _TALLY["samples"] >= 100_000


def _dense_first(case: Case, q: np.ndarray, e: int, sign: float, lam0: float, R: float
                 ) -> tuple[float, float]:
    """First point of a dense scan of [0, R] inside the region (and the scan's step there):
    1e-4 steps up to 5, then geometric to R (1e-4 relative)."""
    fine = np.linspace(0.0, min(R, 5.0), 50_001)[1:]
    grid = fine if R <= 5.0 else np.concatenate([fine, np.geomspace(5.0, R, 90_000)])
    lam = np.concatenate([case.lam(q, e, sign * grid[s:s + 20000])
                          for s in range(0, len(grid), 20000)])
    inside = np.flatnonzero(lam < lam0)
    if not len(inside):
        return math.inf, 0.0
    k = inside[0]
    return grid[k], grid[k] - (grid[k - 1] if k else 0.0)


@pytest.mark.parametrize("R", [1e-3, 1.0, 1000.0])
def test_translation_range_matches_a_dense_scan(R):
    """issue 16's configuration, every t* element both ways, at the smallest, default and largest
    accepted translation_range: the first crossing of a dense independent scan lies in
    [lo, value + step], and no scan point before lo is inside."""
    case = Case("pr2", "spatial", "full")
    lam0 = 0.01
    value, lower, upper, status, method = case.exact(Q_ISSUE, lam0, range_trans=R)
    n = case.chain.n
    checked = 0
    for e in range(n, case.E):
        if (e - n) % 6 >= 3 or case.cannot[e]:
            continue
        for side, sign in ((0, 1.0), (1, -1.0)):
            want, step = _dense_first(case, Q_ISSUE, e, sign, lam0, R)
            got, lo = value[e, side], lower[e, side]
            if math.isinf(want):
                assert math.isinf(got) and status[e, side] == EXACT_NOT_REACHED, (e, side, got)
                continue
            checked += 1
            assert status[e, side] == EXACT_FOUND
            assert lo <= want and want - step <= got, (e, side, lo, got, want, step)
    if R >= 1.0:
        assert checked >= 2


def test_issue_16_elements_at_range_1000():
    """The two values issue 16 found wrong (0.8085 and 0.3193, above the true crossings):
    through the public solver, at the analyze command's default locations."""
    chain = our_chain(pr2_arm_text(), BASE, TIP)
    model = MarginModel(chain, MarginSettings(locations=("l_shoulder_lift_joint",
                                                         "l_elbow_flex_joint")))
    arm = IndependentArm(pr2_arm_text(), BASE, TIP, ("l_shoulder_lift_joint",
                                                      "l_elbow_flex_joint"))
    plus, minus = ExactSolver(model, range_trans=1000.0).virtual(Q_ISSUE, "l_elbow_flex_joint")
    got_ty = min(plus[1], minus[1])
    plus, minus = ExactSolver(model, range_trans=1000.0).virtual(Q_ISSUE, "l_shoulder_lift_joint")
    got_tz = min(plus[2], minus[2])
    for col, got in ((6 + 1, got_ty), (2, got_tz)):
        d = np.linspace(0, 1.5, 150_001)
        lam = []
        for sign in (1.0, -1.0):
            virt = np.zeros((len(d), 12))
            virt[:, col] = sign * d
            lam.append(arm.lambda_min(np.repeat(Q_ISSUE[None], len(d), 0), virt))
        first = min(d[np.flatnonzero(v < 0.01)[0]] for v in lam if (v < 0.01).any())
        assert first - 1e-5 <= got <= first + 1e-9, (col, got, first)
    # the issue's own dense-scan values (the stepping search gave 0.8085 and 0.3193)
    assert got_ty == pytest.approx(0.67675, abs=2e-5)
    assert got_tz == pytest.approx(0.3117, abs=1e-4)


def test_tangential_touch_is_never_above_the_touch():
    """lambda_0 set to a local minimum of lambda_min along a joint's path (and 1e-9 below and
    above it): the reported margin never passes the first point at or below lambda_0."""
    case = Case("pr2", "spatial", "full")
    rng = np.random.default_rng(7)
    touched = 0
    for q in random_configurations(case.chain, rng, 20):
        for e in range(1, case.chain.n - 1):
            d = np.linspace(0, math.pi, 4001)
            lam = case.lam(q, e, d)
            mins = np.flatnonzero((lam[1:-1] < lam[:-2]) & (lam[1:-1] < lam[2:])) + 1
            if not len(mins) or lam[:mins[0]].min() < lam[mins[0]]:
                continue
            i = mins[0]
            # refine the local minimum on the independent kinematics
            a, b = d[i - 1], d[i + 1]
            for _ in range(60):
                m1, m2 = a + (b - a) / 3, b - (b - a) / 3
                f1, f2 = case.lam(q, e, np.array([m1, m2]))
                a, b = (a, m2) if f1 < f2 else (m1, b)
            dmin = 0.5 * (a + b)
            lmin = case.lam(q, e, np.array([dmin]))[0]
            for shift in (-1e-9, 0.0, 1e-9):
                lam0 = lmin + shift * lmin
                value, lower, _, _, _ = case.exact(q, lam0)
                lo, v = lower[e, 0], value[e, 0]
                # nothing in [0, lo) is inside; a touch at or below lambda_0 bounds the margin
                dd = np.linspace(0, min(lo, math.pi), 2000, endpoint=False)
                assert case.lam(q, e, dd).min() >= lam0 - ROUND
                if shift > 0:
                    assert v <= dmin + 1e-6, (e, v, dmin)
                touched += 1
        if touched >= 12:
            break
    assert touched >= 6


def test_repeated_eigenvalues():
    """Three orthogonal revolute axes through one point, rows = rotation: G = I at q = 0 (a
    triple eigenvalue); against a dense scan of every joint both ways."""
    from robots import serial_urdf

    from singularity_monitor.core.urdf import load_urdf

    text = serial_urdf([("revolute", "0 0 0.1", "0 0 0", "0 0 1"),
                        ("revolute", "0 0 0", "0 0 0", "0 1 0"),
                        ("revolute", "0 0 0", "0 0 0", "1 0 0")])
    chain = load_urdf(text).chain("b", "tip")
    model = MarginModel(chain, MarginSettings(rows="rotation", locations=(), lambda_0=0.3))
    arm = IndependentArm(text, "b", "tip")
    q = np.zeros(3)
    lam = np.linalg.eigvalsh(K.jacobian(chain, q)[3:] @ K.jacobian(chain, q)[3:].T)
    assert np.allclose(lam, 1.0)
    plus, minus = ExactSolver(model).joints(q)
    d = np.linspace(0, math.pi, 200_001)
    for j in range(3):
        for sign, got in ((1.0, plus[j]), (-1.0, minus[j])):
            qs = np.zeros((len(d), 3))
            qs[:, j] = sign * d
            inside = np.flatnonzero(arm.lambda_min(qs, rows="rotation") < 0.3)
            want = d[inside[0]] if len(inside) else math.inf
            if math.isinf(want):
                assert math.isinf(got)
            else:
                assert want - 2e-5 <= got <= want + 1e-9, (j, sign, got, want)
