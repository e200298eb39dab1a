"""Exact margins (derivation.md §1: certified steps on the exact determinant polynomial, polished
to 1e-10) against dense scans of Pinocchio's lambda_min along the direction (independent
kinematics), refined to a root by brentq; a perturbed starting geometry; a constructed dip
narrower than the old grid's step."""
from __future__ import annotations

import math

import numpy as np
import pytest
from robots import PinArm, insert_virtual_chain, pin_lambda_min, pr2_arm_text

BASE, TIP = "torso_lift_link", "l_gripper_tool_frame"
ROWS = [0, 1, 2, 3, 4, 5]
L0 = 0.01
# near the reference trajectory's bottleneck (elbow flexed toward straight): crossings exist
Q_NEAR = np.array([0.3, 0.4, 0.5, -0.8, 0.2, -0.9, 0.1])


@pytest.fixture(scope="module")
def model():
    from singularity_monitor import resources
    from singularity_monitor.core.margins import MarginModel, MarginSettings
    from singularity_monitor.core.urdf import load_urdf

    chain = load_urdf(resources.pr2_urdf()).chain(BASE, TIP)
    return MarginModel(chain, MarginSettings(lambda_0=L0, locations=("l_upper_arm_roll_joint",
                                                                      "l_wrist_roll_joint")))


def dense_first_crossing(lam_fn, x0, c, sign, rng_max, points=6000):
    """First delta on a dense grid where lambda_min < L0 (and the grid step), or inf."""
    step = rng_max / points
    for k in range(1, points + 1):
        x = x0.copy()
        x[c] += sign * k * step
        if lam_fn(x) < L0:
            return k * step, step
    return math.inf, step


def test_joint_exact_margins_match_dense_scan(model):
    from singularity_monitor.core.exact import ExactSolver

    arm = PinArm(pr2_arm_text(), BASE, TIP, model.chain.names)
    lam = lambda q: pin_lambda_min(arm, q, "spatial", ROWS)
    assert lam(Q_NEAR) > L0
    solver = ExactSolver(model)
    plus, minus = solver.joints(Q_NEAR)
    crossings = 0
    for j in range(7):
        for sign, got in ((1, plus[j]), (-1, minus[j])):
            want, step = dense_first_crossing(lam, Q_NEAR, j, sign, math.pi, points=1500)
            if math.isinf(want):
                assert math.isinf(got), (j, sign, got)
                continue
            crossings += 1
            assert want - step <= got <= want + 1e-9, (j, sign, got, want)
            x = Q_NEAR.copy()
            x[j] += sign * got
            assert lam(x) == pytest.approx(L0, abs=1e-8)  # a root of the real lambda_min
    assert crossings >= 3


def test_virtual_exact_margins_match_dense_scan(model):
    from singularity_monitor.core.exact import ExactSolver

    text, tip, vn = insert_virtual_chain(pr2_arm_text(), "l_upper_arm_roll_link", TIP)
    names = model.chain.names[:3] + vn + model.chain.names[3:]
    arm = PinArm(text, BASE, tip, names)
    real = [i for i, n in enumerate(names) if not n.startswith("virt_")]
    lam = lambda x: pin_lambda_min(arm, x, "spatial", ROWS, columns=real)
    x0 = np.concatenate([Q_NEAR[:3], np.zeros(6), Q_NEAR[3:]])
    solver = ExactSolver(model)
    plus, minus = solver.virtual(Q_NEAR, "l_upper_arm_roll_joint")
    found = 0
    for a in range(6):
        r = 1.0 if a < 3 else math.pi
        for sign, got in ((1, plus[a]), (-1, minus[a])):
            want, step = dense_first_crossing(lam, x0, 3 + a, sign, r, points=1000)
            if math.isinf(want):
                assert math.isinf(got)
                continue
            found += 1
            assert want - step <= got <= want + 1e-9, (a, sign, got, want)
    assert found >= 2


