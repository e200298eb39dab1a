"""lambda_min (eq. 5), lambda'_j (eq. 11) and the margins of Theorem 1 (eq. 9) and Theorem 2
(eq. 14) against finite differences of lambda_min computed from Pinocchio's Jacobian with
numpy.linalg.eigvalsh (virtual joints: a URDF with the uncertainty chain written in)."""
from __future__ import annotations

import functools
import math

import numpy as np
import pytest
from robots import (
    ROW_INDICES,
    SO101,
    PinArm,
    arm_case,
    our_chain,
    pin_lambda_min,
    random_configurations,
    serial_urdf,
)
from robots import fd_joint_lambda as fd_joint
from robots import fd_virtual_lambda as fd_virtual

from singularity_monitor.core.margins import MarginModel, MarginSettings

ARMS = ("pr2", "generated", "panda", "ur5", "kinova")


@functools.cache
def setup(name: str):
    text, base, tip = arm_case(name)
    chain = our_chain(text, base, tip)
    return chain, PinArm(text, base, tip, chain.names)


def expected_margin(lam: float, lam0: float, dlam: np.ndarray) -> np.ndarray:
    """eq. 9 / 14 from the FD derivative: 0 inside D, |(lam0 - lam) / dlam|, inf when dlam = 0."""
    with np.errstate(divide="ignore"):
        m = np.abs((lam0 - lam) / dlam)
    return np.zeros_like(dlam) if lam < lam0 else m


def check_margins(got: np.ndarray, lam: float, lam0: float, fd: np.ndarray) -> None:
    """got == |(lam0 - lam) / fd| where |fd| is clear of FD noise; and the rate implied by the
    margin, |lam - lam0| / margin (0 where unbounded), equals |fd| to FD accuracy everywhere."""
    expected = expected_margin(lam, lam0, fd)
    clear = np.abs(fd) > 1e-3
    np.testing.assert_allclose(got[clear], expected[clear], rtol=1e-5)
    with np.errstate(divide="ignore"):
        rate = np.where(np.isinf(got), 0.0, abs(lam - lam0) / got)
    np.testing.assert_allclose(rate, np.abs(fd), atol=1e-6 * max(1.0, lam))


#: every reference x rows pair the model accepts (spatial translation rows are refused)
COMBOS = [(ref, rows) for ref in ("spatial", "end_effector")
          for rows in ("full", "translation", "rotation")
          if not (ref == "spatial" and rows == "translation")]


@pytest.mark.parametrize("name", ARMS)
@pytest.mark.parametrize("ref, rows", COMBOS)
def test_dlambda_and_margins_match_finite_differences(name, ref, rows):
    chain, pa = setup(name)
    r = ROW_INDICES[rows]
    for q in random_configurations(chain, np.random.default_rng(11), 2):
        lam_pin = pin_lambda_min(pa, q, ref, r)
        lam0 = 0.5 * lam_pin  # outside D: margins are finite distances
        model = MarginModel(chain, MarginSettings(lambda_0=lam0, reference=ref, rows=rows))
        res = model.evaluate(q)
        assert not res.repeated
        assert res.lambda_min == pytest.approx(lam_pin, rel=1e-9, abs=1e-13)
        assert model.lambda_min(q) == pytest.approx(lam_pin, rel=1e-9, abs=1e-13)
        fd = fd_joint(pa, q, ref, rows)
        np.testing.assert_allclose(res.joint_dlambda, fd, atol=1e-6 * max(1.0, lam_pin))
        check_margins(res.joint_margin, res.lambda_min, lam0, fd)
        vfd = fd_virtual(name, chain, q, ref, rows)
        np.testing.assert_allclose(res.virtual_dlambda, vfd, atol=1e-6 * max(1.0, lam_pin))
        check_margins(res.virtual_margin, res.lambda_min, lam0, vfd)


def test_inside_the_region_every_margin_is_zero():
    chain, pa = setup("pr2")
    q = random_configurations(chain, np.random.default_rng(3), 1)[0]
    lam = pin_lambda_min(pa, q, "spatial", ROW_INDICES["full"])
    res = MarginModel(chain, MarginSettings(lambda_0=2 * lam)).evaluate(q)
    assert res.singular
    assert np.all(res.joint_margin == 0.0) and np.all(res.virtual_margin == 0.0)


