"""Certified radii, certified boxes, witnesses and the formulas behind them (derivation.md §2-§4,
issue 9), proven by Monte Carlo against an independent lambda_min.

The independent side is test/independent.py (plain numpy, URDF convention, no twists; itself
checked against Pinocchio below) and Pinocchio (test/robots.py) for the witnesses. Seven arms
(PR2 left arm, the generated chain with prismatic and continuous joints and skew axes, Panda,
UR5, Z1, Kinova, xArm7), both Jacobian references and every row choice. lambda_0 of each case is
a low quantile of lambda_min over random configurations, and the configurations are taken just
outside the region (lambda_min in (1.02, 3) lambda_0), where certificates are tight.

A sample "violates" when lambda_min < lambda_0 there; a certified radius or box with one
violation is wrong, so every test asserts zero (and the planted-certificate test shows that the
same harness finds violations of a wrong certificate).
"""
from __future__ import annotations

import functools
import math
import xml.etree.ElementTree as ET
import zlib
from dataclasses import replace

import numpy as np
import pytest
from independent import IndependentArm, box_samples, segment_samples
from robots import ERD_ARMS, PinArm, arm_case, location_link, our_chain, random_configurations

from singularity_monitor.core.kernels.bounds import (
    bound_c,
    bound_dprime,
    bound_dprime_bisect,
    dprime_holds,
)
from singularity_monitor.core.kernels.common import (
    EXACT_FOUND,
    EXACT_NOT_REACHED,
    EXACT_TOUCH,
    SAFETY,
)
from singularity_monitor.core.kernels.exact_stepping import exact_direction_certified
from singularity_monitor.core.kernels.radii import single_radius, spectrum

pytestmark = pytest.mark.slow

REFS = ("spatial", "end_effector")
ROWS = ("full", "translation", "rotation")
MC_ARMS = ("pr2", "generated") + tuple(a.name for a in ERD_ARMS)
MC_CASES = ([(a, r, "full") for a in MC_ARMS for r in REFS]
            + [("pr2", "end_effector", "translation"), ("pr2", "spatial", "rotation"),
               ("generated", "end_effector", "translation"),
               ("generated", "spatial", "rotation")])
MIN_SAMPLES_PER_CASE = 5000
_TALLY = {"samples": 0, "cases": 0}


def _rng(*key) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(repr(key).encode()))


@functools.cache
def arm(name: str):
    """(chain, IndependentArm with every location written in)."""
    text, base, tip = arm_case(name)
    chain = our_chain(text, base, tip)
    return chain, IndependentArm(text, base, tip, chain.locations)


def _model(chain, lam0: float, ref: str, rows: str, locations=None):
    from singularity_monitor.core.margins import MarginModel, MarginSettings

    return MarginModel(chain, MarginSettings(lambda_0=lam0, reference=ref, rows=rows,
                                             locations=locations))


@functools.cache
def case(name: str, ref: str, rows: str, count: int = 8):
    """(CertifiedModel, lambda_0, configurations just outside the region)."""
    from singularity_monitor.core.certified import CertifiedModel, Uncertainty

    chain, _ = arm(name)
    rng = _rng(name, ref, rows)
    qs = random_configurations(chain, rng, 1500)
    lam = _model(chain, 0.0, ref, rows, ()).evaluate_batch(qs).lambda_min
    lam0 = float(np.quantile(lam, 0.3))
    size = float(np.linalg.norm(chain.tip[:3, 3]))
    unc = Uncertainty(joint=0.004, translation=0.002 * size, rotation=0.004)
    cm = CertifiedModel(_model(chain, lam0, ref, rows), unc)
    near = qs[(lam > 1.02 * lam0) & (lam < 3.0 * lam0)][:count]
    return cm, lam0, near


def _violations(name, ref, rows, q, d, lam0) -> tuple[int, np.ndarray]:
    chain, ia = arm(name)
    n = chain.n
    lam = ia.lambda_min_chunked(q + d[:, :n], d[:, n:], ref, rows)
    return int((lam < lam0).sum()), lam


def _mc_samples(result, cm, rng) -> np.ndarray:
    """Segments within every certified radius + the certified box (scale box_scale)."""
    parts = [segment_samples(result.certified)]
    s = result.box_scale
    if math.isfinite(s) and s > 0 and np.any(cm.weights > 0):
        signs = -np.sign(result.dlambda)
        signs[signs == 0] = 1.0
        parts.append(box_samples(s * cm.weights, cm.n, signs, rng))
    return np.vstack(parts)


# ----------------------------------------------------------------------------------------------
# The independent harness itself


