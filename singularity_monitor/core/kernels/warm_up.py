"""Compile (or load from numba's cache) every kernel a tick and the monitor's slow thread use."""
from __future__ import annotations

import math

import numpy as np

from singularity_monitor.core.kernels.common import BOX_OK
from singularity_monitor.core.kernels.exact_margins import exact_kernel
from singularity_monitor.core.kernels.radii import pack_certified
from singularity_monitor.core.kernels.tick import tick_batch_kernel, tick_kernel
from singularity_monitor.core.kernels.witness import aug_lambda, witness_kernel

#: Elements of the toy arm: its 2 joints and the 6 virtual joints of its one location.
TOY_ELEMENTS = 8


def toy_tick_args() -> tuple[np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray,
                                                np.ndarray, np.ndarray, int, float, np.ndarray,
                                                np.ndarray]]:
    """(q, the tick kernels' static arguments after q) of a toy arm that compiles every kernel
    for the argument types a real model passes: two revolute joints about z, 0.5 m apart, a
    tip 0.5 m further out, the planar rows (x, y, rz), one location (after the first joint)."""
    twists = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 1.0], [0.0, -0.5, 0.0, 0.0, 0.0, 1.0]])
    frames0 = np.repeat(np.eye(4)[None], 2, axis=0)
    frames0[1, 0, 3] = 0.5
    tip0 = np.eye(4)
    tip0[0, 3] = 1.0
    prismatic = np.zeros(2, dtype=np.bool_)
    real = np.ones(2, dtype=np.bool_)
    rows = np.array([0, 1, 5], dtype=np.int64)
    locs = np.array([1], dtype=np.int64)
    E = TOY_ELEMENTS
    cert = pack_certified(np.full(E, 0.01), np.zeros(E, dtype=np.bool_), 0.1, 0.0, BOX_OK,
                          np.full(2, np.inf))
    return np.array([0.1, 0.7]), (twists, frames0, tip0, prismatic, real, rows, 0, 0.01, locs,
                                  cert)


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) the certified kernels now, as
    kinematics.warm_up does for the margins kernel: a node calls it before rclpy.init."""
    q, args = toy_tick_args()
    twists, frames0, tip0, prismatic, real, rows, reference, lam0, locs, _ = args
    E = TOY_ELEMENTS
    tick_kernel(q, *args, np.empty(3), np.empty(2), np.empty(2), np.empty((1, 6)),
                np.empty((1, 6)), np.empty(E), np.empty(E), np.empty(4))
    tick_batch_kernel(q[None], *args, np.empty((1, 3)), np.empty((1, 2)), np.empty((1, 2)),
                      np.empty((1, 1, 6)), np.empty((1, 1, 6)), np.empty((1, E)),
                      np.empty((1, 0)), np.empty((1, 4)), np.empty(1, dtype=np.int64))
    ones = np.ones((E, 2))
    exact_kernel(q, twists, frames0, tip0, prismatic, real, rows, reference, lam0, locs,
                 np.ones(E, dtype=np.bool_), np.zeros(E, dtype=np.bool_), math.pi, 1.0, 1e-10,
                 100, ones.copy(), ones.copy(), ones.copy(), np.empty((E, 2), dtype=np.int64),
                 np.empty((E, 2), dtype=np.int64), np.empty(E, dtype=np.int64))
    # the monitor's slow thread: the witness search on the chain itself taken as augmented
    cols = np.arange(2, dtype=np.int64)
    witness_kernel(q, cols, cols, twists, frames0, tip0, prismatic, real, rows, reference, lam0,
                   np.full(2, 0.1), np.ones(2), 2, np.empty(2))
    # and the unsafe-scale search's re-evaluation along the witness's ray (CertifiedModel)
    aug_lambda(q, twists, frames0, tip0, prismatic, real, rows, reference, lam0, np.empty(3),
               np.empty(2), np.empty(2))