def test_last_joint_and_tool_location_are_unbounded_in_the_spatial_reference():
    chain, _ = setup("pr2")
    q = random_configurations(chain, np.random.default_rng(5), 1)[0]
    res = MarginModel(chain, MarginSettings(lambda_0=1e-6)).evaluate(q)
    assert res.joint_dlambda[-1] == 0.0 and math.isinf(res.joint_margin[-1])
    last = [k for k, (after, _) in enumerate(res.virtual_names) if after == chain.names[-1]]
    assert len(last) == 6
    assert np.all(res.virtual_dlambda[last] == 0.0) and np.all(np.isinf(res.virtual_margin[last]))
    assert not res.virtual_affects[last].any() and res.virtual_affects[:last[0]].all()
    assert any("tool frame" in note for note in res.notes)
    d = res.to_dict()
    assert d["joints"][-1]["margin"] is None
    assert all(v["margin"] is None and v["affects_jacobian"] is False
               for v in d["virtual_joints"] if v["after"] == chain.names[-1])
    # In the end-effector reference the tool-frame error moves the tip: it does count; the
    # base translations are the ones that cannot change J_ee (they move the whole arm rigidly)
    res_ee = MarginModel(chain, MarginSettings(lambda_0=1e-6, reference="end_effector")).evaluate(q)
    base_t = [k for k, (after, axis) in enumerate(res_ee.virtual_names)
              if after == "base" and axis.startswith("t")]
    assert len(base_t) == 3
    assert not res_ee.virtual_affects[base_t].any()
    assert np.delete(res_ee.virtual_affects, base_t).all()
    assert np.abs(res_ee.virtual_dlambda[last]).max() > 1e-6


@pytest.mark.parametrize("ref, rows", COMBOS)
def test_affects_jacobian_is_the_certified_models_rule_and_sound(ref, rows):
    """affects_jacobian (joints and virtual joints) is the certified model's one rule,
    ``not cannot_change`` (K_e = 0), and it is sound: wherever it is False, moving that element
    alone leaves J (the selected rows) unchanged - checked with an independent URDF walk
    with the uncertainty chains written in. Review: the flag covered only the spatial tool
    frame; base translations with end_effector and translations with rows = rotation were
    flagged as changing J. (The converse need not hold: K_e is a bound, e.g. a translation
    along the next joint's own axis moves nothing but has K_e > 0.)"""
    from independent import IndependentArm

    chain, _ = setup("pr2")
    text, base, tip = arm_case("pr2")
    ia = IndependentArm(text, base, tip, chain.locations)
    model = MarginModel(chain, MarginSettings(lambda_0=1e-6, reference=ref, rows=rows))
    flags = np.array([e.affects_jacobian for e in model.elements])
    np.testing.assert_array_equal(flags, ~model.certifier.cannot_change)
    keys = [e.key for e in model.elements]
    expect_fixed = {("spatial", "full"): [chain.names[-1]] + [f"{chain.names[-1]}/{a}" for a in
                                                             ("tx", "ty", "tz", "rx", "ry", "rz")],
                    ("end_effector", "full"): ["base/tx", "base/ty", "base/tz"]}
    if (ref, rows) in expect_fixed:
        assert sorted(k for k, f in zip(keys, flags) if not f) == sorted(expect_fixed[ref, rows])
    if rows == "rotation":  # no translation can change the rotation rows
        assert not any(f for e, f in zip(model.elements, flags) if e.is_translation)
    n, E = chain.n, len(model.elements)
    r = ROW_INDICES[rows]
    for q in random_configurations(chain, np.random.default_rng(17), 2):
        J0 = ia.jacobian(q[None], None, ref)[0][r]
        for e in np.flatnonzero(~flags):
            for step in (0.3, -0.7):
                d = np.zeros(E)
                d[e] = step
                J = ia.jacobian((q + d[:n])[None], d[n:][None], ref)[0][r]
                assert np.abs(J - J0).max() < 1e-12, keys[e]
    assert not flags.all()  # every accepted pair has elements that cannot change J


