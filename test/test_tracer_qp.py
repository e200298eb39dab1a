"""Tracer core (no ROS): tracking on the default curve, limits, and the QP against independent
solves. Independent sides: Pinocchio for the tip position and the Jacobian, the URDF limits
parsed here with ElementTree, scipy SLSQP, scipy's BVLS and a dense KKT solve for the QP."""
from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
import yaml
from paths import REPO
from robots import PinArm, pr2_arm_text
from scipy.optimize import lsq_linear, minimize

from singularity_monitor.core.tracer import Lissajous, QpSettings, Tracer, TracerError, tip_position
from singularity_monitor.core.tracer_config import TracerConfig

# Bounds stated in docs/tracer.md (measured: 0.10 mm RMS, 0.14 mm max).
RMS_BOUND = 0.5e-3
MAX_BOUND = 1.0e-3


def _defaults() -> dict:
    with open(REPO / "config" / "tracer.yaml", encoding="utf-8") as handle:
        return yaml.safe_load(handle)["/**"]["ros__parameters"]


def urdf_limits(names):
    """(lower, upper, velocity) per joint straight from the URDF text (inf where absent)."""
    root = ET.fromstring(pr2_arm_text())
    out = {}
    for j in root.iter("joint"):
        lim = j.find("limit")
        cont = j.get("type") == "continuous"
        lo = -np.inf if cont or lim is None or lim.get("lower") is None else float(lim.get("lower"))
        hi = np.inf if cont or lim is None or lim.get("upper") is None else float(lim.get("upper"))
        vel = np.inf if lim is None or lim.get("velocity") is None else float(lim.get("velocity"))
        out[j.get("name")] = (lo, hi, vel)
    return (np.array([out[n][0] for n in names]), np.array([out[n][1] for n in names]),
            np.array([out[n][2] for n in names]))


@pytest.fixture(scope="module")
def setup(pr2_chain):
    tracer = TracerConfig().tracer(pr2_chain)
    trace = tracer.run(tracer.steps_per_period())
    pin = PinArm(pr2_arm_text(), pr2_chain.base_link, pr2_chain.tip_link, pr2_chain.names)
    return tracer, trace, pin


def test_period_is_10_to_20_s_and_curve_closes(setup):
    tracer, _, _ = setup
    c = tracer.curve
    assert 10.0 <= c.period <= 20.0
    np.testing.assert_allclose(c.position(c.period), c.position(0.0), atol=1e-12)
    # p(t) matches the formula written out here.
    t = 1.7
    w = c.omega * np.array(c.harmonics)
    expect = np.array(c.center) + np.array(c.amplitude) * np.sin(w * t + [c.phase, 0, 0])
    np.testing.assert_allclose(c.position(t), expect, atol=1e-15)


def test_tracking_error_on_default_curve_pinocchio(setup, pr2_chain):
    _, trace, pin = setup
    assert trace.unsolved == 0
    # Tip positions by Pinocchio of every state reached, against the target at that time.
    targets = trace.target[1:]
    tips = np.array([pin.tip_pose(th)[:3, 3] for th in trace.theta[:-1]])
    err = np.linalg.norm(tips - targets, axis=1)
    rms, mx = float(np.sqrt(np.mean(err ** 2))), float(err.max())
    assert rms < RMS_BOUND and mx < MAX_BOUND, (rms, mx)
    np.testing.assert_allclose(err, trace.error[1:], atol=1e-9)  # the tracer's own report


def test_no_joint_or_velocity_limit_exceeded(setup, pr2_chain):
    _, trace, _ = setup
    lo, hi, vel = urdf_limits(pr2_chain.names)
    assert np.all(trace.theta >= lo) and np.all(trace.theta <= hi)
    assert np.all(np.abs(trace.qdot) <= vel)
    # The curve exercises the elbow and wrist flex joints.
    span = np.ptp(trace.theta, axis=0)
    assert span[pr2_chain.names.index("l_elbow_flex_joint")] > 0.3
    assert span[pr2_chain.names.index("l_wrist_flex_joint")] > 0.3


def _independent_problem(tracer, theta, t, pin):
    """The documented QP built here from Pinocchio: returns (cost, grad, J, rhs, bounds)."""
    st = tracer.settings
    c = tracer.curve
    p = pin.tip_pose(theta)[:3, 3]
    jac = pin.jacobian(theta, reference="end_effector")[:3]
    rhs = -st.gain * (p - c.position(t)) + c.velocity(t)
    lo, hi, vel = urdf_limits(tracer.chain.names)
    blo = np.maximum(-vel, (lo - theta) / st.dt)
    bhi = np.minimum(vel, (hi - theta) / st.dt)
    n = len(theta)
    mu, kap, w = st.posture_weight, st.posture_gain, st.slack_weight
    v_rest = kap * (tracer.rest - theta)

    def cost(x):
        qd, s = x[:n], x[n:]
        return 0.5 * qd @ qd + 0.5 * mu * (qd - v_rest) @ (qd - v_rest) + 0.5 * w * s @ s

    def grad(x):
        qd, s = x[:n], x[n:]
        return np.r_[qd + mu * (qd - v_rest), w * s]

    return cost, grad, jac, rhs, (blo, bhi), v_rest


