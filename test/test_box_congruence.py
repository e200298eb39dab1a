"""The congruence box certificate and the unsafe scale s_u (issue 17 §2), proven by Monte Carlo
and an adversary against independent kinematics (test/independent.py, plain numpy from the URDF
text; itself checked against Pinocchio in test_certified).

The cases are test_certified's: every arm (PR2 arm, the generated chain with prismatic and
continuous joints and skew axes, Panda, UR5, Z1, Kinova, xArm7), both references and the row
choices, lambda_0 a low quantile of lambda_min and configurations just outside the region
(lambda_min in (1.02, 3) lambda_0, near the boundary where certificates are tight); then
length_scale != 1 and a repeated lambda_min. A sample violates when lambda_min < lambda_0 in
the box certified by the congruence scale alone (``box_scale_k``); zero violations are asserted,
and a planted wrong certificate shows the same harness finds violations.
"""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from independent import IndependentArm, box_samples
from robots import our_chain, random_configurations
from test_certified import _CARTESIAN_WRIST, MC_CASES, _rng, _violations, arm, case

pytestmark = pytest.mark.slow

MIN_SAMPLES = 100_000
_TALLY = {"samples": 0}


def _signs(res) -> np.ndarray:
    s = -np.sign(res.dlambda)
    s[s == 0] = 1.0
    return s


def _box_points(res, cm, scale: float, rng, count: int = 1) -> np.ndarray:
    """Points of the box scale * w: box_samples' corners, vertices, uniform points, flips."""
    half = scale * cm.weights
    return np.vstack([box_samples(half, cm.n, _signs(res), rng) for _ in range(count)])


@pytest.mark.parametrize("name,ref,rows", MC_CASES)
def test_congruence_box_holds(name, ref, rows):
    """Monte Carlo inside the box certified by the congruence scale alone: 0 violations, and the
    scale is not vacuous (positive, and above today's C / D' scale on most configurations)."""
    cm, lam0, near = case(name, ref, rows)
    rng = _rng("congruence", name, ref, rows)
    total, finite, better = 0, 0, 0
    for q in near:
        res = cm.evaluate(q, exact=False, witness=False)
        s = res.box_scale_k
        assert s >= 0 and not math.isnan(s)
        assert res.box_scale == max(s, res.box_scale_c, res.box_scale_d)
        if not (math.isfinite(s) and s > 0):
            continue
        finite += 1
        better += s > max(res.box_scale_c, res.box_scale_d)
        d = _box_points(res, cm, s, rng, count=2)
        bad, lam = _violations(name, ref, rows, q, d, lam0)
        assert bad == 0, f"min {lam.min():.6g} < lambda_0 {lam0:.6g} at scale {s:.4g}"
        total += len(d)
    assert finite >= len(near) - 1 and better >= finite // 2
    _TALLY["samples"] += total


@pytest.mark.parametrize("name,ref", [("pr2", "spatial"), ("pr2", "end_effector"),
                                      ("generated", "end_effector"), ("ur5", "spatial"),
                                      ("kinova", "end_effector")])
def test_adversary_finds_nothing_inside_the_congruence_box(name, ref):
    """L-BFGS-B multi-start (first-order corner, random vertices) on the independent
    lambda_min inside the certified box: nothing below lambda_0."""
    from scipy.optimize import minimize

    cm, lam0, near = case(name, ref, "full")
    chain, ia = arm(name)
    n, E = chain.n, cm.size
    rng = _rng("adversary", name, ref)
    h = 1e-7
    eye = np.eye(E) * h
    for q in near[:3]:
        res = cm.evaluate(q, exact=False, witness=False)
        half = res.box_scale_k * cm.weights
        if not (math.isfinite(res.box_scale_k) and res.box_scale_k > 0):
            continue

        def fun(u, q=q, half=half):
            pts = np.vstack([u, u + eye, u - eye]) * half
            v = ia.lambda_min(q + pts[:, :n], pts[:, n:], ref)
            return v[0], (v[1:E + 1] - v[E + 1:]) / (2 * h)

        starts = np.vstack([_signs(res), rng.choice([-1.0, 1.0], (2, E))])
        for u0 in starts:
            out = minimize(fun, u0, jac=True, method="L-BFGS-B", bounds=[(-1, 1)] * E,
                           options={"maxiter": 40})
            u = np.clip(out.x, -1.0, 1.0) * half
            got = ia.lambda_min(q + u[None, :n], u[None, n:], ref)[0]
            assert got >= lam0, f"adversary reached {got:.6g} < {lam0:.6g}"


def test_planted_wrong_box_is_caught():
    """The same harness finds violations when the box is scaled far beyond the certificate
    (the unsafe scale s_u of each configuration): the Monte Carlo above can fail."""
    cm, lam0, near = case("pr2", "spatial", "full")
    rng = _rng("planted-box")
    caught = 0
    for q in near:
        res = cm.evaluate(q, exact=False, witness=False)
        s_u, wit = cm.unsafe_scale(q, factor=64.0)
        if wit is None:
            continue
        caught += _violations("pr2", "spatial", "full", q,
                              _box_points(res, cm, 1.5 * s_u, rng), lam0)[0]
    assert caught > 0