def _one_sided(pa: PinArm, q: np.ndarray, rows: list[int], j: int, h: float) -> tuple[float, float]:
    e = np.zeros(len(q))
    e[j] = h
    lam = pin_lambda_min(pa, q, "spatial", rows)
    right = (pin_lambda_min(pa, q + e, "spatial", rows) - lam) / h
    left = (lam - pin_lambda_min(pa, q - e, "spatial", rows)) / h
    return right, left


def test_repeated_lambda_min_reports_one_sided_derivatives():
    """A spherical wrist with orthogonal axes z, y, x at q = 0: rows=rotation gives J J^T = I,
    lambda_min = 1 three times over. Moving joint 2 tilts the x axis towards z: lambda_min =
    1 - |sin theta_2|, not differentiable; the right derivative is reported."""
    text = serial_urdf([("revolute", "0 0 0.1", "0 0 0", "0 0 1"),
                        ("revolute", "0 0 0.1", "0 0 0", "0 1 0"),
                        ("revolute", "0.1 0 0", "0 0 0", "1 0 0")], name="wrist")
    chain = our_chain(text, "b", "tip")
    pa = PinArm(text, "b", "tip", chain.names)
    q = np.zeros(3)
    lam0 = 0.25
    res = MarginModel(chain, MarginSettings(lambda_0=lam0, rows="rotation")).evaluate(q)
    assert res.repeated
    assert res.lambda_min == pytest.approx(1.0, abs=1e-12)
    rows = ROW_INDICES["rotation"]
    h = 1e-7
    for j in range(3):
        right, left = _one_sided(pa, q, rows, j, h)
        assert res.joint_dlambda[j] == pytest.approx(right, abs=1e-5), j
        rate = max(-right, left)
        if rate > 1e-4:
            assert res.joint_margin[j] == pytest.approx((res.lambda_min - lam0) / rate, rel=1e-5)
        else:
            assert math.isinf(res.joint_margin[j])
    assert res.joint_dlambda[1] == pytest.approx(-1.0, abs=1e-5)  # the non-smooth one


def test_rank_deficient_double_zero_is_repeated_and_zero():
    """Four joints, rows=full: J J^T has a double zero eigenvalue everywhere."""
    text = serial_urdf([("revolute", "0 0 0.1", "0 0 0", "0 0 1"),
                        ("revolute", "0 0 0.2", "0 0 0", "0 1 0"),
                        ("revolute", "0.3 0 0", "0 0 0", "0 1 0"),
                        ("revolute", "0.2 0 0", "0 0 0", "1 0 0")], name="four")
    chain = our_chain(text, "b", "tip")
    q = np.array([0.3, -0.4, 0.9, 0.2])
    res = MarginModel(chain, MarginSettings()).evaluate(q)
    assert res.repeated and res.singular
    assert abs(res.lambda_min) < 1e-12
    np.testing.assert_allclose(res.joint_dlambda, 0.0, atol=1e-10)
    assert np.all(res.joint_margin == 0.0)
    assert any("4 moving joints" in note for note in res.notes)


def test_five_joint_arm_full_rows_is_always_singular_translation_works():
    text, base, tip = SO101.text(), SO101.base, SO101.tip
    chain = our_chain(text, base, tip)
    assert chain.n == 5
    pa = PinArm(text, base, tip, chain.names)
    qs = random_configurations(chain, np.random.default_rng(2), 3)
    full = MarginModel(chain, MarginSettings(rows="full"))
    assert any("5 moving joints" in n and "translation" in n for n in full.notes)
    trans = MarginModel(chain, MarginSettings(lambda_0=1e-6, rows="translation",
                                              reference="end_effector"))
    assert not any("rank-deficient" in n for n in trans.notes)
    for q in qs:
        res = full.evaluate(q)
        assert res.singular and abs(res.lambda_min) < 1e-12
        rt = trans.evaluate(q)
        lam = pin_lambda_min(pa, q, "end_effector", ROW_INDICES["translation"])
        assert lam > 1e-6 and rt.lambda_min == pytest.approx(lam, rel=1e-9)
        np.testing.assert_allclose(rt.joint_dlambda,
                                   fd_joint(pa, q, "end_effector", "translation"), atol=1e-7)


