"""Small SE(3) helpers on twist coordinates xi = (nu, omega), nu the linear part.

These are the plain-numpy reference forms used for set-up and by tests; the per-tick kernel in
:mod:`singularity_monitor.core.kinematics` inlines the same formulas.
"""
from __future__ import annotations

import numpy as np


def hat(v: np.ndarray) -> np.ndarray:
    """Skew-symmetric matrix of a 3-vector: hat(a) @ b == cross(a, b)."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF fixed-axis roll-pitch-yaw: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)
    cy, sy = np.cos(yaw), np.sin(yaw)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Homogeneous 4x4 transform g = (t, R)."""
    g = np.eye(4)
    g[:3, :3] = rotation
    g[:3, 3] = translation
    return g


def adjoint(g: np.ndarray) -> np.ndarray:
    """Ad_g = [[R, hat(t) R], [0, R]] acting on (nu, omega) (Sec. III-A)."""
    rot, t = g[:3, :3], g[:3, 3]
    ad = np.zeros((6, 6))
    ad[:3, :3] = rot
    ad[:3, 3:] = hat(t) @ rot
    ad[3:, 3:] = rot
    return ad


def bracket(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Lie bracket [a, b] = (w_a x v_b - w_b x v_a, w_a x w_b).

    Lemma 1 (eq. 13) prints the linear part as w_a x v_b - v_a x w_b, which has the wrong sign
    on its second term (see docs/derivation.md §5); this is the corrected form.
    """
    va, wa, vb, wb = a[:3], a[3:], b[:3], b[3:]
    return np.concatenate([np.cross(wa, vb) - np.cross(wb, va), np.cross(wa, wb)])


def exp_twist(xi: np.ndarray, theta: float) -> np.ndarray:
    """exp(hat(xi) theta) for a unit rotation axis (revolute) or omega = 0 (prismatic)."""
    v, w = xi[:3], xi[3:]
    if not np.any(w):
        return transform(np.eye(3), v * theta)
    wh = hat(w)
    rot = np.eye(3) + np.sin(theta) * wh + (1.0 - np.cos(theta)) * wh @ wh
    t = (np.eye(3) - rot) @ np.cross(w, v) + np.outer(w, w) @ v * theta
    return transform(rot, t)
