"""The witness search of docs/derivation.md §4: a point of the uncertainty box with
lambda_min < lambda_0, on the chain with every uncertainty chain written in (eq. 6-8,
Remark 5.1)."""
from __future__ import annotations

import numba as nb
import numpy as np

from singularity_monitor.core import kinematics
from singularity_monitor.core.kernels.common import jit

# ----------------------------------------------------------------------------------------------
# Witness search (docs/derivation.md §4)


@jit
def aug_lambda(x: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray, reference: int,
                lam0: float, eig: np.ndarray, dcol: np.ndarray, mcol: np.ndarray) -> float:
    """lambda_min and its right derivative in every column of the augmented chain at x."""
    none = np.zeros(0, dtype=np.int64)
    e6 = np.empty((0, 6))
    kinematics.margins_kernel(x, twists, frames0, tip0, prismatic, real, rows, reference, lam0,
                              none, eig, dcol, mcol, e6, e6)
    return eig[0]


@jit
def witness_kernel(q: np.ndarray, col_of: np.ndarray, joint_col: np.ndarray,
                   twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                   prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray, reference: int,
                   lam0: float, weights: np.ndarray, lamprime: np.ndarray, steps: int,
                   delta: np.ndarray) -> float:
    """Witness search in the box |delta_e| <= w_e (docs/derivation.md §4); returns lambda_min there.

    The augmented chain holds every real joint and every uncertainty chain (eq. 6-8, Remark
    5.1); col_of (E,): its column of each element (MarginModel order); joint_col (n,): the
    column of each real joint. Start at the first-order worst corner delta = -sign(lambda') w,
    then projected-gradient steps (in units of w, gradient from the augmented chain's exact
    lambda'_c, step halved on failure) keep the lowest lambda_min found. delta (E,) receives the
    best point; the value returned is lambda_min computed there by the forward kinematics of
    the augmented chain (not a bound), so lambda_min < lambda_0 proves the box unsafe.
    """
    E = weights.shape[0]
    mc = twists.shape[0]
    nr = rows.shape[0]
    x = np.zeros(mc)
    for j in range(joint_col.shape[0]):
        x[joint_col[j]] = q[j]
    eig = np.empty(nr)
    dcol = np.empty(mc)
    mcol = np.empty(mc)
    cur = np.empty(E)
    for e in range(E):
        cur[e] = -weights[e] if lamprime[e] > 0.0 else weights[e]
    xt = x.copy()
    for e in range(E):
        xt[col_of[e]] += cur[e]
    best = aug_lambda(xt, twists, frames0, tip0, prismatic, real, rows, reference, lam0, eig,
                       dcol, mcol)
    for e in range(E):
        delta[e] = cur[e]
    grad = np.empty(E)
    for e in range(E):
        grad[e] = dcol[col_of[e]] * weights[e]
    t = 1.0
    trial = np.empty(E)
    for _ in range(steps):
        if best < lam0:
            break
        gmax = 0.0
        for e in range(E):
            gmax = max(gmax, abs(grad[e]))
        if gmax == 0.0:
            break
        for e in range(E):
            v = delta[e] - t * weights[e] * grad[e] / gmax
            trial[e] = min(max(v, -weights[e]), weights[e])
        for c in range(mc):
            xt[c] = x[c]
        for e in range(E):
            xt[col_of[e]] += trial[e]
        val = aug_lambda(xt, twists, frames0, tip0, prismatic, real, rows, reference, lam0,
                          eig, dcol, mcol)
        if val < best:
            best = val
            for e in range(E):
                delta[e] = trial[e]
                grad[e] = dcol[col_of[e]] * weights[e]
            t = min(2.0 * t, 2.0)
        else:
            t *= 0.5
    return best


@nb.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def witness_batch_kernel(qs: np.ndarray, col_of: np.ndarray, joint_col: np.ndarray,
                         twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                         prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray,
                         reference: int, lam0: float, weights: np.ndarray, lamprime: np.ndarray,
                         steps: int, deltas: np.ndarray, vals: np.ndarray) -> None:
    """:func:`witness_kernel` over the rows of qs (lamprime (N, E), deltas (N, E))."""
    for i in nb.prange(qs.shape[0]):
        vals[i] = witness_kernel(qs[i], col_of, joint_col, twists, frames0, tip0, prismatic,
                                 real, rows, reference, lam0, weights, lamprime[i], steps,
                                 deltas[i])