def test_no_crossing_and_inside_region(model):
    from singularity_monitor.core.exact import ExactSolver

    solver = ExactSolver(model)
    # a tool-frame geometry error cannot change the spatial Jacobian: no crossing, ever
    plus, minus = solver.virtual(Q_NEAR, "l_wrist_roll_joint")
    assert np.isinf(plus).all() and np.isinf(minus).all()
    # the last joint does not change the spatial Jacobian either
    p, m = solver.joints(Q_NEAR, [6])
    assert math.isinf(p[0]) and math.isinf(m[0])
    # already inside D (elbow straight): exact margin 0
    q = Q_NEAR.copy()
    q[3] = 0.0
    arm = PinArm(pr2_arm_text(), BASE, TIP, model.chain.names)
    assert pin_lambda_min(arm, q, "spatial", ROWS) < L0
    ex = solver.evaluate(q)
    assert (ex.joint == 0).all() and (ex.virtual == 0).all()


# ----------------------------------------------------------------------------------------------
# Roots to 1e-6 against Pinocchio on more chains, references and rows; alpha != 0; a narrow dip


def _pin_first_root(lam_fn, x0, c, sign, rng_max, lam0, points):
    """First crossing along +-e_c by a dense Pinocchio scan, refined by brentq in its cell."""
    from scipy.optimize import brentq

    step = rng_max / points
    prev = 0.0
    for k in range(1, points + 1):
        x = x0.copy()
        x[c] += sign * k * step

        if lam_fn(x) < lam0:
            def f(d):
                y = x0.copy()
                y[c] += sign * d
                return lam_fn(y) - lam0

            return brentq(f, prev, k * step, xtol=1e-13), step
        prev = k * step
    return math.inf, step


def _check_against_scan(lam_fn, x0, c, got_plus, got_minus, rng_max, lam0, points=700):
    found = 0
    for sign, got in ((1, got_plus), (-1, got_minus)):
        want, step = _pin_first_root(lam_fn, x0, c, sign, rng_max, lam0, points)
        if math.isinf(want):
            if math.isfinite(got):  # only a dip narrower than the scan step may be seen
                x = x0.copy()
                x[c] += sign * got
                assert lam_fn(x) == pytest.approx(lam0, abs=1e-9)
            continue
        found += 1
        assert abs(got - want) <= 1e-6, (c, sign, got, want)
    return found


@pytest.mark.parametrize("name,ref,rows", [("generated", "end_effector", "full"),
                                           ("generated", "end_effector", "translation"),
                                           ("ur5", "end_effector", "rotation"),
                                           ("panda", "spatial", "full")])