def test_unsafe_scale_witnesses_recheck_independently():
    """s_u's witness lies in the box s_u * w and is inside the region by the independent
    lambda_min; s_u is never below the published certified scale."""
    checked = 0
    for name, ref in (("pr2", "spatial"), ("generated", "end_effector"), ("ur5", "spatial")):
        cm, lam0, near = case(name, ref, "full")
        for q in near:
            res = cm.evaluate(q, exact=False, witness=False)
            s_u, wit = cm.unsafe_scale(q, factor=64.0)
            if wit is None:
                assert math.isinf(s_u)
                continue
            d = np.concatenate([wit.joints, wit.virtual_joints])
            assert np.all(np.abs(d) <= s_u * cm.weights * (1 + 1e-12) + 1e-15)
            assert wit.scale == s_u and (wit.inside == (s_u <= 1.0))
            got = _violations(name, ref, "full", q, d[None], lam0)[1][0]
            assert got < lam0, (name, ref, got, lam0)
            assert s_u >= res.box_scale, (s_u, res.box_scale)
            checked += 1
    assert checked >= 10


def _lam_scaled(ia, ref, q, d, scale):
    n = ia.n
    J = ia.jacobian(np.broadcast_to(q, (len(d), n)) + d[:, :n], d[:, n:], ref).copy()
    J[:, :3, :] /= scale
    return np.linalg.eigvalsh(J @ np.swapaxes(J, 1, 2))[:, 0]


@pytest.mark.parametrize("name,ref,scale", [("pr2", "spatial", 0.4),
                                            ("generated", "end_effector", 2.5),
                                            ("generated", "spatial", 0.4)])
def test_published_congruence_scale_holds_with_a_length_scale(name, ref, scale):
    """length_scale L: MarginModel's published certified_scale (now the max with the congruence
    scale) holds against the independent lambda_min of J with its linear rows over L."""
    from singularity_monitor.core.certified import Uncertainty
    from singularity_monitor.core.margins import MarginModel, MarginSettings

    chain, ia = arm(name)
    rng = _rng("scaled-box", name, ref, scale)
    qs = random_configurations(chain, rng, 600)
    lam = MarginModel(chain, MarginSettings(lambda_0=0.0, reference=ref, locations=(),
                                            length_scale=scale)).evaluate_batch(qs).lambda_min
    lam0 = float(np.quantile(lam, 0.3))
    unc = Uncertainty(joint=0.004, translation=0.004, rotation=0.004)
    model = MarginModel(chain, MarginSettings(lambda_0=lam0, reference=ref, length_scale=scale,
                                              uncertainty=unc))
    cm = model.certifier
    near = qs[(lam > 1.02 * lam0) & (lam < 3.0 * lam0)][:5]
    assert len(near) >= 3
    total = 0
    for q in near:
        m = model.evaluate(q)
        res = cm.evaluate(q, exact=False, witness=False)
        s = float(m["certified_scale"])
        assert s == res.box_scale
        if not (math.isfinite(s) and s > 0):
            continue
        d = _box_points(res, cm, s, rng, count=4)
        got = _lam_scaled(ia, ref, q, d, scale)
        assert (got < lam0).sum() == 0, f"min {got.min():.6g} < {lam0:.6g}"
        total += len(d)
    assert total > 5000
    _TALLY["samples"] += total


@pytest.mark.parametrize("ref", ["spatial", "end_effector"])
def test_congruence_box_at_a_repeated_lambda_min(ref):
    """Three prismatic joints and a spherical wrist at q = 0: J J^T = I, lambda_min has
    multiplicity 6 (length_scale 1). The congruence certificate needs no eigenvector
    derivative; its box holds there and at nearby (nearly repeated) configurations."""
    from singularity_monitor.core.certified import CertifiedModel, Uncertainty
    from singularity_monitor.core.margins import MarginModel, MarginSettings
    from singularity_monitor.core.urdf import load_urdf

    chain = load_urdf(_CARTESIAN_WRIST).chain("b", "tip")
    ia = IndependentArm(_CARTESIAN_WRIST, "b", "tip", chain.locations)
    lam0 = 0.3
    unc = Uncertainty(joint=0.01, translation=0.01, rotation=0.01)
    cm = CertifiedModel(MarginModel(chain, MarginSettings(lambda_0=lam0, reference=ref)), unc)
    rng = _rng("repeated-box", ref)
    total = 0
    for q in np.vstack([np.zeros(6), rng.normal(0.0, 1e-6, (3, 6))]):
        res = cm.evaluate(q, exact=False, witness=False)
        s = res.box_scale_k
        assert math.isfinite(s) and s > 0.1
        d = _box_points(res, cm, s, rng, count=8)
        got = ia.lambda_min(q + d[:, :6], d[:, 6:], ref)
        assert (got < lam0).sum() == 0, f"min {got.min():.6g} < {lam0}"
        total += len(d)
    _TALLY["samples"] += total