@pytest.mark.parametrize("name", MC_ARMS)
def test_independent_harness_matches_pinocchio(name):
    from robots import ROW_INDICES, pin_lambda_min, virtual_pin

    chain, ia = arm(name)
    rng = _rng("harness", name)
    locs = chain.locations
    for loc in (locs[0], locs[len(locs) // 2], locs[-1]):
        pa = virtual_pin(name, loc)
        idx, li = chain.location_index(loc), locs.index(loc)
        real = [c for c in range(chain.n + 6) if not idx <= c < idx + 6]
        for q in random_configurations(chain, rng, 3):
            alpha = rng.normal(0.0, 0.05, 6)
            v = np.zeros(6 * len(locs))
            v[6 * li:6 * li + 6] = alpha
            x = np.concatenate([q[:idx], alpha, q[idx:]])
            for ref in REFS:
                for rows in ROWS:
                    ours = ia.lambda_min(q[None], v[None], ref, rows)[0]
                    theirs = pin_lambda_min(pa, x, ref, ROW_INDICES[rows], real)
                    assert ours == pytest.approx(theirs, abs=1e-12)


# ----------------------------------------------------------------------------------------------
# Monte Carlo: certified radii and certified boxes hold


@pytest.mark.parametrize("name,ref,rows", MC_CASES)
def test_certified_radii_and_boxes_hold(name, ref, rows):
    cm, lam0, qs = case(name, ref, rows)
    assert len(qs) >= 4, "not enough configurations near the region"
    rng = _rng("mc", name, ref, rows)
    total, boxes, compared = 0, 0, 0
    for q in qs:
        res = cm.evaluate(q, exact=True)
        assert not res.singular and np.all(res.certified >= 0)
        # a certified radius never exceeds the exact margin (docs/derivation.md §1-2): where the
        # exact margin is finite the radius is at most it (an inf radius there is wrong too)
        ex = res.exact.value
        fin = np.isfinite(ex)
        compared += int(fin.sum())
        assert np.all(res.certified[fin] <= ex[fin] + 1e-9), \
            [(cm.names[e], res.certified[e], ex[e]) for e in np.flatnonzero(
                fin & (res.certified > ex + 1e-9))]
        d = _mc_samples(res, cm, rng)
        bad, lam = _violations(name, ref, rows, q, d, lam0)
        assert bad == 0, f"{bad} of {len(d)} samples inside a certificate enter the region " \
                         f"(min lambda {lam.min():.6g} < lambda_0 {lam0:.6g})"
        total += len(d)
        boxes += math.isfinite(res.box_scale) and res.box_scale > 0
        if res.witness is not None:  # every witness re-checked independently
            w = np.concatenate([res.witness.joints, res.witness.virtual_joints])
            assert np.all(np.abs(w) <= cm.weights * (1 + 1e-12))
            assert _violations(name, ref, rows, q, w[None], lam0)[0] == 1
    assert boxes >= 1 and total >= MIN_SAMPLES_PER_CASE and compared >= len(qs)
    _TALLY["samples"] += total
    _TALLY["cases"] += 1


def test_monte_carlo_sample_count():
    """>= 10^5 samples per run (issue 9 §4): the sum over the Monte-Carlo cases above."""
    if _TALLY["cases"] < len(MC_CASES):
        pytest.skip("only part of the Monte-Carlo cases ran")
    assert _TALLY["samples"] >= 100_000, _TALLY


@pytest.mark.parametrize("name", ["pr2", "ur5", "panda"])
def test_planted_wrong_certificate_is_caught(name):
    """The first-order margins (eq. 9, 14) used as radii, and a box scale that keeps every
    error within its own first-order margin (min_e gamma_e / w_e: the misuse docs/derivation.md
    measures entering the region in > 99 % of configurations), are caught by the same
    harness."""
    cm, lam0, qs = case(name, "spatial", "full")
    rng = _rng("plant", name)
    caught_radius = caught_box = 0
    for q in qs:
        res = cm.evaluate(q, exact=False, witness=False)
        fo = np.where(np.isfinite(res.first_order), res.first_order, 0.0)
        active = (cm.weights > 0) & np.isfinite(res.first_order)
        scale = float(np.min(res.first_order[active] / cm.weights[active]))
        radius_only = replace(res, certified=fo, box_scale=math.nan)
        caught_radius += _violations(name, "spatial", "full", q,
                                     _mc_samples(radius_only, cm, rng), lam0)[0]
        box_only = replace(res, certified=np.zeros_like(fo), box_scale=scale)
        caught_box += _violations(name, "spatial", "full", q,
                                  _mc_samples(box_only, cm, rng), lam0)[0]
    assert caught_radius > 0 and caught_box > 0


# ----------------------------------------------------------------------------------------------
# Witnesses


def insert_virtual_chains(urdf_text: str, links: list[str], tip: str) -> tuple[str, str]:
    """Six virtual joints tx..rz after each link (unique names), as robots.insert_virtual_chain
    does for one."""
    root = ET.fromstring(urdf_text)
    new_tip = tip
    for li, link in enumerate(links):
        names = [f"virt{li}_{k}" for k in range(6)]
        vlinks = [f"virt{li}_link_{k}" for k in range(6)]
        for joint in root.findall("joint"):
            if joint.find("parent").get("link") == link:
                joint.find("parent").set("link", vlinks[-1])
        prev = link
        for k, (jtype, axis) in enumerate(
                [("prismatic", "1 0 0"), ("prismatic", "0 1 0"), ("prismatic", "0 0 1"),
                 ("revolute", "1 0 0"), ("revolute", "0 1 0"), ("revolute", "0 0 1")]):
            ET.SubElement(root, "link", name=vlinks[k])
            j = ET.SubElement(root, "joint", name=names[k], type=jtype)
            ET.SubElement(j, "parent", link=prev)
            ET.SubElement(j, "child", link=vlinks[k])
            ET.SubElement(j, "origin", xyz="0 0 0", rpy="0 0 0")
            ET.SubElement(j, "axis", xyz=axis)
            ET.SubElement(j, "limit", lower="-1", upper="1", effort="1", velocity="1")
            prev = vlinks[k]
        if new_tip == link:
            new_tip = vlinks[-1]
    return ET.tostring(root, encoding="unicode"), new_tip


@pytest.mark.parametrize("name,ref", [("pr2", "spatial"), ("generated", "end_effector"),
                                      ("ur5", "end_effector")])
def test_witnesses_recheck_with_pinocchio(name, ref):
    """Batch witness search with a large box: every 'unsafe' witness lies in the box and has
    lambda_min < lambda_0 in Pinocchio (all uncertainty chains written into the URDF)."""
    from robots import ROW_INDICES, pin_lambda_min

    from singularity_monitor.core.certified import CertifiedModel, Uncertainty

    chain, _ = arm(name)
    cm0, lam0, _ = case(name, ref, "full")
    cm = CertifiedModel(cm0.model, Uncertainty(joint=0.01, translation=0.005, rotation=0.01))
    qs = random_configurations(chain, _rng("wit", name), 300)
    qs = qs[cm.model.evaluate_batch(qs).lambda_min > lam0][:120]
    bat = cm.evaluate_batch(qs, keep_witness=True)
    unsafe = np.flatnonzero(bat.outcome == 2)
    assert unsafe.size >= 5
    text, base, tip = arm_case(name)
    links = [location_link(chain, loc) for loc in chain.locations]
    vtext, vtip = insert_virtual_chains(text, links, tip)
    # Pinocchio's column order: real joints and virtual joints in chain order
    names = []
    for loc_i, loc in enumerate(chain.locations):
        if loc == "base":
            names += [f"virt{loc_i}_{k}" for k in range(6)]
    for j in chain.names:
        names.append(j)
        if j in chain.locations:
            names += [f"virt{chain.locations.index(j)}_{k}" for k in range(6)]
    pa = PinArm(vtext, base, vtip, names)
    real = [i for i, nm in enumerate(names) if not nm.startswith("virt")]
    for i in unsafe[:25]:
        d = bat.witness_delta[i]
        assert np.all(np.abs(d) <= cm.weights * (1 + 1e-12))
        x = np.empty(len(names))
        for c, nm in enumerate(names):
            if nm.startswith("virt"):
                li, k = (int(v) for v in nm[4:].split("_"))
                x[c] = d[chain.n + 6 * li + k]
            else:
                j = chain.names.index(nm)
                x[c] = qs[i, j] + d[j]
        lam = pin_lambda_min(pa, x, ref, ROW_INDICES["full"], real)
        assert lam < lam0
        assert lam == pytest.approx(bat.witness_lambda[i], abs=1e-12)


# ----------------------------------------------------------------------------------------------
# The formulas: derivatives against finite differences, second-derivative bounds, constants


def _fd_jacobians(name, ref, rows, q, E, h=1e-6):
    """Central differences of the independent J in every element: (E, rows, n)."""
    chain, ia = arm(name)
    n = chain.n
    d = np.zeros((2 * E, E))
    for e in range(E):
        d[2 * e, e], d[2 * e + 1, e] = h, -h
    from independent import ROWS as IR

    J = ia.jacobian(q + d[:, :n], d[:, n:], ref)[:, IR[rows], :]
    return (J[0::2] - J[1::2]) / (2 * h)


#: every reference x rows pair a MarginModel accepts (spatial translation rows are refused)
ACCEPTED = [(ref, rows) for ref in REFS for rows in ROWS
            if not (ref == "spatial" and rows == "translation")]


@pytest.mark.parametrize("name", ["pr2", "generated", "kinova"])
@pytest.mark.parametrize("ref, rows", ACCEPTED)
def test_element_derivatives_match_finite_differences(name, ref, rows):
    """lambda'_e, ||D_e||_F and b_ke of the kernel (kernels.element_terms module docstring:
    spatial D_e = ad J_dn; end effector D_e = U_e J^ + ad J^_dn by the product rule on
    J_ee = A(p) J) against central differences of the independent Jacobian."""
    from independent import ROWS as IR

    chain, ia = arm(name)
    cm, _, _ = case(name, ref, rows)
    for q in random_configurations(chain, _rng("fd", name, ref, rows), 2):
        eq = cm.element_quantities(q)
        D = _fd_jacobians(name, ref, rows, q, cm.size)
        J = ia.jacobian(q[None], None, ref)[0][IR[rows]]
        X = eq["eigenvectors"][IR[rows]]
        x1 = X[:, 0]
        y = J.T @ x1
        fro = np.linalg.norm(D, axis=(1, 2))
        # an upper bound: never below the true norm, above it by at most the rounding floor
        assert np.all(eq["frobenius"] >= fro * (1 - 1e-6) - 1e-9)
        np.testing.assert_allclose(eq["frobenius"], fro, rtol=1e-6, atol=1e-6)
        dl = 2 * np.einsum("i,eij,j->e", x1, D, y)
        np.testing.assert_allclose(eq["dlambda"], dl, atol=1e-7)
        c = J @ np.einsum("eij,i->ej", D, x1).T + np.einsum("eij,j->ie", D, y)  # (rows, E)
        bk = np.abs(X.T @ c).T
        np.testing.assert_allclose(eq["b"][:, 1:], bk[:, 1:], atol=1e-7)


def _second_fd(ia, q, v0, ref, rows, e, f, n, h=1e-4):
    """d2J/de df at (q, v0) by central differences of the independent Jacobian."""
    from independent import ROWS as IR

    E = len(v0) + n
    pts = []
    for se, sf in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        d = np.zeros(E)
        d[e] += se * h
        d[f] += sf * h
        pts.append(d)
    d = np.array(pts)
    J = ia.jacobian(q + d[:, :n], v0 + d[:, n:], ref)[:, IR[rows], :]
    return (J[0] - J[1] - J[2] + J[3]) / (4 * h * h)


@pytest.mark.parametrize("name", ["pr2", "generated"])
@pytest.mark.parametrize("ref, rows", [c for c in ACCEPTED if c[1] != "rotation"])
def test_second_derivative_bounds(name, ref, rows):
    """docs/derivation.md §3: ||d2J/de2||_F <= N_ee along e's own path (the configuration-specific
    bound the single radii use), ||d2J/de df||_F <= N0_ef at zero geometry error, and
    sum w_e w_f ||d2J/de df||_F <= b0 + s b1 anywhere in the box of scale s."""
    chain, ia = arm(name)
    cm, _, _ = case(name, ref, rows)
    n, E = chain.n, cm.size
    rng = _rng("second", name, ref, rows)
    N0 = cm.constants.N0
    for q in random_configurations(chain, rng, 2):
        eq = cm.element_quantities(q)
        for e in rng.choice(E, 12, replace=False):
            for delta in rng.uniform(-math.pi if cm.units[e] == "rad" else -0.5,
                                     math.pi if cm.units[e] == "rad" else 0.5, 3):
                d = np.zeros(E)
                d[e] = delta
                H = _second_fd(ia, q + d[:n], d[n:], ref, rows, e, e, n)
                assert np.linalg.norm(H) <= eq["n_path"][e] * (1 + 1e-5) + 1e-4
        pairs = [(e, f) for e in rng.choice(E, 10, replace=False) for f in rng.choice(E, 6)]
        for e, f in pairs:
            H = _second_fd(ia, q, np.zeros(E - n), ref, rows, e, f, n)
            assert np.linalg.norm(H) <= N0[e, f] * (1 + 1e-5) + 1e-4, (e, f)
    # the box growth: a point of the box of scale s, with translation errors
    s = 5.0
    limits = _urdf_prismatic_limits(name) if chain.is_prismatic.any() else {}
    b0, b1, _ = cm.constants.box(cm.weights)
    w = cm.weights
    for q in random_configurations(chain, rng, 2):
        d = rng.uniform(-1, 1, E) * s * w
        qq = q + d[:n]
        # the box constants hold within the limits (metres, from the URDF)
        if any(abs(qq[c]) > lim for c, lim in limits.items()):
            continue
        act = np.flatnonzero(w > 0)
        sub = rng.choice(act, 14, replace=False)
        tot = sum(w[e] * w[f] * np.linalg.norm(_second_fd(ia, qq, d[n:], ref, rows, e, f, n))
                  for e in sub for f in sub)
        assert tot <= b0 + s * b1


@pytest.mark.parametrize("name", MC_ARMS)
def test_distance_bounds_hold(name):
    """Lambda0_e >= the distance of a rotation element's axis from the base origin and
    Lambda0_tip_e >= its distance to the tip, over random configurations (docs/derivation.md §3)."""
    chain, ia = arm(name)
    cm, _, _ = case(name, "spatial", "full")
    c = cm.constants
    qs = random_configurations(chain, _rng("dist", name), 200)
    J = ia.jacobian(qs, None, "spatial")
    p = ia._tip
    rot = ~chain.is_prismatic
    # revolute joints: distance of the axis from the origin = ||nu|| (unit omega)
    dist = np.linalg.norm(J[:, :3, :], axis=1)[:, rot]
    assert np.all(dist <= c.lam_base[:chain.n][rot] + 1e-12)
    Jt = ia.jacobian(qs, None, "end_effector")
    dist_tip = np.linalg.norm(Jt[:, :3, :], axis=1)[:, rot]
    assert np.all(dist_tip <= c.lam_tip[:chain.n][rot] + 1e-12)
    assert p.shape == (len(qs), 3)


def test_elements_that_cannot_change_the_jacobian():
    """inf radius where K_e = 0, and moving such an element indeed changes nothing."""
    chain, ia = arm("pr2")
    for ref, rows, expect in (
            ("spatial", "full", ["l_wrist_roll_joint"] + [f"l_wrist_roll_joint/{a}" for a in
                                                          ("tx", "ty", "tz", "rx", "ry", "rz")]),
            ("end_effector", "full", ["base/tx", "base/ty", "base/tz"]),
            ("spatial", "rotation", None)):
        cm, lam0, qs = case("pr2", ref, rows)
        names = [cm.names[e] for e in np.flatnonzero(cm.cannot_change)]
        if expect is None:  # rotation rows: every translation element
            expect = [nm for nm, u in zip(cm.names, cm.units) if u == "m"] + [
                "l_wrist_roll_joint"] + [f"l_wrist_roll_joint/{a}" for a in ("rx", "ry", "rz")]
        assert sorted(names) == sorted(expect)
        res = cm.evaluate(qs[0], exact=True, witness=False)
        assert np.all(np.isinf(res.certified[cm.cannot_change]))
        assert np.all(np.isinf(res.exact.value[cm.cannot_change]))
        assert np.all(res.exact.not_reached[cm.cannot_change])
        d = np.zeros((len(names), cm.size))
        d[np.arange(len(names)), np.flatnonzero(cm.cannot_change)] = 0.3
        lam = ia.lambda_min(qs[0] + d[:, :chain.n], d[:, chain.n:], ref, rows)
        assert np.allclose(lam, res.lambda_min, atol=1e-12)


# ----------------------------------------------------------------------------------------------
# Kernel pieces and value semantics


def test_first_order_outputs_equal_margin_model():
    """The tick kernel's lambda_min and first-order margins are MarginModel.evaluate's, bit for
    bit (one kernel can serve the monitor's tick)."""
    for name in ("pr2", "generated"):
        for ref, rows in ACCEPTED:
            cm, _, _ = case(name, ref, rows)
            chain, _ = arm(name)
            for q in random_configurations(chain, _rng("fo", name, ref, rows), 20):
                a = cm.model.evaluate(q)
                b = cm.evaluate(q, exact=False, witness=False)
                assert np.array_equal(a.eigenvalues, b.eigenvalues)
                assert np.array_equal(np.concatenate([a.joint_margin, a.virtual_margin]),
                                      b.first_order)
                assert np.array_equal(np.concatenate([a.joint_dlambda, a.virtual_dlambda]),
                                      b.dlambda)


def test_bounds_c_and_dprime_are_certified():
    """bound_c solves s a + s^2/2 (b0 + s b1) <= rho from below; bound_dprime never exceeds
    the scale where D' (as docs/derivation.md states it) stops holding, and passes it."""
    rng = np.random.default_rng(3)
    for _ in range(3000):
        r = int(rng.choice([3, 6]))
        lam0 = 10 ** rng.uniform(-4, -1)
        lam = np.sort(lam0 * (1 + 10 ** rng.uniform(-3, 2, r)))
        delta = lam[0] - lam0
        L, a = 10 ** rng.uniform(-4, 0), 10 ** rng.uniform(-2, 1)
        b0, b1 = 10 ** rng.uniform(-2, 2), rng.choice([0.0, 10 ** rng.uniform(-3, 1)])
        bk = 10 ** rng.uniform(-4, 0, r)
        rho = math.sqrt(lam[0]) - math.sqrt(lam0)
        s = bound_c(rho, a, b0, b1)
        assert s * a + 0.5 * s * s * (b0 + s * b1) <= rho * (1 + 1e-12)
        sd = bound_dprime(delta, L, a, b0, b1, bk, lam, lam0, 12)
        assert sd == 0.0 or dprime_holds(sd, delta, L, a, b0, b1, bk, lam, lam0)
        assert sd <= bound_dprime_bisect(delta, L, a, b0, b1, bk, lam, lam0, 60) * (1 + 1e-9)


def test_inside_the_region_and_lambda0_zero():
    from singularity_monitor.core.certified import CertifiedModel, Uncertainty

    chain, _ = arm("pr2")
    cm, lam0, _ = case("pr2", "spatial", "full")
    q = np.array([0.3, 0.4, 0.5, 0.0, 0.2, -0.9, 0.1])  # elbow straight: inside D
    res = cm.evaluate(q)
    assert res.singular and res.outcome == "unsafe"
    assert np.all(res.certified == 0) and res.box_scale == 0
    assert np.all(res.exact.value == 0) and res.witness.lambda_min == res.lambda_min
    assert np.all(res.witness.joints == 0)
    zero = CertifiedModel(_model(chain, 0.0, "spatial", "full"), Uncertainty(joint=0.1))
    r0 = zero.evaluate(q)
    assert np.all(np.isinf(r0.certified)) and math.isinf(r0.box_scale)
    assert r0.outcome == "certified" and np.all(np.isinf(r0.exact.value))


def test_lambda0_zero_is_never_unsafe_on_a_rank_deficient_chain():
    """lambda_0 = 0: the region {lambda_min < 0} is empty, so the kernel's radii and box are
    inf. A four-joint chain with six rows has lambda_min = 0 (independent arm), which rounds
    slightly negative at most configurations; every consumer of the one outcome rule
    (CertifiedModel.evaluate, evaluate_batch, the schema's box_outcome of MarginModel) must
    say "certified" there, never "unsafe" with an inf certificate (review: 165 of 200)."""
    from singularity_monitor.core.certified import OUTCOMES, CertifiedModel, Uncertainty
    from singularity_monitor.core.margins import MarginModel, MarginSettings
    from singularity_monitor.core.urdf import load_urdf

    text = _prismatic_urdf(True)
    chain = load_urdf(text).chain("b", "tip")
    ia = IndependentArm(text, "b", "tip", ())
    qs = random_configurations(chain, _rng("rank-deficient"), 200)
    assert np.all(np.abs(ia.lambda_min(qs, None, "spatial", "full")) < 1e-12)
    unc = Uncertainty(joint=0.01)
    mm = MarginModel(chain, MarginSettings(lambda_0=0.0, uncertainty=unc))
    cm = CertifiedModel(mm, unc)
    bat = cm.evaluate_batch(qs)
    assert (bat.lambda_min < 0).sum() > 20  # the case the rule is about does occur
    assert np.all(np.isinf(bat.box_scale)) and np.all(np.isinf(bat.radius))
    assert np.all(bat.outcome == OUTCOMES.index("certified"))
    assert np.all(np.isnan(bat.witness_lambda))
    schema = mm.evaluate_batch(qs).values["box_outcome"]
    assert np.all(schema == OUTCOMES.index("certified"))
    for q in qs[bat.lambda_min < 0][:10]:
        res = cm.evaluate(q, exact=False)
        assert res.outcome == "certified" and res.witness is None
        assert int(mm.evaluate(q)["box_outcome"]) == OUTCOMES.index("certified")
    # lambda_0 > 0 on the same chain: inside the region everywhere, unsafe by every consumer
    pos = MarginModel(chain, MarginSettings(lambda_0=1e-6, uncertainty=unc))
    assert np.all(CertifiedModel(pos, unc).evaluate_batch(qs[:20]).outcome
                  == OUTCOMES.index("unsafe"))
    assert np.all(pos.evaluate_batch(qs[:20]).values["box_outcome"] == OUTCOMES.index("unsafe"))


def test_empty_box_and_json_shape():
    from singularity_monitor.core.certified import CertifiedModel, Uncertainty

    cm0, _, qs = case("ur5", "end_effector", "full")
    cm = CertifiedModel(cm0.model, Uncertainty())
    res = cm.evaluate(qs[0])
    assert math.isinf(res.box_scale) and res.outcome == "certified" and res.witness is None
    js = res.to_dict()
    assert js["box"]["certified_scale"] is None and js["box"]["outcome"] == "certified"
    assert len(js["elements"]) == cm.size
    row = js["elements"][0]
    assert set(row) >= {"name", "unit", "first_order", "certified", "exact",
                        "exact_not_reached"}
    import json

    json.dumps(js)


def test_batch_equals_single():
    cm, _, qs = case("generated", "end_effector", "full")
    chain, _ = arm("generated")
    more = np.vstack([qs, random_configurations(chain, _rng("batch"), 20)])
    bat = cm.evaluate_batch(more)
    for i, q in enumerate(more):
        res = cm.evaluate(q, exact=False)
        np.testing.assert_array_equal(res.certified, bat.radius[i])
        assert res.box_scale == bat.box_scale[i] or (math.isnan(res.box_scale)
                                                     and math.isnan(bat.box_scale[i]))
        assert res.outcome == ("certified", "not_certified", "unsafe")[bat.outcome[i]]
        assert res.lambda_min == bat.lambda_min[i]


def test_uncertainty_validation():
    from singularity_monitor.core.certified import CertifiedModel, Uncertainty
    from singularity_monitor.errors import ModelError

    for bad in (dict(joint=-1.0), dict(translation=math.nan), dict(rotation="x"),
                dict(translation_range=0.0), dict(joint=(0.1, -0.2)), dict(rotation=math.inf)):
        with pytest.raises(ModelError):
            Uncertainty(**bad)
    cm, _, qs = case("pr2", "spatial", "full")
    per_joint = Uncertainty(joint=(0.01, 0.0, 0.02, 0.0, 0.0, 0.0, 0.03))
    c2 = CertifiedModel(cm.model, per_joint)
    assert list(c2.weights[:7]) == [0.01, 0.0, 0.02, 0.0, 0.0, 0.0, 0.03]
    assert np.all(c2.weights[7:] == 0)
    with pytest.raises(ModelError):
        CertifiedModel(cm.model, Uncertainty(joint=(0.1, 0.2)))
    with pytest.raises(ModelError):
        c2.evaluate(qs[0][:3])


def _prismatic_urdf(limited: bool) -> str:
    lim = 'lower="-0.3" upper="0.5"' if limited else 'lower="-inf" upper="inf"'
    return f"""<robot name="p">
  <link name="b"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/>
  <link name="tip"/>
  <joint name="j1" type="revolute"><parent link="b"/><child link="l1"/>
    <origin xyz="0 0 0.2"/><axis xyz="0 0 1"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0.1 0 0.1" rpy="0.2 0 0"/><axis xyz="1 0 0"/>
    <limit {lim} effort="1" velocity="1"/></joint>
  <joint name="j3" type="revolute"><parent link="l2"/><child link="l3"/>
    <origin xyz="0.3 0 0"/><axis xyz="0 1 0"/>
    <limit lower="-3" upper="3" effort="1" velocity="1"/></joint>
  <joint name="j4" type="continuous"><parent link="l3"/><child link="l4"/>
    <origin xyz="0.2 0.1 0"/><axis xyz="1 0 1"/></joint>
  <joint name="t" type="fixed"><parent link="l4"/><child link="tip"/>
    <origin xyz="0.1 0 0.05"/></joint>
</robot>"""


def test_prismatic_without_limits_has_no_box_certificate():
    """No limit -> no configuration-independent Lambda -> the box gets NaN and a reason; the
    single radii (bounded along the element's own path) still hold."""
    import dataclasses

    from singularity_monitor.core.certified import CertifiedModel, Uncertainty
    from singularity_monitor.core.urdf import load_urdf

    for limited in (False, True):
        # a URDF cannot say "no limit" (the loader refuses a prismatic joint without finite
        # limits): the unlimited chain is the limited one with j2's limits taken away
        text = _prismatic_urdf(True)
        chain = load_urdf(text).chain("b", "tip")
        if not limited:
            chain = dataclasses.replace(chain, joints=tuple(
                dataclasses.replace(j, lower=-math.inf, upper=math.inf) if j.name == "j2" else j
                for j in chain.joints))
        ia = IndependentArm(text, "b", "tip", chain.locations)
        m = _model(chain, 0.0, "end_effector", "translation")
        qs = random_configurations(chain, _rng("prism", limited), 400)
        qs[:, 1] = np.clip(qs[:, 1], -0.3, 0.5)
        lam = m.evaluate_batch(qs).lambda_min
        lam0 = float(np.quantile(lam, 0.3))
        cm = CertifiedModel(_model(chain, lam0, "end_effector", "translation"),
                            Uncertainty(joint=0.002, translation=0.001, rotation=0.002))
        if not limited:
            assert cm.box_reason and "j2" in cm.box_reason
        else:
            assert cm.box_reason is None
        near = qs[(lam > 1.02 * lam0) & (lam < 3 * lam0)][:5]
        for q in near:
            res = cm.evaluate(q, exact=False)
            if not limited:
                assert math.isnan(res.box_scale) and res.box_reason
                assert res.outcome in ("not_certified", "unsafe")
            d = _mc_samples(res, cm, _rng("prism-mc", limited))
            lj = ia.lambda_min(q + d[:, :chain.n], d[:, chain.n:], "end_effector",
                               "translation")
            assert np.all(lj >= lam0)
        if limited:  # beyond the limits the box constants do not apply
            q = near[0].copy()
            q[1] = 0.9
            res = cm.evaluate(q, exact=False, witness=False)
            if not res.singular:
                assert math.isnan(res.box_scale) and "limits" in res.box_reason


# ----------------------------------------------------------------------------------------------
# Exact margins of every element against an independent dense scan


@pytest.mark.parametrize("name,ref,rows", [("pr2", "spatial", "full"),
                                           ("generated", "end_effector", "full"),
                                           ("kinova", "end_effector", "translation"),
                                           ("z1", "end_effector", "full"),
                                           ("xarm7", "spatial", "rotation")])
def test_exact_matches_independent_scan(name, ref, rows):
    """Every element (joints, all virtual joints of every location), both directions: the
    first crossing of an 800-point scan of the independent lambda_min, refined by brentq,
    equals the exact margin within 1e-6; where the scan sees none the margin is inf."""
    from scipy.optimize import brentq

    from singularity_monitor.core.certified import CertifiedModel, Uncertainty

    chain, ia = arm(name)
    cm0, lam0, qs = case(name, ref, rows)
    cm = CertifiedModel(cm0.model, Uncertainty(translation_range=0.5))
    q = qs[0]
    ex = cm.exact(q)
    E, n, P = cm.size, chain.n, 800
    crossings = 0
    for e in range(E):
        R = math.pi if cm.units[e] == "rad" else 0.5
        for sign, got in ((1.0, ex.plus[e]), (-1.0, ex.minus[e])):
            grid = sign * R * np.arange(1, P + 1) / P
            d = np.zeros((P, E))
            d[:, e] = grid
            lam = ia.lambda_min(q + d[:, :n], d[:, n:], ref, rows)
            below = np.flatnonzero(lam < lam0)

            def f(x, e=e):
                dd = np.zeros(E)
                dd[e] = x
                return ia.lambda_min((q + dd[:n])[None], dd[None, n:], ref, rows)[0] - lam0

            if below.size == 0:
                if math.isfinite(got):  # a dip narrower than the scan step: a true root
                    assert abs(f(sign * got)) < 1e-9
                continue
            k = below[0]
            lo = 0.0 if k == 0 else grid[k - 1]
            root = abs(brentq(f, lo, grid[k], xtol=1e-14))
            assert abs(got - root) <= 1e-6, (cm.names[e], sign, got, root)
            crossings += 1
    assert crossings >= 5
    assert not np.isnan(ex.value).any()


# ----------------------------------------------------------------------------------------------
# length_scale: certificates in physical units hold for J with its linear rows divided by L


@pytest.mark.parametrize("name,ref", [("pr2", "spatial"), ("generated", "end_effector"),
                                      ("generated", "spatial")])
def test_certificates_hold_with_a_length_scale(name, ref):
    """length_scale L: lambda_min is that of J with its linear rows divided by L (computed
    here from the independent arm); radii, boxes, exact margins and witnesses are in rad and m
    (the generated chain has prismatic joints, whose positions stay in metres)."""
    from singularity_monitor.core.certified import CertifiedModel, Uncertainty
    from singularity_monitor.core.margins import MarginModel, MarginSettings

    scale = 0.4
    chain, ia = arm(name)

    def lam_scaled(q, d):
        n = chain.n
        J = ia.jacobian(q + d[:, :n], d[:, n:], ref).copy()
        J[:, :3, :] /= scale
        return np.linalg.eigvalsh(J @ np.swapaxes(J, 1, 2))[:, 0]

    rng = _rng("scale", name, ref)
    qs = random_configurations(chain, rng, 600)
    base = MarginModel(chain, MarginSettings(lambda_0=0.0, reference=ref, locations=(),
                                             length_scale=scale))
    lam = base.evaluate_batch(qs).lambda_min
    assert np.allclose(lam[:20], lam_scaled(qs[:20], np.zeros((20, chain.n + 6 * len(
        chain.locations)))), rtol=1e-9)
    lam0 = float(np.quantile(lam, 0.3))
    unc = Uncertainty(joint=0.004, translation=0.004, rotation=0.004)
    cm = CertifiedModel(MarginModel(chain, MarginSettings(lambda_0=lam0, reference=ref,
                                                          length_scale=scale)), unc)
    near = qs[(lam > 1.02 * lam0) & (lam < 3.0 * lam0)][:5]
    assert len(near) >= 3
    total = 0
    for q in near:
        res = cm.evaluate(q, exact=True)
        d = _mc_samples(res, cm, rng)
        got = lam_scaled(np.broadcast_to(q, (len(d), chain.n)), d)
        assert (got < lam0).sum() == 0, f"min {got.min():.6g} < lambda_0 {lam0:.6g}"
        total += len(d)
        if res.witness is not None:
            w = np.concatenate([res.witness.joints, res.witness.virtual_joints])
            assert lam_scaled(q[None], w[None])[0] < lam0
        # exact margins are roots of the scaled lambda_min, in physical units
        ex = res.exact.value
        for e in np.flatnonzero(np.isfinite(ex) & (ex > 0))[:12]:
            for sign, v in ((1, res.exact.plus[e]), (-1, res.exact.minus[e])):
                if not math.isfinite(v):
                    continue
                d1 = np.zeros((1, cm.size))
                d1[0, e] = sign * v
                assert lam_scaled(q[None], d1)[0] == pytest.approx(lam0, abs=1e-8 * max(1, lam0))
    assert total > 1000


def _lam_scaled(name, ref, rows, q, d, scale, ia=None):
    """The independent lambda_min of J with its linear rows divided by ``scale`` (the model's
    length_scale), at q + joint errors, with the virtual errors in metres and radians
    (``ia``: another IndependentArm than the named arm's)."""
    if ia is None:
        ia = arm(name)[1]
    n = ia.n
    q = np.broadcast_to(q, (len(d), n))
    J = ia.jacobian(q + d[:, :n], d[:, n:], ref).copy()
    J[:, :3, :] /= scale
    J = J[:, ROWS_INDEX[rows], :]
    return np.linalg.eigvalsh(J @ np.swapaxes(J, 1, 2))[:, 0]


ROWS_INDEX = {"full": [0, 1, 2, 3, 4, 5], "translation": [0, 1, 2], "rotation": [3, 4, 5]}


def _urdf_prismatic_limits(name) -> dict[int, float]:
    """max |limit| of every prismatic joint, read from the URDF text (chain column -> metres)."""
    text, base, tip = arm_case(name)
    chain, ia = arm(name)
    joints = {j.get("name"): j for j in ET.fromstring(text).findall("joint")}
    out = {}
    for c, nm in enumerate(ia.joint_names):
        j = joints[nm]
        if j.get("type") == "prismatic":
            lim = j.find("limit")
            out[c] = max(abs(float(lim.get("lower"))), abs(float(lim.get("upper"))))
    assert out, "the case needs a prismatic joint"
    return out


@pytest.mark.parametrize("scale", [0.4, 2.5])
def test_prismatic_limits_with_a_length_scale(scale):
    """The box constants assume every prismatic joint within its limits, in metres whatever
    the length_scale (review: with L = 0.4 a joint at 2.4x its limit still got a box, with
    L = 2.5 positions inside the limits got NaN). Inside the limits: a box, which holds against
    the independent lambda_min of the scaled J; beyond them: NaN with the limits reason."""
    from singularity_monitor.core.certified import CertifiedModel, Uncertainty
    from singularity_monitor.core.margins import MarginModel, MarginSettings

    name, ref, rows = "generated", "end_effector", "full"
    chain, _ = arm(name)
    limits = _urdf_prismatic_limits(name)
    rng = _rng("prismatic-scale", scale)
    qs = random_configurations(chain, rng, 600)
    lam = MarginModel(chain, MarginSettings(lambda_0=0.0, reference=ref, rows=rows,
                                            locations=(), length_scale=scale)
                      ).evaluate_batch(qs).lambda_min
    lam0 = float(np.quantile(lam, 0.3))
    unc = Uncertainty(joint=0.004, translation=0.004, rotation=0.004)
    cm = CertifiedModel(MarginModel(chain, MarginSettings(lambda_0=lam0, reference=ref,
                                                          rows=rows, length_scale=scale)), unc)
    near = qs[(lam > 1.02 * lam0) & (lam < 3.0 * lam0)][:4]
    assert len(near) >= 3
    inside = beyond = 0
    for q0 in near:
        for c, lim in limits.items():
            for frac in (0.5, 0.97, -0.97, 1.5, 2.4, -2.4):
                q = q0.copy()
                q[c] = frac * lim
                if _lam_scaled(name, ref, rows, q, np.zeros((1, cm.size)), scale)[0] <= lam0:
                    continue
                res = cm.evaluate(q, exact=False, witness=False)
                out = any(abs(q[k]) > limits[k] for k in limits)
                if out:
                    beyond += 1
                    assert math.isnan(res.box_scale) and "limits" in res.box_reason, (c, frac)
                    continue
                inside += 1
                assert res.box_reason is None and res.box_scale >= 0, (c, frac)
                s = res.box_scale
                if math.isfinite(s) and s > 0:
                    signs = -np.sign(res.dlambda)
                    signs[signs == 0] = 1.0
                    d = box_samples(s * cm.weights, cm.n, signs, rng, 64, 64, 32)
                    got = _lam_scaled(name, ref, rows, q, d, scale)
                    assert (got < lam0).sum() == 0, f"min {got.min():.6g} < {lam0:.6g}"
    assert inside >= 6 and beyond >= 6


# ----------------------------------------------------------------------------------------------
# The published path: MarginModel.evaluate's "certified" and "certified_scale" (what replay,
# analyze and the monitor publish; their units go through the schema's length_power, not
# CertifiedModel._to_physical), attacked with random errors checked by the independent arm


def _stated_weights(n: int, locations: int, joint: float, translation: float,
                    rotation: float) -> np.ndarray:
    """The box half-widths in element order, from the stated uncertainties alone."""
    return np.concatenate([np.full(n, joint),
                           np.tile([translation] * 3 + [rotation] * 3, locations)])


def _attack_published(model, ia, ref, rows, scale, q, weights, rng, lam0) -> int:
    """Samples within the published radii and box at q; asserts none enters the region."""
    m = model.evaluate(q)
    radii, s = np.asarray(m["certified"], dtype=float), float(m["certified_scale"])
    assert np.all(radii >= 0)
    parts = [segment_samples(radii, points=16)]
    fin = np.isfinite(radii) & (radii > 0)
    # random points of the segments (not only the grid), every element on its own
    for e in np.flatnonzero(fin):
        d = np.zeros((24, len(radii)))
        d[:, e] = rng.uniform(-1.0, 1.0, 24) * radii[e]
        parts.append(d)
    if math.isfinite(s) and s > 0:
        signs = -np.sign(np.asarray(m["dlambda"], dtype=float))
        signs[signs == 0] = 1.0
        parts.append(box_samples(s * weights, ia.n, signs, rng))
    d = np.vstack(parts)
    got = _lam_scaled("", ref, rows, q, d, scale, ia=ia)
    assert (got < lam0).sum() == 0, f"min {got.min():.6g} < lambda_0 {lam0:.6g}"
    return len(d)


@pytest.mark.parametrize("name,ref,rows,scale", [("pr2", "spatial", "full", 0.4),
                                                 ("generated", "end_effector", "full", 2.5),
                                                 ("generated", "spatial", "full", 0.4),
                                                 ("ur5", "end_effector", "translation", 2.5)])
def test_published_certificates_hold_with_a_length_scale(name, ref, rows, scale):
    """MarginModel.evaluate(q)["certified"] / ["certified_scale"] with length_scale != 1: no
    sample within a published radius or the published box enters the region of the scaled J
    (the independent arm). The published radii also equal CertifiedModel's (two unit paths)."""
    from singularity_monitor.core.certified import CertifiedModel, Uncertainty
    from singularity_monitor.core.margins import MarginModel, MarginSettings

    chain, ia = arm(name)
    rng = _rng("published", name, ref, rows, scale)
    qs = random_configurations(chain, rng, 600)
    lam = MarginModel(chain, MarginSettings(lambda_0=0.0, reference=ref, rows=rows,
                                            locations=(), length_scale=scale)
                      ).evaluate_batch(qs).lambda_min
    lam0 = float(np.quantile(lam, 0.3))
    size = float(np.linalg.norm(chain.tip[:3, 3]))
    j, t, r = 0.004, 0.002 * size, 0.004
    unc = Uncertainty(joint=j, translation=t, rotation=r)
    model = MarginModel(chain, MarginSettings(lambda_0=lam0, reference=ref, rows=rows,
                                              length_scale=scale, uncertainty=unc))
    cm = CertifiedModel(model, unc)
    weights = _stated_weights(chain.n, len(model.locations), j, t, r)
    near = qs[(lam > 1.02 * lam0) & (lam < 3.0 * lam0)][:5]
    assert len(near) >= 3
    total = boxes = 0
    for q in near:
        total += _attack_published(model, ia, ref, rows, scale, q, weights, rng, lam0)
        m = model.evaluate(q)
        boxes += math.isfinite(m["certified_scale"]) and m["certified_scale"] > 0
        np.testing.assert_array_equal(m["certified"], cm.evaluate(q, exact=False).certified)
    assert boxes >= 1 and total >= 2000


_CARTESIAN_WRIST = """<robot name="cw">
  <link name="b"/><link name="l1"/><link name="l2"/><link name="l3"/><link name="l4"/>
  <link name="l5"/><link name="l6"/><link name="tip"/>
  <joint name="j1" type="prismatic"><parent link="b"/><child link="l1"/>
    <origin xyz="0 0 0"/><axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="j2" type="prismatic"><parent link="l1"/><child link="l2"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="j3" type="prismatic"><parent link="l2"/><child link="l3"/>
    <origin xyz="0 0 0"/><axis xyz="0 0 1"/><limit lower="-1" upper="1" effort="1" velocity="1"/>
  </joint>
  <joint name="j4" type="revolute"><parent link="l3"/><child link="l4"/>
    <origin xyz="0 0 0"/><axis xyz="0 0 1"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="j5" type="revolute"><parent link="l4"/><child link="l5"/>
    <origin xyz="0 0 0"/><axis xyz="0 1 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="j6" type="revolute"><parent link="l5"/><child link="l6"/>
    <origin xyz="0 0 0"/><axis xyz="1 0 0"/><limit lower="-3" upper="3" effort="1" velocity="1"/>
  </joint>
  <joint name="t" type="fixed"><parent link="l6"/><child link="tip"/><origin xyz="0 0 0"/></joint>
</robot>"""


@pytest.mark.parametrize("ref", REFS)
@pytest.mark.parametrize("scale", [0.4, 2.5])
def test_published_certificates_hold_at_a_repeated_lambda_min(ref, scale):
    """Three orthogonal prismatic joints and a spherical wrist centred on the tip, at q = 0:
    J = I (independent arm), so J J^T with the linear rows over L is diag(1/L^2 x3, 1 x3) and
    lambda_min has multiplicity 3 (its derivatives one-sided). The published radii and box
    still hold against random errors, for both references."""
    from singularity_monitor.core.certified import Uncertainty
    from singularity_monitor.core.margins import MarginModel, MarginSettings
    from singularity_monitor.core.urdf import load_urdf

    chain = load_urdf(_CARTESIAN_WRIST).chain("b", "tip")
    ia = IndependentArm(_CARTESIAN_WRIST, "b", "tip", chain.locations)
    q = np.zeros(6)
    lam_expect = min(1.0, 1.0 / scale**2)
    lam_ind = _lam_scaled("", ref, "full", q, np.zeros((1, 6 + 6 * 7)), scale, ia=ia)[0]
    assert lam_ind == pytest.approx(lam_expect, rel=1e-12)
    lam0 = 0.3 * lam_expect
    j, t, r = 0.01, 0.01, 0.01
    unc = Uncertainty(joint=j, translation=t, rotation=r)
    model = MarginModel(chain, MarginSettings(lambda_0=lam0, reference=ref, length_scale=scale,
                                              uncertainty=unc))
    m = model.evaluate(q)
    assert bool(m["repeated"]) and m.lambda_min == pytest.approx(lam_expect, rel=1e-12)
    assert np.any(np.isfinite(m["certified"]) & (m["certified"] > 0))
    assert math.isfinite(m["certified_scale"]) and m["certified_scale"] > 0
    weights = _stated_weights(6, len(model.locations), j, t, r)
    rng = _rng("repeated", ref, scale)
    total = _attack_published(model, ia, ref, "full", scale, q, weights, rng, lam0)
    # and near q = 0 (lambda_min nearly repeated: the eigenvector basis turns fast)
    for q1 in rng.normal(0.0, 1e-6, (3, 6)):
        total += _attack_published(model, ia, ref, "full", scale, q1, weights, rng, lam0)
    assert total > 1000


# ----------------------------------------------------------------------------------------------
# The two implementations of the single-element radius, and the exact search's fallback


@pytest.mark.parametrize("name,ref,rows", [("pr2", "spatial", "full"),
                                           ("generated", "end_effector", "full"),
                                           ("generated", "end_effector", "translation"),
                                           ("kinova", "spatial", "rotation")])
def test_single_radius_equals_the_vectorised_radii(name, ref, rows):
    """kernels.radii keeps two copies of max(C, D') for one element: element_radii (the tick's
    vectorised loops, _relaxed_lane) and single_radius (_single_relaxed; the exact search's
    fallback steps by it). Kept apart for speed (docs/design.md): they must agree."""
    cm, lam0, qs = case(name, ref, rows)
    chain, _ = arm(name)
    more = np.vstack([qs, random_configurations(chain, _rng("single", name, ref, rows), 12)])
    compared = 0
    for q in more:
        res = cm.evaluate(q, exact=False, witness=False)
        eq = cm.element_quantities(q)
        lam = eq["eigenvalues"]
        delta = lam[0] - lam0 - SAFETY * max(1.0, abs(lam[-1]))
        if delta <= 0:
            continue
        rho = math.sqrt(lam0 + delta) - math.sqrt(lam0)
        spec, inv = np.empty(9), np.empty(len(lam))
        spectrum(lam, lam0, spec, inv)
        for e in np.flatnonzero(~cm.cannot_change):
            r1 = single_radius(delta, rho, spec, inv, eq["dlambda"][e], eq["frobenius"][e],
                                   eq["n_path"][e], np.ascontiguousarray(eq["b"][e]))
            assert r1 == pytest.approx(res.certified[e], rel=1e-12, abs=0), cm.names[e]
            compared += 1
    assert compared >= 100


@pytest.mark.parametrize("name,ref,rows", [("pr2", "spatial", "full"),
                                           ("generated", "end_effector", "full")])
def test_exact_fallback_finds_the_same_crossings(name, ref, rows):
    """exact_direction_certified (the exact search's fallback, reached only when the
    interpolant disagrees with the direct determinant, i.e. never in the other tests), run
    directly on every joint both ways: the main search's margins (to a few tol, never above),
    and each is a crossing of the independent lambda_min (above lambda_0 on a dense scan
    before it, below just after it)."""
    from singularity_monitor.core import kinematics as K

    cm, lam0, qs = case(name, ref, rows)
    chain, ia = arm(name)
    twists, frames0, tip0, prismatic, real = K.chain_arrays(cm.chain)
    rows_i = np.array(K.ROWS[rows], dtype=np.int64)
    refc = K.REFERENCES[ref]
    n = chain.n
    found = 0
    for q in qs[:3]:
        ex = cm.exact(q)
        jac, frames, tip = np.empty((6, n)), np.empty((n + 1, 4, 4)), np.empty((4, 4))
        K.poe_kernel(q, twists, frames0, tip0, prismatic, jac, frames, tip)
        p0 = tip[:3, 3].copy()
        for c in range(n):
            rng_c = cm.uncertainty.translation_range if prismatic[c] else math.pi
            for sign, main in ((1.0, ex.plus[c]), (-1.0, ex.minus[c])):
                val, status, _ = exact_direction_certified(
                    jac, p0, np.ascontiguousarray(jac[:, c]), c + 1, bool(prismatic[c]), sign,
                    refc, rows_i, lam0, rng_c, cm.exact_tol, cm.exact_maxit, 0.0)
                if math.isinf(main):
                    assert math.isinf(val) and status == EXACT_NOT_REACHED
                    continue
                # within a few tol of the main search's crossing and never beyond it; a crossing
                # where lambda_min falls slowly can end as a "touch" (within SAFETY of lambda_0
                # at a point the certified step cannot leave), its value 1e-10 short of it
                assert status in (EXACT_FOUND, EXACT_TOUCH)
                assert main - 1e-8 <= val <= main + 1e-9
                d = np.zeros((402, n))
                d[:400, c] = sign * np.linspace(0.0, val - 1e-7, 400)
                d[400, c] = sign * (val + 1e-7)
                d[401, c] = sign * (val + 1e-4)
                lam = ia.lambda_min(q + d, None, ref, rows)
                assert np.all(lam[:400] > lam0) and min(lam[400], lam[401]) < lam0
                found += 1
    assert found >= 5