@pytest.mark.parametrize("k", [0, 137, 402, 777, 1111])
def test_qp_step_constraints_and_independent_solves(setup, k):
    tracer, trace, pin = setup
    theta = tracer.theta0 if k == 0 else trace.theta[k - 1]
    t = k * tracer.settings.dt
    p, jac_t, _, rhs_t = tracer.task(theta, t)
    sol = tracer.qp.solve(theta, jac_t, rhs_t, tracer.rest)
    assert sol.solved, sol.status
    cost, grad, jac, rhs, (blo, bhi), v_rest = _independent_problem(tracer, theta, t, pin)
    n = len(theta)
    # Constraints hold, checked from the solution: task equality with slack, box.
    np.testing.assert_allclose(jac @ sol.qdot + sol.slack, rhs, atol=1e-5)
    assert np.all(sol.qdot >= blo - 1e-9) and np.all(sol.qdot <= bhi + 1e-9)
    # No bound active here: the KKT system of the equality-constrained problem.
    assert np.all(sol.qdot > blo + 1e-3) and np.all(sol.qdot < bhi - 1e-3)
    mu, w = tracer.settings.posture_weight, tracer.settings.slack_weight
    H = np.diag(np.r_[np.full(n, 1 + mu), np.full(3, w)])
    A = np.hstack([jac, np.eye(3)])
    kkt = np.block([[H, A.T], [A, np.zeros((3, 3))]])
    x = np.linalg.solve(kkt, np.r_[np.r_[mu * v_rest, np.zeros(3)], rhs])[:n + 3]
    np.testing.assert_allclose(sol.qdot, x[:n], atol=2e-5)
    np.testing.assert_allclose(sol.slack, x[n:], atol=1e-6)
    # SLSQP on the same problem agrees too.
    res = minimize(cost, np.zeros(n + 3), jac=grad, method="SLSQP",
                   constraints=[{"type": "eq", "fun": lambda z: jac @ z[:n] + z[n:] - rhs,
                                 "jac": lambda z: A}],
                   bounds=list(zip(np.r_[blo, [-np.inf] * 3], np.r_[bhi, [np.inf] * 3])),
                   options={"ftol": 1e-14, "maxiter": 500})
    assert res.success, res.message
    np.testing.assert_allclose(sol.qdot, res.x[:n], atol=5e-5)


def test_qp_with_active_limit_matches_slsqp(setup, pr2_chain):
    """Elbow flex 1 mrad below its upper limit (0) and a task velocity of 2 m/s more than the
    arm can do: bounds are active, the slack takes up the rest."""
    tracer, _, pin = setup
    theta = tracer.theta0.copy()
    e = pr2_chain.names.index("l_elbow_flex_joint")
    theta[e] = -1e-3
    t = 0.0
    cost, grad, jac, rhs, (blo, bhi), v_rest = _independent_problem(tracer, theta, t, pin)
    # Push hard along the direction the elbow would take towards its limit.
    rhs = rhs + 2.0 * jac[:, e] / np.linalg.norm(jac[:, e])
    sol = tracer.qp.solve(theta, jac, rhs, tracer.rest)
    assert sol.solved, sol.status
    n = len(theta)
    assert np.all(sol.qdot >= blo - 1e-9) and np.all(sol.qdot <= bhi + 1e-9)
    active = (np.abs(sol.qdot - blo) < 1e-4) | (np.abs(sol.qdot - bhi) < 1e-4)
    assert active.any()
    assert np.linalg.norm(sol.slack) > 0.1
    np.testing.assert_allclose(jac @ sol.qdot + sol.slack, rhs, atol=1e-5)
    # Eliminating s = rhs - J qdot turns the QP into a bounded linear least-squares problem:
    # 1/2 |[I; sqrt(mu) I; sqrt(w) J] qdot - [0; sqrt(mu) v_rest; sqrt(w) rhs]|^2 (BVLS).
    st = tracer.settings
    mu, w = st.posture_weight, st.slack_weight
    M = np.vstack([np.eye(n), np.sqrt(mu) * np.eye(n), np.sqrt(w) * jac])
    b = np.r_[np.zeros(n), np.sqrt(mu) * v_rest, np.sqrt(w) * rhs]
    res = lsq_linear(M, b, bounds=(blo, bhi), method="bvls", tol=1e-12)
    assert res.success, res.message
    np.testing.assert_allclose(sol.qdot, res.x, atol=2e-4)
    np.testing.assert_allclose(sol.slack, rhs - jac @ res.x, atol=2e-4)
    assert cost(np.r_[sol.qdot, sol.slack]) <= cost(np.r_[res.x, rhs - jac @ res.x]) * (1 + 1e-6)


