"""FK, J (eq. 2-4), dJ/dtheta (eq. 12, 13) and dJ~/dalpha (eq. 15, 16) against Pinocchio and
central finite differences, on the PR2 arm, five example-robot-data arms and a generated chain
(prismatic and continuous joints, skew non-unit axes, rpy origins, fixed joints in between).

Frame conventions of the comparison (see robots.py): our spatial J = Pinocchio's WORLD Jacobian
of the tip frame in base_link coordinates; our end_effector J = its LOCAL_WORLD_ALIGNED Jacobian
in base_link axes. The Pinocchio Hessian is converted in robots.PinArm.jacobian_derivative.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest
from robots import (
    ARM_NAMES,
    ROW_INDICES,
    PinArm,
    arm_case,
    insert_virtual_chain,
    location_link,
    our_chain,
    random_configurations,
)

from singularity_monitor.core import kinematics

REFS = ("spatial", "end_effector")
ROWS = ("full", "translation", "rotation")
H = 1e-6  # central-difference step
TOL = 1e-7


@functools.cache
def setup(name: str):
    text, base, tip = arm_case(name)
    chain = our_chain(text, base, tip)
    return chain, PinArm(text, base, tip, chain.names)


@functools.cache
def virtual_pin(name: str, location: str) -> tuple[PinArm, int]:
    """Pinocchio model of the URDF with the six virtual joints written into it at location."""
    text, base, tip = arm_case(name)
    chain = setup(name)[0]
    new_text, new_tip, virt = insert_virtual_chain(text, location_link(chain, location), tip)
    index = chain.location_index(location)
    names = chain.names[:index] + virt + chain.names[index:]
    return PinArm(new_text, base, new_tip, names), index


def configs(chain, count: int = 3, seed: int = 7) -> np.ndarray:
    return random_configurations(chain, np.random.default_rng(seed), count)


@pytest.mark.parametrize("name", ARM_NAMES)
def test_forward_kinematics_and_jacobian_match_pinocchio(name):
    chain, pa = setup(name)
    for q in configs(chain):
        _, _, tip = kinematics.forward(chain, q)
        np.testing.assert_allclose(tip, pa.tip_pose(q), atol=1e-12)
        for ref in REFS:
            full = pa.jacobian(q, ref)
            for rows in ROWS:
                np.testing.assert_allclose(kinematics.jacobian(chain, q, ref, rows),
                                           full[ROW_INDICES[rows]], atol=1e-12)


@pytest.mark.parametrize("name", ARM_NAMES)
@pytest.mark.parametrize("ref", REFS)
def test_jacobian_derivative_matches_pinocchio_hessian_and_fd(name, ref):
    chain, pa = setup(name)
    for q in configs(chain):
        hess = pa.jacobian_derivative(q, ref)  # (n, 6, n)
        fd = np.empty_like(hess)
        for j in range(chain.n):
            e = np.zeros(chain.n)
            e[j] = H
            fd[j] = (kinematics.jacobian(chain, q + e, ref)
                     - kinematics.jacobian(chain, q - e, ref)) / (2 * H)
        np.testing.assert_allclose(hess, fd, atol=TOL)  # the two independent sides agree
        for rows in ROWS:
            ours = kinematics.jacobian_derivative(chain, q, ref, rows)
            r = ROW_INDICES[rows]
            np.testing.assert_allclose(ours, hess[:, r], atol=1e-12)
            np.testing.assert_allclose(ours, fd[:, r], atol=TOL)


@pytest.mark.parametrize("name", ARM_NAMES)
@pytest.mark.parametrize("ref", REFS)
def test_virtual_jacobian_derivative_matches_augmented_chain(name, ref):
    """dJ~/dalpha at alpha = 0 vs (a) central FD of the augmented chain's J (eq. 16) in its
    virtual joints, (b) Pinocchio's Hessian of a URDF with the six virtual joints written in."""
    chain, _ = setup(name)
    for q in configs(chain, count=2):
        for location in chain.locations:
            index = chain.location_index(location)
            aug = chain.with_uncertainty_chain(location)
            q_aug = np.concatenate([q[:index], np.zeros(6), q[index:]])
            fd = np.empty((6, 6, chain.n))
            for k in range(6):
                e = np.zeros(aug.n)
                e[index + k] = H
                fd[k] = (kinematics.jacobian(aug, q_aug + e, ref)
                         - kinematics.jacobian(aug, q_aug - e, ref)) / (2 * H)
            pa, _ = virtual_pin(name, location)
            real_cols = [c for c in range(aug.n) if not index <= c < index + 6]
            pin_d = pa.jacobian_derivative(q_aug, ref)[index:index + 6][:, :, real_cols]
            np.testing.assert_allclose(pin_d, fd, atol=TOL, err_msg=location)
            for rows in ROWS:
                ours = kinematics.virtual_jacobian_derivative(chain, q, index, ref, rows)
                r = ROW_INDICES[rows]
                np.testing.assert_allclose(ours, pin_d[:, r], atol=1e-12, err_msg=location)
                np.testing.assert_allclose(ours, fd[:, r], atol=TOL, err_msg=location)