def test_batch_equals_single_evaluations():
    chain, _ = setup("pr2")
    model = MarginModel(chain, MarginSettings())
    qs = random_configurations(chain, np.random.default_rng(9), 20)
    batch = model.evaluate_batch(qs)
    for k, q in enumerate(qs):
        one = model.evaluate(q)
        assert batch.lambda_min[k] == one.lambda_min
        np.testing.assert_array_equal(batch.joint_dlambda[k], one.joint_dlambda)
        np.testing.assert_array_equal(batch.joint_margin[k], one.joint_margin)
        np.testing.assert_array_equal(batch.virtual_dlambda[k], one.virtual_dlambda)
        np.testing.assert_array_equal(batch.virtual_margin[k], one.virtual_margin)


def test_selected_locations_only():
    chain, _ = setup("pr2")
    model = MarginModel(chain, MarginSettings(locations=("base", chain.names[2])))
    res = model.evaluate(np.zeros(chain.n) + 0.3)
    assert [a for a, _ in res.virtual_names] == ["base"] * 6 + [chain.names[2]] * 6
    full = MarginModel(chain, MarginSettings()).evaluate(np.zeros(chain.n) + 0.3)
    np.testing.assert_array_equal(res.virtual_dlambda, full.virtual_dlambda[np.r_[0:6, 18:24]])


@pytest.mark.parametrize("bad, match", [
    (np.zeros(6), "expected 7 joint positions"),
    (np.array([0, 0, np.nan, 0, 0, 0, 0.0]), "NaN"),
])
def test_bad_positions_raise_one_clear_error(bad, match):
    chain, _ = setup("pr2")
    model = MarginModel(chain, MarginSettings())
    with pytest.raises(ValueError, match=match):
        model.evaluate(bad)
    with pytest.raises(ValueError, match=match):
        model.lambda_min(bad)


def test_bad_settings_raise_value_error():
    chain, _ = setup("pr2")
    for kwargs in ({"lambda_0": -1.0}, {"lambda_0": math.nan}, {"reference": "body"},
                   {"rows": "xyz"}):
        with pytest.raises(ValueError):
            MarginSettings(**kwargs)
    with pytest.raises(ValueError, match="unknown location"):
        MarginModel(chain, MarginSettings(locations=("nope",)))


@pytest.mark.parametrize("ref", ("spatial", "end_effector"))
def test_virtual_dlambda_matches_fd_on_the_augmented_chain(ref):
    """Same check through the package's own augmented chain (eq. 16): a MarginModel on it,
    lambda_min (checked against Pinocchio above) differenced in each virtual joint."""
    chain, _ = setup("generated")
    q = random_configurations(chain, np.random.default_rng(17), 1)[0]
    res = MarginModel(chain, MarginSettings(reference=ref)).evaluate(q)
    fd = []
    for location in chain.locations:
        index = chain.location_index(location)
        aug = MarginModel(chain.with_uncertainty_chain(location), MarginSettings(reference=ref))
        q_aug = np.concatenate([q[:index], np.zeros(6), q[index:]])
        for k in range(6):
            e = np.zeros(aug.n)
            e[index + k] = 1e-6
            fd.append((aug.lambda_min(q_aug + e) - aug.lambda_min(q_aug - e)) / 2e-6)
    np.testing.assert_allclose(res.virtual_dlambda, fd, atol=1e-6)


def test_margin_model_on_an_augmented_chain_keeps_real_locations():
    """At alpha = 0 the augmented chain is the chain: its margins (locations = the real joints,
    at their column positions) equal the plain chain's."""
    chain, _ = setup("pr2")
    q = random_configurations(chain, np.random.default_rng(23), 1)[0]
    plain = MarginModel(chain, MarginSettings()).evaluate(q)
    for location in ("base", chain.names[2]):
        index = chain.location_index(location)
        aug_chain = chain.with_uncertainty_chain(location)
        assert aug_chain.locations == chain.locations
        model = MarginModel(aug_chain, MarginSettings())
        res = model.evaluate(np.concatenate([q[:index], np.zeros(6), q[index:]]))
        assert res.joint_names == plain.joint_names
        np.testing.assert_allclose(res.lambda_min, plain.lambda_min, rtol=1e-12)
        np.testing.assert_allclose(res.joint_dlambda, plain.joint_dlambda, atol=1e-12)
        np.testing.assert_allclose(res.virtual_dlambda, plain.virtual_dlambda, atol=1e-12)