def test_exact_roots_match_pinocchio(name, ref, rows):
    """Joints (incl. prismatic and continuous ones) and the virtual joints of one location:
    |exact - Pinocchio root| <= 1e-6, both directions, 0.5 m translation range."""
    from robots import ROW_INDICES, arm_case, our_chain, random_configurations, virtual_pin

    from singularity_monitor.core.exact import ExactSolver
    from singularity_monitor.core.margins import MarginModel, MarginSettings

    text, base, tip = arm_case(name)
    chain = our_chain(text, base, tip)
    loc = chain.locations[len(chain.locations) // 2]
    rng = np.random.default_rng(11)
    qs = random_configurations(chain, rng, 400)
    plain = MarginModel(chain, MarginSettings(lambda_0=0.0, reference=ref, rows=rows,
                                              locations=()))
    lam = plain.evaluate_batch(qs).lambda_min
    lam0 = float(np.quantile(lam, 0.3))
    q = qs[(lam > 1.05 * lam0) & (lam < 2.5 * lam0)][0]
    model = MarginModel(chain, MarginSettings(lambda_0=lam0, reference=ref, rows=rows,
                                              locations=(loc,)))
    solver = ExactSolver(model, range_trans=0.5)
    pa = virtual_pin(name, loc)
    idx = chain.location_index(loc)
    real = [c for c in range(chain.n + 6) if not idx <= c < idx + 6]
    lam_fn = lambda x: pin_lambda_min(pa, x, ref, ROW_INDICES[rows], real)
    x0 = np.concatenate([q[:idx], np.zeros(6), q[idx:]])
    found = 0
    jp, jm = solver.joints(q)
    for j in range(chain.n):
        col = j if j < idx else j + 6
        r = 0.5 if chain.joints[j].type == "prismatic" else math.pi
        found += _check_against_scan(lam_fn, x0, col, jp[j], jm[j], r, lam0)
    vp, vm = solver.virtual(q, loc)
    for a in range(6):
        found += _check_against_scan(lam_fn, x0, idx + a, vp[a], vm[a],
                                     0.5 if a < 3 else math.pi, lam0)
    assert found >= 2


def test_exact_from_a_perturbed_geometry_matches_pinocchio(model):
    """virtual(q, location, alpha=...) starts from a non-zero geometry error (Remark 5.2)."""
    from singularity_monitor.core.exact import ExactSolver

    text, tip, vn = insert_virtual_chain(pr2_arm_text(), "l_upper_arm_roll_link", TIP)
    names = model.chain.names[:3] + vn + model.chain.names[3:]
    arm = PinArm(text, BASE, tip, names)
    real = [i for i, n in enumerate(names) if not n.startswith("virt_")]
    lam = lambda x: pin_lambda_min(arm, x, "spatial", ROWS, columns=real)
    alpha = np.array([0.02, -0.01, 0.015, 0.03, -0.02, 0.01])
    x0 = np.concatenate([Q_NEAR[:3], alpha, Q_NEAR[3:]])
    plus, minus = ExactSolver(model).virtual(Q_NEAR, "l_upper_arm_roll_joint", alpha=alpha)
    found = sum(_check_against_scan(lam, x0, 3 + a, plus[a], minus[a],
                                    1.0 if a < 3 else math.pi, L0, points=500)
                for a in range(6))
    assert found >= 2


def test_narrow_dip_missed_by_a_grid_is_found(model):
    """A dip below lambda_0 narrower than 0.01 rad between two points of the old 256-point grid
    (step pi/256 = 0.012 rad): a grid search sees no crossing there, the certified stepping
    finds it, at the dip's first root (Pinocchio, brentq)."""
    from scipy.optimize import brentq, minimize_scalar

    from singularity_monitor.core.exact import ExactSolver
    from singularity_monitor.core.margins import MarginModel, MarginSettings

    arm = PinArm(pr2_arm_text(), BASE, TIP, model.chain.names)
    j = 1  # lambda_min along the shoulder lift has an interior minimum well below lambda(0)

    def lam_at(d):
        x = Q_NEAR.copy()
        x[j] += d
        return pin_lambda_min(arm, x, "spatial", ROWS)

    opt = minimize_scalar(lam_at, bounds=(1.3, 1.6), method="bounded",
                          options={"xatol": 1e-12})
    dstar, mval = float(opt.x), float(opt.fun)
    h = 1e-4
    curv = (lam_at(dstar + h) - 2 * mval + lam_at(dstar - h)) / h ** 2
    grid = math.pi * np.arange(1, 257) / 256
    for width in (0.006, 0.004, 0.003, 0.002, 0.0015):
        lam0 = mval + 0.5 * curv * (width / 2) ** 2
        if all(lam_at(d) >= lam0 for d in grid):
            break
    else:  # pragma: no cover - a grid point always sits in the dip
        pytest.fail("could not place the dip between grid points")
    assert lam_at(0.0) > lam0
    left = brentq(lambda d: lam_at(d) - lam0, dstar - 0.01, dstar, xtol=1e-13)
    right = brentq(lambda d: lam_at(d) - lam0, dstar, dstar + 0.01, xtol=1e-13)
    assert right - left < 0.01
    # nothing below lambda_0 before the dip (dense check)
    assert min(lam_at(d) for d in np.linspace(0.0, left - 1e-6, 3000)) >= lam0
    dip = MarginModel(model.chain, MarginSettings(lambda_0=lam0, locations=()))
    plus, _ = ExactSolver(dip).joints(Q_NEAR, [j])
    assert abs(plus[0] - left) <= 1e-6
    assert lam_at(0.5 * (left + right)) < lam0


def test_one_definition_of_the_exact_search_constants_and_element_keys(model):
    """The exact search's tolerance and iteration cap are defined once (certified.EXACT_TOL /
    EXACT_MAXIT, used by ExactSolver and CertifiedModel alike), and the certified model's
    element names are the element keys every other consumer uses."""
    from singularity_monitor.core import certified, exact
    from singularity_monitor.core.certified import CertifiedModel

    assert exact.TOL == certified.EXACT_TOL == 1e-10 and exact.MAXIT == certified.EXACT_MAXIT
    cm = CertifiedModel(model)
    solver = exact.ExactSolver(model)
    assert (solver.tol, solver.maxit) == (cm.exact_tol, cm.exact_maxit)
    assert cm.names == tuple(e.key for e in model.elements)