def test_augmented_chain_at_alpha_zero_is_the_chain():
    chain, pa = setup("pr2")
    q = configs(chain, 1)[0]
    for location in chain.locations:
        index = chain.location_index(location)
        aug = chain.with_uncertainty_chain(location)
        q_aug = np.concatenate([q[:index], np.zeros(6), q[index:]])
        np.testing.assert_allclose(kinematics.jacobian(aug, q_aug), pa.jacobian(q), atol=1e-12)


def _printed_bracket(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Lemma 1 (eq. 13) exactly as printed: (w_a x v_b - v_a x w_b, w_a x w_b)."""
    va, wa, vb, wb = a[:3], a[3:], b[:3], b[3:]
    return np.concatenate([np.cross(wa, vb) - np.cross(va, wb), np.cross(wa, wb)])


def _correct_bracket(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The Lie bracket of se(3) in (nu, omega) coordinates, written out here independently."""
    va, wa, vb, wb = a[:3], a[3:], b[:3], b[3:]
    return np.concatenate([np.cross(wa, vb) - np.cross(wb, va), np.cross(wa, wb)])


def _dj_from(bracket, jac: np.ndarray) -> np.ndarray:
    n = jac.shape[1]
    out = np.zeros((n, 6, n))
    for j in range(n):
        for c in range(j + 1, n):
            out[j, :, c] = bracket(jac[:, j], jac[:, c])
    return out


def test_printed_lie_bracket_disagrees_with_fd_and_corrected_one_agrees():
    from singularity_monitor.core.lie import bracket

    chain, _ = setup("pr2")
    for q in configs(chain, 2):
        jac = kinematics.jacobian(chain, q)
        fd = np.empty((chain.n, 6, chain.n))
        for j in range(chain.n):
            e = np.zeros(chain.n)
            e[j] = H
            fd[j] = (kinematics.jacobian(chain, q + e)
                     - kinematics.jacobian(chain, q - e)) / (2 * H)
        assert np.abs(_dj_from(_printed_bracket, jac) - fd).max() > 1e-2
        np.testing.assert_allclose(_dj_from(_correct_bracket, jac), fd, atol=TOL)
        np.testing.assert_allclose(_dj_from(bracket, jac), fd, atol=TOL)
        np.testing.assert_allclose(kinematics.jacobian_derivative(chain, q), fd, atol=TOL)


def test_spatial_jacobian_does_not_depend_on_the_last_joint():
    """No column of J = [xi_1, xi'_2, ..., xi'_n] depends on theta_n (why lambda'_n = 0)."""
    chain, _ = setup("pr2")
    q = configs(chain, 1)[0]
    d = kinematics.jacobian_derivative(chain, q)
    assert np.all(d[-1] == 0.0)


def test_product_of_exponentials_with_the_chain_twists(pr2_chain, rng):
    """Eq. 2 written out with lie.exp_twist on the chain's twists at theta = 0 gives the same
    tip pose and child-link frames as the compiled kernel, and eq. 3 its columns."""
    from singularity_monitor.core import kinematics
    from singularity_monitor.core.lie import adjoint, exp_twist

    for _ in range(5):
        q = rng.uniform(-1.0, 1.0, pr2_chain.n)
        jac, frames, tip = kinematics.forward(pr2_chain, q)
        g = np.eye(4)
        for i, (xi, theta) in enumerate(zip(pr2_chain.twists, q)):
            assert np.allclose(jac[:, i], adjoint(g) @ xi, atol=1e-12)  # xi'_i = Ad_g xi_i
            g = g @ exp_twist(xi, theta)
            assert np.allclose(frames[i + 1], g @ pr2_chain.frames[i], atol=1e-12)
        assert np.allclose(tip, g @ pr2_chain.tip, atol=1e-12)
