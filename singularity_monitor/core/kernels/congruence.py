"""The box certificate by congruence (issue 17 §2, docs/certified.md "The box by congruence").

Bounds C and D' (docs/derivation.md §2) certify the box through Weyl's inequality on the norm of the
whole perturbation M = J(theta + delta) - J(theta): every element's ||D_e|| counts in full,
also the (many) elements that mostly rotate parts of the chain. This certificate works with
the matrix itself and keeps each element's direction.

Derivation. J0 = J(theta) (selected rows, reference coordinates), G0 = J0 J0^T = X Lam X^T,
A0 = G0 - lambda_0 I (positive definite when lambda_1 > lambda_0). For delta in the box
|delta_e| <= s w_e, J(delta) = J0 + M, M = sum_e delta_e D_e + R (D_e = dJ/de at theta, eq. 12,
15 with the sign erratum of docs/derivation.md §5; R the Taylor remainder), and

    G(delta) - lambda_0 I = A0 + J0 M^T + M J0^T + M M^T  >=  A0 + J0 M^T + M J0^T

(M M^T is positive semi-definite). With the congruence C = diag(d) X^T, d_k = (lambda_k -
lambda_0)^(-1/2), C A0 C^T = I, so lambda_min(G(delta)) > lambda_0 whenever

    I + sum_e delta_e T_e + C (J0 R^T + R J0^T) C^T  is positive definite,
    T_e = C S_e C^T,  S_e = D_e J0^T + J0 D_e^T.

Linear part: for a non-negative matrix the spectral norm is monotone in its entries, so
||sum_e delta_e T_e||_2 <= || |sum_e delta_e T_e| ||_2 <= s ||W||_2, W = sum_e w_e |T_e|
(entrywise absolute values). Its (1, 1) entry is sum_e w_e |lambda'_e| / (lambda_1 -
lambda_0) (eq. 11, 14): the first-order term keeps each element's own direction instead of
||D_e||. Remainder: ||C J0||_2 = max_k sqrt(lambda_k) d_k, ||C||_2 = d_1 and ||R||_2 <=
||R||_F <= 1/2 s^2 w^T N(s) w <= 1/2 s^2 (b0 + s b1) (constants.py, docs/derivation.md §3), so
||C (J0 R^T + R J0^T) C^T||_2 <= s^2 (b0 + s b1) max_k(sqrt(lambda_k) d_k) d_1. The box of scale
s is certified when

    f(s) = s ||W||_2 + s^2 (b0 + s b1) max_k(sqrt(lambda_k) d_k) d_1 < 1,

f increases with s, and the largest such s is found by bisection (then times SHRINK).

D_e J0^T in O(1) per element from the suffix Gram sums G_k = sum_{c>=k} xi^_c xi^_c^T
(kernels.element_terms.suffixes): spatial D_e J0^T = ad(eps_e) G_k; end effector D_e J0^T =
U_e G_0 + ad(eps^_e) G_k (kernels.element_terms' module docstring; for a translation element
omega = 0 and the same formula gives U_e (G_0 - G_k)), ad(eps) = [[hat(omega), hat(nu)],
[0, hat(omega)]], U_e = [[0, -hat(nu^)], [0, 0]], k the first column e moves.

Rounding: lambda_k - lambda_0 is reduced by SAFETY max(1, lambda_max) (the eigensolver's
backward error, as the tick kernel does), ||W|| is enlarged by a relative 1e-10 and the
result multiplied by SHRINK. Repeated eigenvalues need no special case: nothing here
differentiates an eigenvector.
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from singularity_monitor.core.kernels.common import SHRINK

__all__ = ["BISECT_STEPS", "ROUND_SVD", "ROUND_W", "congruence_scale"]

_jit = nb.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")

#: Bisection steps on f(s) < 1 (the bracket [0, 1 / ||W||] shrinks to 2^-60 of its width).
BISECT_STEPS = 60
#: Relative enlargement of ||W||_2 against the rounding of the H_e sums and of eigvalsh.
ROUND_W = 1e-10
#: Rounding of the computed singular basis: ||X^T J0 V - Sigma|| <= ROUND_SVD max(1, lambda_max)
#: / sigma_1 (eigh's backward error is a few eps ||G0||; this allows 10^4 eps).
ROUND_SVD = 1e-12


@_jit
def congruence_scale(lam: np.ndarray, xe: np.ndarray, lam0: float, safety: float,
                     tw: np.ndarray, kk: np.ndarray, Gs: np.ndarray, reference: int,
                     weights: np.ndarray, cannot: np.ndarray, b0: float, b1: float) -> float:
    """The largest certified scale s of the box |delta_e| <= s w_e (module docstring).

    lam (r,), xe (6, r): the eigen-decomposition of G0 (xe zero on unselected rows); tw (E, 6)
    the elements' reference twists, kk (E,) the first column each moves, Gs (m + 1, 6, 6) the
    suffix Grams of J0 in reference coordinates. 0 when sigma_1 - sqrt(lambda_0) is not
    positive after the rounding allowance; inf when nothing in the box changes J."""
    r = lam.shape[0]
    E = tw.shape[0]
    m1 = Gs.shape[0]
    sq0 = math.sqrt(lam0)
    sig = np.empty(r)
    ee = np.empty(r)
    for k in range(r):
        sig[k] = math.sqrt(max(lam[k] - safety, 0.0))
        gap = sig[k] - sq0
        if gap <= 0.0:
            return 0.0
        ee[k] = 1.0 / math.sqrt(gap)
    # GX[k] = G_k X (6, r) for every suffix, shared by the elements that start there
    GX = np.zeros((m1, 6, r))
    for k in range(m1):
        for i in range(6):
            for j in range(r):
                v = 0.0
                for t in range(6):
                    v += Gs[k, i, t] * xe[t, j]
                GX[k, i, j] = v
    W = np.zeros((r, r))
    Z = np.empty((6, r))
    Q = np.empty((r, r))
    inv_sig = np.empty(r)
    half_ee = np.empty((r, r))
    for i in range(r):
        inv_sig[i] = 1.0 / sig[i]
        for j in range(r):
            half_ee[i, j] = 0.5 * ee[i] * ee[j]
    active = False
    for e in range(E):
        we = weights[e]
        if we <= 0.0 or cannot[e]:
            continue
        active = True
        v0, v1, v2, w0, w1, w2 = tw[e, 0], tw[e, 1], tw[e, 2], tw[e, 3], tw[e, 4], tw[e, 5]
        k = kk[e]
        # Z = D_e J0^T X = ad(eps) G_k X (+ U_e G_0 X)
        for j in range(r):
            a0, a1, a2 = GX[k, 0, j], GX[k, 1, j], GX[k, 2, j]
            c0, c1, c2 = GX[k, 3, j], GX[k, 4, j], GX[k, 5, j]
            Z[0, j] = w1 * a2 - w2 * a1 + v1 * c2 - v2 * c1
            Z[1, j] = w2 * a0 - w0 * a2 + v2 * c0 - v0 * c2
            Z[2, j] = w0 * a1 - w1 * a0 + v0 * c1 - v1 * c0
            Z[3, j] = w1 * c2 - w2 * c1
            Z[4, j] = w2 * c0 - w0 * c2
            Z[5, j] = w0 * c1 - w1 * c0
            if reference == 1:
                g0, g1, g2 = GX[0, 3, j], GX[0, 4, j], GX[0, 5, j]
                Z[0, j] -= v1 * g2 - v2 * g1
                Z[1, j] -= v2 * g0 - v0 * g2
                Z[2, j] -= v0 * g1 - v1 * g0
        # Q = X^T Z = X^T D_e V Sigma (once, r x r); H_e = E sym(Q Sigma^-1) E; W += w_e |H_e|
        for i in range(r):
            for j in range(r):
                v = 0.0
                for t in range(6):
                    v += xe[t, i] * Z[t, j]
                Q[i, j] = v * inv_sig[j]
        for i in range(r):
            for j in range(i, r):
                v = we * abs(Q[i, j] + Q[j, i]) * half_ee[i, j]
                W[i, j] += v
                if j != i:
                    W[j, i] += v
    if not active:
        return math.inf
    lw = np.linalg.eigvalsh(W)[r - 1] * (1.0 + ROUND_W)
    e1 = ee[0] * ee[0]  # the largest e_k^2: sigma_1 is the smallest singular value
    c = 0.5 * e1 * (1.0 + ROUND_W)
    # X, Sigma are computed: X^T J0 V = Sigma up to about eps lambda_max / sigma_1 per entry
    base = ROUND_SVD * max(1.0, lam[r - 1]) / sig[0] * e1
    if base >= 1.0:
        return 0.0
    if lw <= 0.0 and b0 == 0.0 and b1 == 0.0:
        return math.inf
    hi = (1.0 - base) / lw if lw > 0.0 else math.inf
    if not math.isfinite(hi):  # no linear term: the remainder alone
        hi = 1.0
        while hi * hi * (b0 + hi * b1) * c + base < 1.0:
            hi *= 2.0
    lo = 0.0
    for _ in range(BISECT_STEPS):
        s = 0.5 * (lo + hi)
        if s * lw + s * s * (b0 + s * b1) * c + base < 1.0:
            lo = s
        else:
            hi = s
    return lo * SHRINK