def test_unreachable_target_stays_feasible(pr2_chain):
    """A target 3 m away: the slack keeps every QP solvable and the limits hold."""
    q0 = TracerConfig().start(pr2_chain)  # the tuned PR2 start configuration
    curve = Lissajous(tuple(tip_position(pr2_chain, q0) + [3.0, 0, 0]), (0.1, 0.1, 0.1),
                      2 * np.pi / 12)
    tracer = Tracer(pr2_chain, curve, q0, QpSettings())
    trace = tracer.run(300)
    lo, hi, vel = urdf_limits(pr2_chain.names)
    assert trace.unsolved == 0
    assert np.all(trace.theta >= lo) and np.all(trace.theta <= hi)
    assert np.all(np.abs(trace.qdot) <= vel)


def test_bad_input_is_refused(pr2_chain):
    with pytest.raises(TracerError, match="harmonics"):
        Lissajous((0, 0, 0), (0.1, 0.1, 0.1), 1.0, (1, 2.5, 3))
    with pytest.raises(TracerError, match="omega"):
        Lissajous((0, 0, 0), (0.1, 0.1, 0.1), 0.0)
    with pytest.raises(TracerError, match="gain"):
        QpSettings(gain=-1.0)
    curve = Lissajous((0, 0, 0), (0.1, 0.1, 0.1), 1.0)
    with pytest.raises(TracerError, match="joint limits"):
        Tracer(pr2_chain, curve, np.full(pr2_chain.n, 5.0))
    with pytest.raises(TracerError, match="7 finite"):
        Tracer(pr2_chain, curve, np.zeros(3))


@pytest.mark.parametrize("name", ("ur5", "kinova"))
def test_default_curve_on_another_arm_is_traced(name):
    """Only the chain given: the start configuration and amplitudes come from the arm's
    workspace, and the tip follows the curve to under a millimetre (tip positions by
    Pinocchio, not by the tracer's kinematics) within every joint limit."""
    from robots import PinArm, arm_case, our_chain

    text, base, tip = arm_case(name)
    chain = our_chain(text, base, tip)
    tracer = TracerConfig().tracer(chain)
    trace = tracer.run(tracer.steps_per_period())
    assert trace.unsolved == 0
    pin = PinArm(text, base, tip, chain.names)
    for k in range(0, len(trace.t), 97):
        p = pin.tip_pose(trace.theta[k])[:3, 3]
        target = tracer.curve.position(trace.t[k] + tracer.settings.dt)
        assert np.linalg.norm(p - target) < 1e-3, (k, np.linalg.norm(p - target))
    lo, hi = chain.lower, chain.upper
    assert np.all(trace.theta >= lo) and np.all(trace.theta <= hi)
    assert max(abs(a) for a in tracer.curve.amplitude) > 0.03  # a real curve, not a point


def test_no_ctrl_c_is_lost_inside_an_osqp_solve(pr2_chain):
    """OSQP catches SIGINT for the length of a solve and only ends that solve early; the
    tracer at 1 kHz spends most of its time solving, so a Ctrl-C could be lost (CI: the tracer
    did not stop within 60 s of SIGINT, its log said "QP not solved ... (interrupted)"). Each
    signal is sent only after the previous one reached the Python handler, so none can merge
    with another: every one must arrive, and no step may be left unsolved by one. (Measured
    before the fix: 1 in 30-100 signals sent while solving was lost.)"""
    import random
    import signal
    import threading
    import time

    random.seed(7)
    tracer = TracerConfig().tracer(pr2_chain)
    theta = tracer.theta0
    _, jac_t, _, rhs_t = tracer.task(theta, 0.0)
    seen = threading.Semaphore(0)
    lost: list[int] = []
    done = threading.Event()
    sent = 1000

    def sender() -> None:
        for k in range(sent):
            signal.pthread_kill(threading.main_thread().ident, signal.SIGINT)
            if not seen.acquire(timeout=10.0):  # a handler runs within ~0.1 ms here
                lost.append(k)
                break
            time.sleep(random.uniform(0.0, 0.001))  # a next Ctrl-C at any point of a solve
        done.set()

    previous = signal.signal(signal.SIGINT, lambda signum, frame: seen.release())
    unsolved: list[str] = []
    try:
        thread = threading.Thread(target=sender)
        thread.start()
        while not done.is_set():
            sol = tracer.qp.solve(theta, jac_t, rhs_t, tracer.rest)
            if not sol.solved:
                unsolved.append(sol.status)
        thread.join()
    finally:
        signal.signal(signal.SIGINT, previous)
    assert not lost, f"SIGINT number {lost[0]} of {sent} never reached the handler"
    assert not unsolved, unsolved