def test_spatial_translation_rows_are_refused_with_the_way_out():
    """The spatial J's linear rows are the velocity of the point at the base origin: on the
    SO-101 their singular calls disagree with the tool point's in 23 % of configurations."""
    from singularity_monitor.errors import ModelError

    with pytest.raises(ModelError, match="reference=end_effector"):
        MarginSettings(rows="translation", reference="spatial")


def _scaled_lambda(pa, q, ref, scale, columns=None):
    jac = pa.jacobian(q, ref)
    if columns is not None:
        jac = jac[:, columns]
    jac = jac.copy()
    jac[:3] /= scale
    return float(np.linalg.eigvalsh(jac @ jac.T)[0])


@pytest.mark.parametrize("name", ("pr2", "generated"))
@pytest.mark.parametrize("ref", ("spatial", "end_effector"))
def test_length_scale_divides_the_linear_rows(name, ref):
    """length_scale L: lambda_min of J with its linear rows divided by L (Pinocchio's J), its
    derivatives in joint units (prismatic joints: per metre) and per metre for geometry
    translations, by central differences of that independent lambda_min."""
    from robots import virtual_pin

    chain, pa = setup(name)
    scale, h = 0.37, 1e-6
    loc = chain.names[2]
    model = MarginModel(chain, MarginSettings(lambda_0=1e-4, reference=ref, length_scale=scale,
                                              locations=(loc,)))
    for q in random_configurations(chain, np.random.default_rng(4), 2):
        res = model.evaluate(q)
        lam = _scaled_lambda(pa, q, ref, scale)
        assert res.lambda_min == pytest.approx(lam, rel=1e-9)
        fd = np.array([(_scaled_lambda(pa, q + h * e, ref, scale)
                        - _scaled_lambda(pa, q - h * e, ref, scale)) / (2 * h)
                       for e in np.eye(chain.n)])
        np.testing.assert_allclose(res.joint_dlambda, fd, atol=1e-6 * max(1.0, lam))
        vp = virtual_pin(name, loc)
        i = chain.location_index(loc)
        real = [c for c in range(chain.n + 6) if not i <= c < i + 6]
        x0 = np.concatenate([q[:i], np.zeros(6), q[i:]])
        vfd = [(_scaled_lambda(vp, x0 + h * e, ref, scale, real)
                - _scaled_lambda(vp, x0 - h * e, ref, scale, real)) / (2 * h)
               for e in np.eye(chain.n + 6)[i:i + 6]]
        np.testing.assert_allclose(res.virtual_dlambda, vfd, atol=1e-6 * max(1.0, lam))
        check_margins(res.virtual_margin, res.lambda_min, 1e-4, np.array(vfd))


def test_length_scale_one_changes_nothing():
    chain, _ = setup("pr2")
    q = random_configurations(chain, np.random.default_rng(6), 1)[0]
    a = MarginModel(chain).evaluate(q)
    b = MarginModel(chain, MarginSettings(length_scale=1.0)).evaluate(q)
    for name in a.values:
        np.testing.assert_array_equal(a[name], b[name])


# the overflowing square is the point of the last case; numpy says so once
@pytest.mark.filterwarnings("ignore:overflow encountered in dot:RuntimeWarning")
def test_non_finite_positions_are_refused_and_huge_finite_ones_are_not(pr2_chain):
    """The per-tick checks are a sum of squares (finite only when every value is): NaN and
    inf are refused with the reason; a huge but finite position (its square overflows) is
    not mistaken for one."""
    from singularity_monitor.core.margins import MarginModel
    from singularity_monitor.errors import ModelError

    model = MarginModel(pr2_chain)
    q = np.array([0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1])
    for bad in (np.nan, np.inf, -np.inf):
        x = q.copy()
        x[2] = bad
        with pytest.raises(ModelError, match="NaN or inf"):
            model.evaluate(x)
        with pytest.raises(ModelError, match="NaN or inf"):
            model.evaluate_batch(np.stack([q, x]))
    x = q.copy()
    x[6] = 2 * np.pi * 2 ** 520  # l_wrist_roll_joint (continuous); x**2 overflows to inf
    assert not np.isfinite(x.dot(x))
    m = model.evaluate(x)
    assert np.isfinite(m.lambda_min)