def test_monte_carlo_sample_count():
    """The proofs above drew at least 10^5 independent samples (run after them)."""
    if _TALLY["samples"] == 0:
        pytest.skip("run with the Monte-Carlo tests of this file")
    assert _TALLY["samples"] >= MIN_SAMPLES, _TALLY


def test_box_status_rule_on_unseen_arms():
    """The monitor's ``uncertainty box`` status (live/diagnostics.box_status, the rule the
    monitor publishes) at 5 mrad per joint and rotation, 2 mm per translation on UR10, TIAGo
    and Baxter: OK wherever independent sampling of the box finds it safe with the issue's
    margin (min lambda_min >= 1.66 lambda_0 over 2000 samples) and the box is certified; and
    certified there on most such configurations (before issue 17 it never was)."""
    from paths import erd_robots

    from singularity_monitor.core.certified import Uncertainty
    from singularity_monitor.core.margins import MarginModel, MarginSettings
    from singularity_monitor.live import diagnostics

    arms = (("ur_description/urdf/ur10_robot.urdf", "base_link", "tool0"),
            ("tiago_description/robots/tiago_no_hand.urdf", "torso_fixed_link",
             "arm_tool_link"),
            ("baxter_description/urdf/baxter.urdf", "torso", "left_gripper"))
    unc = Uncertainty(joint=0.005, translation=0.002, rotation=0.005)
    for urdf, base, tip in arms:
        text = (erd_robots() / urdf).read_text(encoding="utf-8")
        chain = our_chain(text, base, tip)
        ia = IndependentArm(text, base, tip, chain.locations)
        model = MarginModel(chain, MarginSettings(lambda_0=0.01, uncertainty=unc))
        cm = model.certifier
        rng = _rng("status", urdf)
        qs = random_configurations(chain, rng, 400)
        safe = certified = 0
        for q in qs[ia.lambda_min(qs) > 0.05][:30]:
            res = cm.evaluate(q, exact=False, witness=False)
            d = np.vstack([box_samples(cm.weights, cm.n, _signs(res), rng) for _ in range(2)])
            if ia.lambda_min(q + d[:, :chain.n], d[:, chain.n:]).min() < 0.0166:
                continue
            safe += 1
            m = model.evaluate(q)
            scale = float(m["certified_scale"])
            st = diagnostics.box_status("m", "hw", model, latest=scale, window_min=scale,
                                        worst=int(m["box_outcome"]), ticks=1, slow=None, now=0.0)
            if scale >= 1.0:
                certified += 1
                assert st.level == diagnostics.OK, st
        assert safe >= 5 and certified >= 0.6 * safe, (urdf, safe, certified)



def test_box_status_levels_from_both_ends():
    """The level rule with a real model and real slow results: a witness of the stated box
    (s_u <= 1) is ERROR; a witness only in the box scaled by 1 < s_u <= 2 is WARN (before
    issue 17 every witness was ERROR and every uncertified box WARN); a search that found
    nothing within 2x is OK with 'not certified' in the message and outcome not_certified;
    no search answered yet is WARN; certified is OK."""
    from singularity_monitor.core.certified import Uncertainty
    from singularity_monitor.core.margins import MarginModel, MarginSettings
    from singularity_monitor.live import diagnostics
    from singularity_monitor.live.slow_margins import SlowResult

    chain, ia = arm("pr2")
    rng = _rng("levels")
    qs = random_configurations(chain, rng, 300)
    lam = ia.lambda_min(qs)
    q = qs[(lam > 0.012) & (lam < 0.03)][0]
    model = MarginModel(chain, MarginSettings(lambda_0=0.01, uncertainty=Uncertainty(
        joint=0.002, translation=0.001, rotation=0.002)))
    cm = model.certifier
    res = cm.evaluate(q, exact=False, witness=False)
    s_c = res.box_scale
    s_u, wit = cm.unsafe_scale(q, factor=64.0)
    assert wit is not None and s_u > 1.0 and s_c < s_u

    def status(witness, slow=True, scale=s_c, worst=1):
        sl = SlowResult(model, q, 1.0, None, witness, None, 1.0) if slow else None
        return diagnostics.box_status("m", "hw", model, latest=scale, window_min=scale, worst=worst,
                                      ticks=1, slow=sl, now=2.0)

    inside = replace(wit, scale=0.9)
    near = replace(wit, scale=1.5)
    st = status(inside)
    assert st.level == diagnostics.ERROR and st.as_dict()["outcome"] == "unsafe"
    st = status(near)
    assert st.level == diagnostics.WARN and "unsafe at 1.5" in st.message
    assert float(st.as_dict()["unsafe_scale"]) == 1.5
    st = status(None)
    assert st.level == diagnostics.OK and "not certified" in st.message
    assert st.as_dict()["outcome"] == "not_certified"
    assert status(None, slow=False).level == diagnostics.WARN
    assert status(None, scale=1.2, worst=0).level == diagnostics.OK
