"""Compiled kernels of the certified and exact margins (docs/derivation.md §1, §2, §4).

Public entry points (all numba, ``cache=True, nogil=True``):

* :func:`tick_kernel` - one configuration: lambda_min and the first-order margins exactly as
  :func:`singularity_monitor.core.kinematics.margins_kernel` (eq. 9, 11, 14), plus the certified
  radius of every element and the certified scale of the uncertainty box, from one forward
  kinematics and one eigen-decomposition. :func:`tick_batch_kernel` runs it over rows.
* :func:`exact_kernel` - the exact single-error margins of every element (§1).
* :func:`witness_kernel` - the witness search of §4 on the chain with every uncertainty chain
  written in (eq. 6-8, Remark 5.1).

Notation (docs/derivation.md): G = J J^T on the selected rows, eigenvalues lambda_1 <= ... <=
lambda_r, eigenvectors x_k, sigma_k = sqrt(lambda_k), y = J^T x_1. Everything is computed in
*reference coordinates*: the spatial twists for ``reference`` 0, and the tip-relative twists
xi^ = A(p) xi (A = [[I, -hat(p)], [0, I]], so J_ee = A(p) J) for ``reference`` 1.

Derivative of J along an element e with reference twist eps^ = (nu^, omega) (eq. 12, 15 with the
sign erratum of docs/derivation.md §5; the end-effector form is the product rule on J_ee = A(p) J):
  spatial:      D_e = ad(eps) J_dn                          (columns after e, bracket [eps, xi])
  end_effector: D_e = U_e J^ + ad(eps^) J^_dn,  U_e = [[0, -hat(nu^)], [0, 0]]
(the tip velocity nu^ of e adds (omega_c x nu^, 0) to every column; U_e + ad(eps^) =
diag(hat(omega), hat(omega)) rotates the columns after e rigidly). With suffix sums
S_k = sum_{c>=k} y_c xi^_c and G_k = sum_{c>=k} xi^_c xi^_c^T this gives in O(1) per element:
  D_e y = U_e S_0 + ad S_k,   J D_e^T x_1 = G_0 U_e^T x_1 + G_k ad^T x_1,
  lambda'_e = 2 x_1^T D_e y (eq. 11), b_ke = |x_k^T (J D_e^T x_1 + D_e y)| (§2, bound D'),
  ||D_e||_F^2 from G_k by trace identities (||omega x a||^2 = |omega|^2 |a|^2 - (omega.a)^2).
"""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from singularity_monitor.core import kinematics as K

_jit = nb.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
#: Small hot helpers are inlined at the numba level: no call, no reference counting of their
#: array arguments (which cost more than their arithmetic).
_inline = nb.njit(cache=True, nogil=True, fastmath=False, error_model="numpy", inline="always")

#: Rounding allowance on lambda_1 - lambda_0 (relative to max(1, lambda_max)): the eigensolver's
#: backward error is a few ulps of ||G||, so a certificate never relies on the last digits.
SAFETY = 1e-12
#: Rounding allowance on ||D_e||_F^2 relative to (|omega_e|^2 + |nu_e|^2) tr(J J^T).
ROUND_FRO = 1e-14
#: Every certified scale is multiplied by this: a bound that is exact at its boundary (D' at its
#: fixed point, C at its root) must not rely on the last bits of the arithmetic.
SHRINK = 1.0 - 1e-9
#: Evaluations of the D' relaxation per single-element radius and per box (bound_dprime).
SINGLE_EVALS = 5
BOX_EVALS = 12
#: Outcome codes of the box (CERTIFIED.md §4).
CERTIFIED, NOT_CERTIFIED, UNSAFE = 0, 1, 2
#: Box status codes: why a box scale is NaN.
BOX_OK, BOX_NO_CONSTANTS, BOX_OUTSIDE_LIMITS = 0, 1, 2
#: Exact-margin status codes per direction.
EXACT_FOUND, EXACT_NOT_REACHED, EXACT_INSIDE, EXACT_UNRESOLVED, EXACT_TOUCH = 0, 1, 2, 3, 4


# ----------------------------------------------------------------------------------------------
# Scalar bounds C and D' (CERTIFIED.md §2)


@_inline
def bound_c(rho: float, a: float, b0: float, b1: float) -> float:
    """Bound C: the largest s with s a + 1/2 s^2 (b0 + s b1) <= rho, from below.

    Weyl (sigma_min(J + M) >= sigma_min(J) - ||M||_2) with ||M|| <= s a + 1/2 s^2 w^T N w and
    w^T N(s) w <= b0 + s b1 (constants.py). For a fixed b: s_C = 2 rho / (a + sqrt(a^2 + 2 b rho)).
    With b1 > 0 any s_C(b(h)) <= h is certified; a few fixed-point steps approach the root.
    """
    if rho <= 0.0:
        return 0.0
    if a == 0.0 and b0 == 0.0 and b1 == 0.0:
        return math.inf
    s = 2.0 * rho / (a + math.sqrt(a * a + 2.0 * b0 * rho))  # upper bound when b1 > 0
    if b1 == 0.0:
        return s * SHRINK
    best = 0.0
    h = s
    for _ in range(6):
        b = b0 + h * b1
        t = 2.0 * rho / (a + math.sqrt(a * a + 2.0 * b * rho))
        cand = t if t <= h else h
        if cand > best:
            best = cand
        if t >= h:
            break
        h = 0.5 * (h + t)
    return best * SHRINK


@_jit
def dprime_holds(s: float, delta: float, L: float, a: float, b0: float, b1: float,
                 bk: np.ndarray, lam: np.ndarray, lam0: float) -> bool:
    """Bound D' at scale s exactly as docs/derivation.md §2 states it (Schur complement test).

    rem = 1/2 s^2 b(s), m = s a + rem, kappa = m / sigma_2, T = (sigma_max + sigma_1) rem + m^2;
    certified if kappa < 1, (1 - kappa)^2 lambda_k > lambda_0 for k >= 2 and
    delta - s L - 2 sigma_1 rem >= sum_k (s bk_k + T)^2 / ((1 - kappa)^2 lambda_k - lambda_0),
    with delta = lambda_1 - lambda_0 (minus rounding), L = sum w_e |lambda'_e|,
    bk_k = sum_e w_e b_ke, a = sum_e w_e ||D_e||_F.
    """
    r = lam.shape[0]
    sig1 = math.sqrt(max(lam[0], 0.0))
    sigmax = math.sqrt(max(lam[r - 1], 0.0))
    rem = 0.5 * s * s * (b0 + s * b1)
    m = s * a + rem
    left = delta - s * L - 2.0 * sig1 * rem
    if left < 0.0:
        return False
    if r == 1:
        return True
    sig2 = math.sqrt(max(lam[1], 0.0))
    if sig2 <= 0.0:
        return False
    kappa = m / sig2
    if kappa >= 1.0:
        return False
    t = (sigmax + sig1) * rem + m * m
    f = (1.0 - kappa) * (1.0 - kappa)
    right = 0.0
    for k in range(1, r):
        den = f * lam[k] - lam0
        if den <= 0.0:
            return False
        num = s * bk[k] + t
        right += num * num / den
    return left >= right


@_jit
def _dprime_relaxed(h: float, delta: float, L: float, a: float, b: float, bk: np.ndarray,
                    lam: np.ndarray, lam0: float, sig1: float, sig2: float,
                    sigmax: float) -> float:
    """A closed-form s* such that every s <= min(h, s*) passes D' (b = b(h) >= b(s)).

    For s <= h: kappa(s) <= kappa(h), T(s) <= s^2 tau with tau = 1/2 b (sigma_max + sigma_1) +
    (a + 1/2 b h)^2, so the right side is <= s^2 Q, Q = sum_k (bk_k + h tau)^2 / d_k,
    d_k = (1 - kappa(h))^2 lambda_k - lambda_0; D' then follows from
    delta - s L - (sigma_1 b + Q) s^2 >= 0. At s = h every step is an equality, so the fixed
    point s*(h) = h is exactly the largest scale D' certifies. Returns 0 when kappa(h) >= 1 or
    some d_k <= 0 rule h out.
    """
    r = lam.shape[0]
    q = 0.0
    if r > 1:
        if sig2 <= 0.0:
            return 0.0
        kappa = (a * h + 0.5 * b * h * h) / sig2
        if kappa >= 1.0:
            return 0.0
        f = (1.0 - kappa) * (1.0 - kappa)
        tau = 0.5 * b * (sigmax + sig1) + (a + 0.5 * b * h) * (a + 0.5 * b * h)
        for k in range(1, r):
            den = f * lam[k] - lam0
            if den <= 0.0:
                return 0.0
            num = bk[k] + h * tau
            q += num * num / den
    c2 = sig1 * b + q
    return 2.0 * delta / (L + math.sqrt(L * L + 4.0 * c2 * delta))


@_jit
def _dprime_upper(delta: float, L: float, a: float, b0: float, b1: float, lam: np.ndarray,
                  lam0: float, sig1: float, sig2: float) -> float:
    """The upper end of the D' search. Above the root of D''s left side alone (with b = b0 <=
    b(s)) no scale passes D'; the result is that root, capped where kappa reaches 0.9 of its
    limit 1 - sqrt(lambda_0 / lambda_2). The cap is a choice, not a property of D' (it keeps
    d_k away from 0): scales between it and the limit may pass D' but are never returned, so
    the search's result can be below the largest D' scale (safe: smaller)."""
    hi = 2.0 * delta / (L + math.sqrt(L * L + 4.0 * sig1 * b0 * delta))
    if lam.shape[0] > 1:
        if lam[1] <= 0.0:
            return 0.0
        c = 0.9 * (1.0 - math.sqrt(lam0 / lam[1])) * sig2
        if c <= 0.0:
            return 0.0
        bb = b0 + hi * b1 if math.isfinite(hi) else b0
        if a > 0.0 or bb > 0.0:
            sk = 2.0 * c / (a + math.sqrt(a * a + 2.0 * bb * c))
            if sk < hi:
                hi = sk
    return hi


@_jit
def bound_dprime(delta: float, L: float, a: float, b0: float, b1: float, bk: np.ndarray,
                 lam: np.ndarray, lam0: float, evals: int) -> float:
    """Bound D' (docs/derivation.md §2): a certified scale, approaching the largest one. As s -> 0
    the condition becomes s sum w_e |lambda'_e| <= lambda_1 - lambda_0: Theorem 1 (eq. 9) and
    Theorem 2 (eq. 14) for simultaneous errors.

    Every min(h, s*(h)) of :func:`_dprime_relaxed` is certified; s*(h) decreases with h and its
    fixed point is the exact D' scale. s*(0) bounds the fixed point from above, s*(s*(0)) from
    below; regula falsi on phi(h) = s*(h) - h inside that bracket ( ``evals`` evaluations of
    s* in all, >= 2) keeps the best certified value."""
    if delta <= 0.0:
        return 0.0
    r = lam.shape[0]
    sig1 = math.sqrt(max(lam[0], 0.0))
    sig2 = math.sqrt(max(lam[1], 0.0)) if r > 1 else 0.0
    sigmax = math.sqrt(max(lam[r - 1], 0.0))
    hi = _dprime_upper(delta, L, a, b0, b1, lam, lam0, sig1, sig2)
    if not math.isfinite(hi):
        return math.inf  # nothing in J changes (a = L = b = 0, bk = 0)
    if hi <= 0.0:
        return 0.0
    h = min(_dprime_relaxed(0.0, delta, L, a, b0, bk, lam, lam0, sig1, sig2, sigmax), hi)
    t = _dprime_relaxed(h, delta, L, a, b0 + h * b1, bk, lam, lam0, sig1, sig2, sigmax)
    if t >= h:
        return h * SHRINK
    hi, phi_hi = h, t - h
    lo = t
    best = t
    phi_lo = _dprime_relaxed(lo, delta, L, a, b0 + lo * b1, bk, lam, lam0, sig1, sig2,
                             sigmax) - lo
    for _ in range(evals - 3):
        if phi_lo <= 0.0 or hi - lo <= 1e-6 * hi:
            break
        h = lo + phi_lo * (hi - lo) / (phi_lo - phi_hi)
        t = _dprime_relaxed(h, delta, L, a, b0 + h * b1, bk, lam, lam0, sig1, sig2, sigmax)
        phi = t - h
        if phi >= 0.0:
            lo, phi_lo = h, phi
            if h > best:
                best = h
        else:
            hi, phi_hi = h, phi
            if t > best:
                best = t
    return best * SHRINK


@_jit
def bound_dprime_bisect(delta: float, L: float, a: float, b0: float, b1: float, bk: np.ndarray,
                        lam: np.ndarray, lam0: float, steps: int) -> float:
    """Bound D' by bisection on :func:`dprime_holds` (docs/derivation.md §2: left side falls, right
    side grows with s). Returns the largest scale found to pass. A reference for the tests
    (test_certified checks bound_dprime against it); neither the radii nor the box use it
    (they use :func:`bound_dprime` and :func:`_radii`)."""
    if delta <= 0.0:
        return 0.0
    sig1 = math.sqrt(max(lam[0], 0.0))
    hi = 2.0 * delta / (L + math.sqrt(L * L + 4.0 * sig1 * b0 * delta))
    if not math.isfinite(hi):
        return math.inf
    if dprime_holds(hi, delta, L, a, b0, b1, bk, lam, lam0):
        return hi
    lo = 0.0
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if dprime_holds(mid, delta, L, a, b0, b1, bk, lam, lam0):
            lo = mid
        else:
            hi = mid
    return lo


# ----------------------------------------------------------------------------------------------
# The state at one configuration in reference coordinates


@_jit
def _to_reference(jac: np.ndarray, p: np.ndarray, reference: int, out: np.ndarray) -> None:
    """out = A(p) jac for the end-effector reference (nu + omega x p), else a copy."""
    n = jac.shape[1]
    for c in range(n):
        for r in range(6):
            out[r, c] = jac[r, c]
        if reference == 1:
            wx, wy, wz = jac[3, c], jac[4, c], jac[5, c]
            out[0, c] += wy * p[2] - wz * p[1]
            out[1, c] += wz * p[0] - wx * p[2]
            out[2, c] += wx * p[1] - wy * p[0]


@_inline
def _twist_to_reference(g: np.ndarray, p: np.ndarray, reference: int, out: np.ndarray) -> None:
    for r in range(6):
        out[r] = g[r]
    if reference == 1:
        out[0] += g[4] * p[2] - g[5] * p[1]
        out[1] += g[5] * p[0] - g[3] * p[2]
        out[2] += g[3] * p[1] - g[4] * p[0]


@_jit
def _eigen(jh: np.ndarray, rows: np.ndarray, lam: np.ndarray, xe: np.ndarray) -> None:
    """Eigen-decomposition of G = J J^T on the selected rows; xe (6, r): eigenvectors embedded
    in 6-space (zero on unselected rows), ascending eigenvalues in lam."""
    nr = rows.shape[0]
    n = jh.shape[1]
    a = np.empty((nr, nr))
    for i in range(nr):
        for j in range(i, nr):
            s = 0.0
            for c in range(n):
                s += jh[rows[i], c] * jh[rows[j], c]
            a[i, j] = s
            a[j, i] = s
    w, vec = np.linalg.eigh(a)
    for i in range(6):
        for k in range(nr):
            xe[i, k] = 0.0
    for k in range(nr):
        lam[k] = w[k]
        for i in range(nr):
            xe[rows[i], k] = vec[i, k]


@_jit
def _suffixes(jh: np.ndarray, x0: np.ndarray, S: np.ndarray, Gs: np.ndarray,
              A: np.ndarray) -> None:
    """S[k] = sum_{c>=k} y_c xi^_c (y = J^T x_1), Gs[k] = sum_{c>=k} xi^_c xi^_c^T and the
    column-norm sums A[k] = (sum ||nu^_c||^2, sum ||nu^_c|| ||omega_c||, sum ||omega_c||^2)."""
    n = jh.shape[1]
    for r in range(6):
        S[n, r] = 0.0
        for t in range(6):
            Gs[n, r, t] = 0.0
    for t in range(3):
        A[n, t] = 0.0
    for c in range(n - 1, -1, -1):
        y = 0.0
        for r in range(6):
            y += jh[r, c] * x0[r]
        for r in range(6):
            S[c, r] = S[c + 1, r] + y * jh[r, c]
        for r in range(6):
            for t in range(r, 6):
                v = Gs[c + 1, r, t] + jh[r, c] * jh[t, c]
                Gs[c, r, t] = v
                Gs[c, t, r] = v
        nv = math.sqrt(jh[0, c] ** 2 + jh[1, c] ** 2 + jh[2, c] ** 2)
        nw = math.sqrt(jh[3, c] ** 2 + jh[4, c] ** 2 + jh[5, c] ** 2)
        A[c, 0] = A[c + 1, 0] + nv * nv
        A[c, 1] = A[c + 1, 1] + nv * nw
        A[c, 2] = A[c + 1, 2] + nw * nw


@_inline
def _quad3(G: np.ndarray, k: int, i: int, j: int, a0: float, a1: float, a2: float,
           b0: float, b1: float, b2: float) -> float:
    """a^T G[k, i:i+3, j:j+3] b (indices, not a view: no reference counting per call)."""
    return (a0 * (G[k, i, j] * b0 + G[k, i, j + 1] * b1 + G[k, i, j + 2] * b2)
            + a1 * (G[k, i + 1, j] * b0 + G[k, i + 1, j + 1] * b1 + G[k, i + 1, j + 2] * b2)
            + a2 * (G[k, i + 2, j] * b0 + G[k, i + 2, j + 1] * b1 + G[k, i + 2, j + 2] * b2))


@_inline
def _row6(G: np.ndarray, k: int, i: int, p0: float, p1: float, p2: float, p3: float,
          p4: float, p5: float) -> float:
    return (G[k, i, 0] * p0 + G[k, i, 1] * p1 + G[k, i, 2] * p2 + G[k, i, 3] * p3
            + G[k, i, 4] * p4 + G[k, i, 5] * p5)


@_inline
def _row3(G: np.ndarray, k: int, i: int, q3: float, q4: float, q5: float) -> float:
    return G[k, i, 3] * q3 + G[k, i, 4] * q4 + G[k, i, 5] * q5


@_inline
def _element_translation(v0: float, v1: float, v2: float, k: int, reference: int, lin: bool,
                         ang: bool, S: np.ndarray, Gs: np.ndarray, xe: np.ndarray, r: int,
                         bk: np.ndarray, e: int) -> tuple:
    """:func:`_element` for a translation (omega = 0), with the vanishing terms left out.

    spatial: D_e = ad(eps) J_dn with ad(eps) xi = (u x omega_xi, 0); end effector: columns
    after e do not change (the tip moves with them) and every column before e gains
    (omega_c x u, 0): D_e = U_e J^_up. N_ee = 0 (J is affine in e)."""
    x0, x1, x2 = xe[0, 0], xe[1, 0], xe[2, 0]
    # spatial: columns c >= k get (nu x omega_c, 0); end effector: columns c < k get
    # (omega_c x nu, 0) = -(nu x omega_c, 0). The column sums run over that set.
    if reference == 0:
        kk = k
        sg = 1.0
        s3, s4, s5 = S[k, 3], S[k, 4], S[k, 5]
    else:
        kk = 0
        sg = -1.0
        s3, s4, s5 = S[0, 3] - S[k, 3], S[0, 4] - S[k, 4], S[0, 5] - S[k, 5]
    # u = D_e y = sg (nu x S_w, 0)
    u0 = sg * (v1 * s5 - v2 * s4)
    u1 = sg * (v2 * s3 - v0 * s5)
    u2 = sg * (v0 * s4 - v1 * s3)
    # (D_e^T x)_c = sg (nu x omega_c) . x_v = sg omega_c . (x_v x nu): J D_e^T x = sg G [0; q]
    q3 = sg * (x1 * v2 - x2 * v1)
    q4 = sg * (x2 * v0 - x0 * v2)
    q5 = sg * (x0 * v1 - x1 * v0)
    dl = 2.0 * (x0 * u0 + x1 * u1 + x2 * u2)
    bk[e, 0] = abs(0.5 * dl)
    if reference == 0:
        c0 = u0 + _row3(Gs, k, 0, q3, q4, q5)
        c1 = u1 + _row3(Gs, k, 1, q3, q4, q5)
        c2 = u2 + _row3(Gs, k, 2, q3, q4, q5)
        c3 = _row3(Gs, k, 3, q3, q4, q5)
        c4 = _row3(Gs, k, 4, q3, q4, q5)
        c5 = _row3(Gs, k, 5, q3, q4, q5)
    else:
        c0 = u0 + _row3(Gs, 0, 0, q3, q4, q5) - _row3(Gs, k, 0, q3, q4, q5)
        c1 = u1 + _row3(Gs, 0, 1, q3, q4, q5) - _row3(Gs, k, 1, q3, q4, q5)
        c2 = u2 + _row3(Gs, 0, 2, q3, q4, q5) - _row3(Gs, k, 2, q3, q4, q5)
        c3 = _row3(Gs, 0, 3, q3, q4, q5) - _row3(Gs, k, 3, q3, q4, q5)
        c4 = _row3(Gs, 0, 4, q3, q4, q5) - _row3(Gs, k, 4, q3, q4, q5)
        c5 = _row3(Gs, 0, 5, q3, q4, q5) - _row3(Gs, k, 5, q3, q4, q5)
    for j in range(1, r):
        bk[e, j] = abs(xe[0, j] * c0 + xe[1, j] * c1 + xe[2, j] * c2 + xe[3, j] * c3
                    + xe[4, j] * c4 + xe[5, j] * c5)
    fro = 0.0
    if lin:
        vv = v0 * v0 + v1 * v1 + v2 * v2
        tr = Gs[kk, 3, 3] + Gs[kk, 4, 4] + Gs[kk, 5, 5]
        qd = _quad3(Gs, kk, 3, 3, v0, v1, v2, v0, v1, v2)
        if reference == 1:
            tr -= Gs[k, 3, 3] + Gs[k, 4, 4] + Gs[k, 5, 5]
            qd -= _quad3(Gs, k, 3, 3, v0, v1, v2, v0, v1, v2)
        tr0 = (Gs[0, 0, 0] + Gs[0, 1, 1] + Gs[0, 2, 2] + Gs[0, 3, 3] + Gs[0, 4, 4]
               + Gs[0, 5, 5])
        fro = math.sqrt(max(vv * tr - qd + ROUND_FRO * vv * tr0, 0.0)) * (1.0 + 1e-12)
    return dl, fro, 0.0


@_inline
def _element(tw: np.ndarray, e: int, k: int, reference: int, lin: bool, ang: bool,
             S: np.ndarray, Gs: np.ndarray, A: np.ndarray, xe: np.ndarray, r: int,
             bk: np.ndarray) -> tuple:
    """(lambda'_e, ||D_e||_F on the rows, N_ee along e's own path) and bk[e, 1:] = b_ke.

    tw[e]: e's twist in reference coordinates; k: the first chain column e moves. (Rows of 2-D
    arrays are passed as (array, index): a view per element costs more than its arithmetic.)
    N_ee is the configuration-specific second-derivative bound along e alone (docs/derivation.md §3
    bracket bounds
    with the current twist norms): spatial, rotation e through axis distance n_e: the columns
    after e move on circles about e's axis, ||nu_d|| grows by at most 2 n_e, so per column
    lin <= ||nu_d|| + 4 n_e ||omega_d||, ang <= ||omega_d||; end effector: the columns after e
    rotate rigidly in tip-relative coordinates (||xi^_d|| fixed) and the columns before e gain
    omega_d x (omega_e x nu^_e) with ||nu^_e|| fixed. A translation alone has N_ee = 0 (J is
    affine in it, eq. 7 with a prismatic virtual joint).
    """
    v0, v1, v2, w0, w1, w2 = tw[e, 0], tw[e, 1], tw[e, 2], tw[e, 3], tw[e, 4], tw[e, 5]
    if w0 == 0.0 and w1 == 0.0 and w2 == 0.0:
        return _element_translation(v0, v1, v2, k, reference, lin, ang, S, Gs, xe, r, bk, e)
    # u = D_e y = ad S_k (+ U_e S_0)
    s0, s1, s2, s3, s4, s5 = S[k, 0], S[k, 1], S[k, 2], S[k, 3], S[k, 4], S[k, 5]
    u0 = w1 * s2 - w2 * s1 + v1 * s5 - v2 * s4
    u1 = w2 * s0 - w0 * s2 + v2 * s3 - v0 * s5
    u2 = w0 * s1 - w1 * s0 + v0 * s4 - v1 * s3
    u3 = w1 * s5 - w2 * s4
    u4 = w2 * s3 - w0 * s5
    u5 = w0 * s4 - w1 * s3
    x0, x1, x2, x3, x4, x5 = xe[0, 0], xe[1, 0], xe[2, 0], xe[3, 0], xe[4, 0], xe[5, 0]
    # ad^T x = (-omega x x_v, -nu x x_v - omega x x_w)
    p0 = -(w1 * x2 - w2 * x1)
    p1 = -(w2 * x0 - w0 * x2)
    p2 = -(w0 * x1 - w1 * x0)
    p3 = -(v1 * x2 - v2 * x1) - (w1 * x5 - w2 * x4)
    p4 = -(v2 * x0 - v0 * x2) - (w2 * x3 - w0 * x5)
    p5 = -(v0 * x1 - v1 * x0) - (w0 * x4 - w1 * x3)
    if reference == 1:
        # U_e S_0 = (S0_w x nu^, 0);  U_e^T x = (0, nu^ x x_v)
        t3, t4, t5 = S[0, 3], S[0, 4], S[0, 5]
        u0 += t4 * v2 - t5 * v1
        u1 += t5 * v0 - t3 * v2
        u2 += t3 * v1 - t4 * v0
        q3 = v1 * x2 - v2 * x1
        q4 = v2 * x0 - v0 * x2
        q5 = v0 * x1 - v1 * x0
    else:
        q3 = q4 = q5 = 0.0
    dl = 2.0 * (x0 * u0 + x1 * u1 + x2 * u2 + x3 * u3 + x4 * u4 + x5 * u5)
    bk[e, 0] = abs(0.5 * dl)
    # c = u + J D^T x = u + G_k ad^T x + G_0 U^T x
    c0 = u0 + _row6(Gs, k, 0, p0, p1, p2, p3, p4, p5) + _row3(Gs, 0, 0, q3, q4, q5)
    c1 = u1 + _row6(Gs, k, 1, p0, p1, p2, p3, p4, p5) + _row3(Gs, 0, 1, q3, q4, q5)
    c2 = u2 + _row6(Gs, k, 2, p0, p1, p2, p3, p4, p5) + _row3(Gs, 0, 2, q3, q4, q5)
    c3 = u3 + _row6(Gs, k, 3, p0, p1, p2, p3, p4, p5) + _row3(Gs, 0, 3, q3, q4, q5)
    c4 = u4 + _row6(Gs, k, 4, p0, p1, p2, p3, p4, p5) + _row3(Gs, 0, 4, q3, q4, q5)
    c5 = u5 + _row6(Gs, k, 5, p0, p1, p2, p3, p4, p5) + _row3(Gs, 0, 5, q3, q4, q5)
    for j in range(1, r):
        bk[e, j] = abs(xe[0, j] * c0 + xe[1, j] * c1 + xe[2, j] * c2 + xe[3, j] * c3
                    + xe[4, j] * c4 + xe[5, j] * c5)
    # ||D_e||_F^2 on the selected rows, by trace identities on the suffix Grams
    ww = w0 * w0 + w1 * w1 + w2 * w2
    vv = v0 * v0 + v1 * v1 + v2 * v2
    tr_vv = Gs[k, 0, 0] + Gs[k, 1, 1] + Gs[k, 2, 2]
    tr_ww = Gs[k, 3, 3] + Gs[k, 4, 4] + Gs[k, 5, 5]
    fro = 0.0
    if reference == 0:
        if lin:
            # sum ||omega x nu_d + nu x omega_d||^2
            tr_vw = Gs[k, 0, 3] + Gs[k, 1, 4] + Gs[k, 2, 5]
            wv = w0 * v0 + w1 * v1 + w2 * v2
            fro += ww * tr_vv - _quad3(Gs, k, 0, 0, w0, w1, w2, w0, w1, w2)
            fro += 2.0 * (wv * tr_vw - _quad3(Gs, k, 0, 3, v0, v1, v2, w0, w1, w2))
            fro += vv * tr_ww - _quad3(Gs, k, 3, 3, v0, v1, v2, v0, v1, v2)
        if ang:
            fro += ww * tr_ww - _quad3(Gs, k, 3, 3, w0, w1, w2, w0, w1, w2)
    else:
        if lin:
            fro += ww * tr_vv - _quad3(Gs, k, 0, 0, w0, w1, w2, w0, w1, w2)
            up = (Gs[0, 3, 3] + Gs[0, 4, 4] + Gs[0, 5, 5]) - tr_ww
            qa = _quad3(Gs, 0, 3, 3, v0, v1, v2, v0, v1, v2)
            qb = _quad3(Gs, k, 3, 3, v0, v1, v2, v0, v1, v2)
            fro += vv * up - (qa - qb)
        if ang:
            fro += ww * tr_ww - _quad3(Gs, k, 3, 3, w0, w1, w2, w0, w1, w2)
    # The trace identities subtract terms of size (|omega|^2 + |nu|^2) tr G_0: add a rounding
    # allowance of that size, so a small norm never comes out low (or 0).
    fro += ROUND_FRO * (ww + vv) * (Gs[0, 0, 0] + Gs[0, 1, 1] + Gs[0, 2, 2] + Gs[0, 3, 3]
                                    + Gs[0, 4, 4] + Gs[0, 5, 5])
    fro = math.sqrt(max(fro, 0.0)) * (1.0 + 1e-12)
    # N_ee along the path of e alone
    nn = 0.0
    if ww > 0.0:
        W = math.sqrt(ww)
        ne = math.sqrt(vv)
        if reference == 0:
            c1 = ww
            c2 = 4.0 * W * ne
            if lin:
                nn += c1 * c1 * A[k, 0] + 2.0 * c1 * c2 * A[k, 1] + c2 * c2 * A[k, 2]
            if ang:
                nn += c1 * c1 * A[k, 2]
        else:
            if lin:
                nn += ww * ww * A[k, 0] + ww * ne * ne * (A[0, 2] - A[k, 2])
            if ang:
                nn += ww * ww * A[k, 2]
        nn = math.sqrt(max(nn, 0.0)) * (1.0 + 1e-12)
    return dl, fro, nn


@_inline
def _virtual_twist(frames: np.ndarray, fi: int, axis: int, out: np.ndarray) -> None:
    """chi' of virtual joint ``axis`` (tx..rz) at frame index fi (eq. 16, at alpha = 0)."""
    ax = axis % 3
    if axis < 3:
        for r in range(3):
            out[r] = frames[fi, r, ax]
            out[3 + r] = 0.0
    else:
        for r in range(3):
            out[3 + r] = frames[fi, r, ax]
        out[0] = frames[fi, 1, 3] * out[5] - frames[fi, 2, 3] * out[4]
        out[1] = frames[fi, 2, 3] * out[3] - frames[fi, 0, 3] * out[5]
        out[2] = frames[fi, 0, 3] * out[4] - frames[fi, 1, 3] * out[3]


@_jit
def _element_twists(jac: np.ndarray, frames: np.ndarray, locs: np.ndarray, p: np.ndarray,
                    reference: int, tw: np.ndarray, kk: np.ndarray) -> None:
    """Every element's twist in reference coordinates (tw (E, 6)) and the first column it
    moves (kk): joint c -> (xi'_c, c + 1); virtual axis a at frame f -> (chi'_a (eq. 16), f)."""
    m = jac.shape[1]
    for c in range(m):
        for r in range(6):
            tw[c, r] = jac[r, c]
        kk[c] = c + 1
    for li in range(locs.shape[0]):
        fi = locs[li]
        o0, o1, o2 = frames[fi, 0, 3], frames[fi, 1, 3], frames[fi, 2, 3]
        base = m + 6 * li
        for ax in range(3):
            e0, e1, e2 = frames[fi, 0, ax], frames[fi, 1, ax], frames[fi, 2, ax]
            tw[base + ax, 0] = e0
            tw[base + ax, 1] = e1
            tw[base + ax, 2] = e2
            tw[base + ax, 3] = 0.0
            tw[base + ax, 4] = 0.0
            tw[base + ax, 5] = 0.0
            t = base + 3 + ax
            tw[t, 0] = o1 * e2 - o2 * e1
            tw[t, 1] = o2 * e0 - o0 * e2
            tw[t, 2] = o0 * e1 - o1 * e0
            tw[t, 3] = e0
            tw[t, 4] = e1
            tw[t, 5] = e2
        for a in range(6):
            kk[base + a] = fi
    if reference == 1:
        for e in range(tw.shape[0]):
            tw[e, 0] += tw[e, 4] * p[2] - tw[e, 5] * p[1]
            tw[e, 1] += tw[e, 5] * p[0] - tw[e, 3] * p[2]
            tw[e, 2] += tw[e, 3] * p[1] - tw[e, 4] * p[0]


@_inline
def _single_relaxed(h: float, delta: float, L: float, a: float, b: float, b2: float,
                    p0: float, p1: float, spec: np.ndarray) -> float:
    """:func:`_dprime_relaxed` for one element in O(1): the k = 2 term exact, the terms k >= 3
    bounded with the k = 3 denominator, valid because lambda_0 / lambda_k <= lambda_0 /
    lambda_3 for k >= 3: sum_{k>=3} (bk_k + h tau)^2 / (lambda_k ((1 - kappa)^2 - lambda_0 /
    lambda_k)) <= (p0 + 2 h tau p1 + (h tau)^2 p2) / ((1 - kappa)^2 - lambda_0 / lambda_3) with
    p0 = sum bk_k^2 / lambda_k, p1 = sum bk_k / lambda_k, p2 = sum 1 / lambda_k (k >= 3).
    spec = [sigma_1, sigma_2, sigma_max, lambda_2, lambda_0, lambda_0 / lambda_3, p2, r]."""
    sig1, sig2, sigmax, lam2, lam0, mu3, p2 = (spec[0], spec[1], spec[2], spec[3], spec[4],
                                               spec[5], spec[6])
    q = 0.0
    if spec[7] > 1.0:
        kappa = (a * h + 0.5 * b * h * h) / sig2
        if kappa >= 1.0:
            return 0.0
        f = (1.0 - kappa) * (1.0 - kappa)
        den2 = f * lam2 - lam0
        if den2 <= 0.0:
            return 0.0
        ht = h * (0.5 * b * (sigmax + sig1) + (a + 0.5 * b * h) * (a + 0.5 * b * h))
        num = b2 + ht
        q = num * num / den2
        if spec[7] > 2.0:
            den3 = f - mu3
            if den3 <= 0.0:
                return 0.0
            q += (p0 + ht * (2.0 * p1 + ht * p2)) / den3
    c2 = sig1 * b + q
    return 2.0 * delta / (L + math.sqrt(L * L + 4.0 * c2 * delta))


@_inline
def _single_radius(delta: float, rho: float, spec: np.ndarray, inv: np.ndarray, dl: float,
                   fro: float, nn: float, bk: np.ndarray) -> float:
    """max(bound C, bound D') for one element alone (w = its unit vector), docs/derivation.md §2.

    D' by :func:`_single_relaxed` and regula falsi as in :func:`bound_dprime` (5 evaluations);
    skipped when C already reaches D''s upper bound. inv[k] = 1 / lambda_k (k >= 3)."""
    sc = bound_c(rho, fro, nn, 0.0)
    L = abs(dl)
    sig1 = spec[0]
    hi = 2.0 * delta / (L + math.sqrt(L * L + 4.0 * sig1 * nn * delta))
    if spec[7] > 1.0:
        c = spec[8]  # 0.9 (1 - sqrt(lambda_0 / lambda_2)) sigma_2
        if c <= 0.0:
            return sc
        if fro > 0.0 or nn > 0.0:
            sk = 2.0 * c / (fro + math.sqrt(fro * fro + 2.0 * nn * c))
            if sk < hi:
                hi = sk
    if not math.isfinite(hi):
        return math.inf if sc == math.inf or (fro == 0.0 and nn == 0.0) else sc
    if sc >= hi:
        return sc
    r = bk.shape[0]
    b2 = bk[1] if r > 1 else 0.0
    p0 = 0.0
    p1 = 0.0
    for k in range(2, r):
        p0 += bk[k] * bk[k] * inv[k]
        p1 += bk[k] * inv[k]
    h = min(_single_relaxed(0.0, delta, L, fro, nn, b2, p0, p1, spec), hi)
    t = _single_relaxed(h, delta, L, fro, nn, b2, p0, p1, spec)
    if t >= h:
        return sc if sc >= h * SHRINK else h * SHRINK
    lo, best, phi_hi = t, t, t - h
    hi = h
    phi_lo = _single_relaxed(lo, delta, L, fro, nn, b2, p0, p1, spec) - lo
    for _ in range(SINGLE_EVALS - 3):
        if phi_lo <= 0.0 or hi - lo <= 1e-6 * hi:
            break
        h = lo + phi_lo * (hi - lo) / (phi_lo - phi_hi)
        t = _single_relaxed(h, delta, L, fro, nn, b2, p0, p1, spec)
        phi = t - h
        if phi >= 0.0:
            lo, phi_lo = h, phi
            if h > best:
                best = h
        else:
            hi, phi_hi = h, phi
            if t > best:
                best = t
    return sc if sc >= best * SHRINK else best * SHRINK


@_inline
def _relaxed_lane(h: float, delta: float, L: float, a: float, nn: float, b2: float, p0: float,
                  p1: float, sig1: float, inv_sig2: float, sigmax: float, lam2: float,
                  lam0: float, mu3: float, p2: float, r: int) -> float:
    """:func:`_single_relaxed` without branches on the data (selects only), for the
    vectorised element loops of :func:`_radii`; the two quotients of Q share one division
    (den2 and den3 are both > 0 where the result is used)."""
    kappa = (a * h + 0.5 * nn * h * h) * inv_sig2 if r > 1 else 0.0
    f = (1.0 - kappa) * (1.0 - kappa)
    den2 = f * lam2 - lam0
    den3 = f - mu3
    ht = h * (0.5 * nn * (sigmax + sig1) + (a + 0.5 * nn * h) * (a + 0.5 * nn * h))
    num = b2 + ht
    q = 0.0
    if r > 2:
        q = (num * num * den3 + (p0 + ht * (2.0 * p1 + ht * p2)) * den2) / (den2 * den3)
    elif r > 1:
        q = num * num / den2
    c2 = sig1 * nn + q
    s = 2.0 * delta / (L + math.sqrt(L * L + 4.0 * c2 * delta))
    ok = (kappa < 1.0) and (den2 > 0.0 or r < 2) and (den3 > 0.0 or r < 3)
    return s if ok else 0.0


@_jit
def _radii(delta: float, rho: float, spec: np.ndarray, inv: np.ndarray, skip: np.ndarray,
           dl: np.ndarray, fro: np.ndarray, nn: np.ndarray, bk: np.ndarray,
           radius: np.ndarray, work: np.ndarray) -> None:
    """max(bound C, bound D') of every element alone (docs/derivation.md §2), as
    :func:`_single_radius` computes it for one, in loops over the elements whose bodies have
    no data-dependent branches (so they vectorise): C; D''s upper bound hi; h0 = min(s*(0),
    hi) (above the D' fixed point), t = s*(h0) (certified), then SINGLE_EVALS - 3 regula falsi
    steps on phi(h) = s*(h) - h in [t, h0]. skip[e]: leave radius[e] alone."""
    E = dl.shape[0]
    r = int(spec[7])
    sig1, sig2, sigmax, lam2, lam0, mu3, p2, capk = (spec[0], spec[1], spec[2], spec[3],
                                                     spec[4], spec[5], spec[6], spec[8])
    inv_sig2 = 1.0 / sig2 if sig2 > 0.0 else math.inf
    L = work[0]
    C = work[1]
    hi = work[2]
    b2 = work[3]
    p0 = work[4]
    p1 = work[5]
    lo = work[6]
    plo = work[7]
    phi = work[8]
    best = work[9]
    for e in range(E):
        a = fro[e]
        n_ = nn[e]
        L[e] = abs(dl[e])
        C[e] = 2.0 * rho / (a + math.sqrt(a * a + 2.0 * n_ * rho))
        u = 2.0 * delta / (L[e] + math.sqrt(L[e] * L[e] + 4.0 * sig1 * n_ * delta))
        sk = 2.0 * capk / (a + math.sqrt(a * a + 2.0 * n_ * capk)) if r > 1 else math.inf
        hi[e] = min(u, sk)
        b2[e] = bk[e, 1] if r > 1 else 0.0
        s0 = 0.0
        s1 = 0.0
        for k in range(2, r):
            s0 += bk[e, k] * bk[e, k] * inv[k]
            s1 += bk[e, k] * inv[k]
        p0[e] = s0
        p1[e] = s1
    for e in range(E):  # h0 = min(s*(0), hi): the fixed point lies below it
        v = _relaxed_lane(0.0, delta, L[e], fro[e], nn[e], b2[e], p0[e], p1[e], sig1,
                          inv_sig2, sigmax, lam2, lam0, mu3, p2, r)
        hi[e] = min(v, hi[e])
    for e in range(E):  # t = s*(h0) is certified; s*(h0) >= h0 means h0 itself is
        t = _relaxed_lane(hi[e], delta, L[e], fro[e], nn[e], b2[e], p0[e], p1[e], sig1,
                          inv_sig2, sigmax, lam2, lam0, mu3, p2, r)
        done = t >= hi[e]
        best[e] = hi[e] if done else t
        lo[e] = hi[e] if done else t
        phi[e] = 0.0 if done else t - hi[e]
    for e in range(E):
        v = _relaxed_lane(lo[e], delta, L[e], fro[e], nn[e], b2[e], p0[e], p1[e], sig1,
                          inv_sig2, sigmax, lam2, lam0, mu3, p2, r)
        plo[e] = v - lo[e]
    for _ in range(SINGLE_EVALS - 3):
        for e in range(E):
            go = plo[e] > 0.0 and phi[e] < 0.0 and hi[e] - lo[e] > 1e-6 * hi[e]
            den = plo[e] - phi[e]
            h = lo[e] + plo[e] * (hi[e] - lo[e]) / den if go else lo[e]
            t = _relaxed_lane(h, delta, L[e], fro[e], nn[e], b2[e], p0[e], p1[e], sig1, inv_sig2,
                              sigmax, lam2, lam0, mu3, p2, r)
            ph = t - h
            up = go and ph >= 0.0
            down = go and ph < 0.0
            cand = h if up else (t if down else 0.0)
            best[e] = max(best[e], cand)
            lo[e] = h if up else lo[e]
            plo[e] = ph if up else plo[e]
            hi[e] = h if down else hi[e]
            phi[e] = ph if down else phi[e]
    for e in range(E):
        if skip[e]:
            continue
        a, n_ = fro[e], nn[e]
        if a == 0.0 and n_ == 0.0 and L[e] == 0.0:
            radius[e] = math.inf  # nothing in J moves with e here
            continue
        d = best[e] if math.isfinite(best[e]) else 0.0
        radius[e] = (C[e] if C[e] >= d else d) * SHRINK


@_jit
def _spectrum(lam: np.ndarray, lam0: float, spec: np.ndarray, inv: np.ndarray) -> None:
    """The per-tick constants of :func:`_single_radius` (see :func:`_single_relaxed`)."""
    r = lam.shape[0]
    spec[0] = math.sqrt(max(lam[0], 0.0))
    spec[1] = math.sqrt(max(lam[1], 0.0)) if r > 1 else 0.0
    spec[2] = math.sqrt(max(lam[r - 1], 0.0))
    spec[3] = lam[1] if r > 1 else 0.0
    spec[4] = lam0
    spec[5] = lam0 / lam[2] if r > 2 and lam[2] > 0.0 else 1.0
    p2 = 0.0
    for k in range(r):
        inv[k] = 0.0
    for k in range(2, r):
        inv[k] = 1.0 / lam[k] if lam[k] > 0.0 else math.inf
        p2 += inv[k]
    spec[6] = p2
    spec[7] = float(r)
    spec[8] = 0.9 * (1.0 - math.sqrt(lam0 / lam[1])) * spec[1] if r > 1 and lam[1] > 0.0 else 0.0


def pack_certified(weights: np.ndarray, cannot: np.ndarray, b0: float, b1: float,
                   box_static: int, reach: np.ndarray) -> np.ndarray:
    """The ``cert`` argument of :func:`tick_kernel`:
    [b0, b1, box status, weights (E), cannot (E, 1.0 = cannot change J), limit (n)]: limit
    is max |position| of each prismatic joint in metres, the unit of q (ChainConstants.limit,
    not the scaled ChainConstants.reach), inf for other joints."""
    return np.ascontiguousarray(np.concatenate([
        [float(b0), float(b1), float(box_static)], np.asarray(weights, dtype=float),
        np.asarray(cannot, dtype=float), np.asarray(reach, dtype=float)]))


# ----------------------------------------------------------------------------------------------
# The per-tick kernel


@_jit
def tick_kernel(q: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray, reference: int,
                lam0: float, locs: np.ndarray, cert: np.ndarray, eig_out: np.ndarray,
                dcol: np.ndarray, mcol: np.ndarray, dloc: np.ndarray, mloc: np.ndarray,
                radius: np.ndarray, lamprime: np.ndarray, box: np.ndarray) -> int:
    """Margins (as margins_kernel) + certified radii + box scale for one configuration.

    Elements e (MarginModel order): the n real joints, then 6 virtual joints per entry of locs.
    cert: the static certified inputs packed by :func:`pack_certified` (one array: fewer
    arguments to dispatch per tick): the box weights w (E,), which elements provably cannot
    change J (radius inf outside the region), b0, b1 with w^T N(s) w <= b0 + s b1
    (constants.py), the box status (BOX_OK or BOX_NO_CONSTANTS) and the limit (max |position|
    in metres, like q) of every prismatic joint that the box constants assume (inf for other
    joints).
    Outputs: radius (E,) certified radii (0 inside the region); lamprime (E,) lambda'_e with x_1
    (the witness corner's signs; pass an empty array to skip it); box = [scale, scale_C,
    scale_D', status].
    Returns the multiplicity of lambda_min (as margins_kernel).
    """
    m = q.shape[0]
    E = m + 6 * locs.shape[0]
    b0, b1, box_static = cert[0], cert[1], int(cert[2])
    weights = cert[3:3 + E]
    cannot = cert[3 + E:3 + 2 * E] != 0.0
    reach = cert[3 + 2 * E:3 + 2 * E + m]
    nr = rows.shape[0]
    nl = locs.shape[0]
    jac = np.empty((6, m))
    frames = np.empty((m + 1, 4, 4))
    tip = np.empty((4, 4))
    K.poe_kernel(q, twists, frames0, tip0, prismatic, jac, frames, tip)
    p = np.empty(3)
    for i in range(3):
        p[i] = tip[i, 3]
    jh = np.empty((6, m))
    _to_reference(jac, p, reference, jh)
    lam = np.empty(nr)
    xe = np.empty((6, nr))
    _eigen(jh, rows, lam, xe)
    for i in range(nr):
        eig_out[i] = lam[i]
    lam_min = lam[0]
    scale = max(1.0, abs(lam[nr - 1]))

    # --- first-order margins, exactly as kinematics.margins_kernel (eq. 9, 11, 14) ---
    mult = 1
    while mult < nr and lam[mult] - lam_min <= K.REPEATED_TOL * scale:
        mult += 1
    zero_tol = K.DLAMBDA_TOL * scale
    xf = np.zeros((6, mult))
    for b in range(mult):
        for i in range(6):
            xf[i, b] = xe[i, b]
    xt = xf.copy()
    if reference == 1:
        for b in range(mult):
            xt[3, b] += p[1] * xf[2, b] - p[2] * xf[1, b]
            xt[4, b] += p[2] * xf[0, b] - p[0] * xf[2, b]
            xt[5, b] += p[0] * xf[1, b] - p[1] * xf[0, b]
    suffix = np.zeros((m + 1, 6, mult))
    for c in range(m - 1, -1, -1):
        for b in range(mult):
            y = 0.0
            if real[c]:
                for r in range(6):
                    y += jac[r, c] * xt[r, b]
            for r in range(6):
                suffix[c, r, b] = suffix[c + 1, r, b] + y * jac[r, c]
    mbuf = np.empty((mult, mult))
    g = np.empty(6)
    for c in range(m):
        for r in range(6):
            g[r] = jac[r, c]
        right, left = K._generator(g, suffix, c + 1, xt, xf, p, reference, mult, mbuf)
        dcol[c] = right
        mcol[c] = K._margin(lam_min, lam0, right, left, zero_tol)
    for li in range(nl):
        fi = locs[li]
        for k in range(6):
            _virtual_twist(frames, fi, k, g)
            right, left = K._generator(g, suffix, fi, xt, xf, p, reference, mult, mbuf)
            dloc[li, k] = right
            mloc[li, k] = K._margin(lam_min, lam0, right, left, zero_tol)

    # --- certified radii (CERTIFIED.md §2) ---
    delta = lam_min - lam0 - SAFETY * scale
    lin = False
    ang = False
    for i in range(nr):
        if rows[i] < 3:
            lin = True
        else:
            ang = True
    keep_lp = lamprime.shape[0] > 0  # an empty lamprime: the caller does not want it
    if lam0 <= 0.0:
        # D = {0 <= lambda < 0} is empty: nothing can enter it
        for e in range(E):
            radius[e] = math.inf
            if keep_lp:
                lamprime[e] = 0.0
        box[0] = math.inf
        box[1] = math.inf
        box[2] = math.inf
        box[3] = BOX_OK
        return mult
    if delta <= 0.0:
        for e in range(E):
            radius[e] = 0.0
            if keep_lp:
                lamprime[e] = 0.0
        box[0] = 0.0
        box[1] = 0.0
        box[2] = 0.0
        box[3] = BOX_OK
        return mult
    S = np.empty((m + 1, 6))
    Gs = np.empty((m + 1, 6, 6))
    A = np.empty((m + 1, 3))
    x0 = np.empty(6)
    for i in range(6):
        x0[i] = xe[i, 0]
    _suffixes(jh, x0, S, Gs, A)
    bk = np.empty((E, nr))
    spec = np.empty(9)
    inv = np.empty(nr)
    _spectrum(lam, lam0, spec, inv)
    rho = math.sqrt(lam0 + delta) - math.sqrt(lam0)
    fro_e = np.empty(E)
    nn_e = np.empty(E)
    dl_e = np.empty(E)
    tw = np.empty((E, 6))
    kk = np.empty(E, dtype=np.int64)
    _element_twists(jac, frames, locs, p, reference, tw, kk)
    for e in range(E):
        if cannot[e]:
            radius[e] = math.inf
            dl_e[e] = 0.0
            fro_e[e] = 0.0
            nn_e[e] = 0.0
            for j in range(nr):
                bk[e, j] = 0.0
            continue
        dl, fro, nn = _element(tw, e, kk[e], reference, lin, ang, S, Gs, A, xe, nr, bk)
        dl_e[e] = dl
        fro_e[e] = fro
        nn_e[e] = nn
    if keep_lp:
        for e in range(E):
            lamprime[e] = dl_e[e]
    _radii(delta, rho, spec, inv, cannot, dl_e, fro_e, nn_e, bk, radius, np.empty((10, E)))
    box_bk = np.zeros(nr)
    box_L = 0.0
    box_a = 0.0
    for e in range(E):
        we = weights[e]
        if we > 0.0 and not cannot[e]:
            box_L += we * abs(dl_e[e])
            box_a += we * fro_e[e]
            for j in range(1, nr):
                box_bk[j] += we * bk[e, j]

    # --- the uncertainty box (CERTIFIED.md §2, §4) ---
    status = box_static
    if status == BOX_OK:
        for c in range(m):
            if prismatic[c] and abs(q[c]) > reach[c]:
                status = BOX_OUTSIDE_LIMITS
    if status != BOX_OK:
        box[0] = math.nan
        box[1] = math.nan
        box[2] = math.nan
    else:
        sc = bound_c(rho, box_a, b0, b1)
        sd = bound_dprime(delta, box_L, box_a, b0, b1, box_bk, lam, lam0, BOX_EVALS)
        box[0] = sc if sc >= sd else sd
        box[1] = sc
        box[2] = sd
    box[3] = status
    return mult


@nb.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def tick_batch_kernel(qs: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                      prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray, reference: int,
                      lam0: float, locs: np.ndarray, cert: np.ndarray, eig_out: np.ndarray,
                      dcol: np.ndarray, mcol: np.ndarray, dloc: np.ndarray, mloc: np.ndarray,
                      radius: np.ndarray, lamprime: np.ndarray, box: np.ndarray,
                      mult: np.ndarray) -> None:
    """:func:`tick_kernel` over the rows of qs (N, n); outputs gain a leading N axis."""
    for i in nb.prange(qs.shape[0]):
        mult[i] = tick_kernel(qs[i], twists, frames0, tip0, prismatic, real, rows, reference,
                              lam0, locs, cert, eig_out[i], dcol[i], mcol[i], dloc[i],
                              mloc[i], radius[i], lamprime[i], box[i])


# ----------------------------------------------------------------------------------------------
# Exact single-error margins (CERTIFIED.md §1)


@_jit
def _path_point(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool,
                d: float, reference: int, jh: np.ndarray, gh: np.ndarray) -> None:
    """J and e's twist in reference coordinates after moving element e alone by d.

    Columns before e are unchanged, the columns from k on become Ad(exp(eps d)) xi' and the tip
    p -> exp(eps d) p (docs/derivation.md §1: J(d) = [J_before, Ad J_after]); e's own spatial twist
    is unchanged (exp(eps d) fixes it)."""
    n = J0.shape[1]
    e = np.empty((4, 4))
    K._exp_twist(g[:3], g[3:], translation, d, e)
    p = np.empty(3)
    for i in range(3):
        p[i] = e[i, 0] * p0[0] + e[i, 1] * p0[1] + e[i, 2] * p0[2] + e[i, 3]
    for c in range(n):
        if c < k:
            for r in range(6):
                jh[r, c] = J0[r, c]
        else:
            # Ad_(R,t) (nu, omega) = (R nu + t x R omega, R omega)
            for i in range(3):
                jh[3 + i, c] = e[i, 0] * J0[3, c] + e[i, 1] * J0[4, c] + e[i, 2] * J0[5, c]
                jh[i, c] = e[i, 0] * J0[0, c] + e[i, 1] * J0[1, c] + e[i, 2] * J0[2, c]
            t0, t1, t2 = e[0, 3], e[1, 3], e[2, 3]
            a0, a1, a2 = jh[3, c], jh[4, c], jh[5, c]
            jh[0, c] += t1 * a2 - t2 * a1
            jh[1, c] += t2 * a0 - t0 * a2
            jh[2, c] += t0 * a1 - t1 * a0
        if reference == 1:
            wx, wy, wz = jh[3, c], jh[4, c], jh[5, c]
            jh[0, c] += wy * p[2] - wz * p[1]
            jh[1, c] += wz * p[0] - wx * p[2]
            jh[2, c] += wx * p[1] - wy * p[0]
    _twist_to_reference(g, p, reference, gh)


@_jit
def _point(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool, d: float,
           reference: int, rows: np.ndarray, lin: bool, ang: bool, lam0: float,
           jh: np.ndarray, gh: np.ndarray, lam: np.ndarray, xe: np.ndarray, S: np.ndarray,
           Gs: np.ndarray, A: np.ndarray, x0: np.ndarray, bk: np.ndarray) -> tuple:
    """(lambda_1 - lambda_0, certified radius around d for e alone, lambda'_e, scale) at d."""
    nr = rows.shape[0]
    _path_point(J0, p0, g, k, translation, d, reference, jh, gh)
    _eigen(jh, rows, lam, xe)
    scale = max(1.0, abs(lam[nr - 1]))
    f = lam[0] - lam0
    delta = f - SAFETY * scale
    if delta <= 0.0:
        return f, 0.0, 0.0, scale
    for i in range(6):
        x0[i] = xe[i, 0]
    _suffixes(jh, x0, S, Gs, A)
    tw = gh.reshape(1, 6)
    bk2 = bk.reshape(1, nr)
    dl, fro, nn = _element(tw, 0, k, reference, lin, ang, S, Gs, A, xe, nr, bk2)
    spec = np.empty(9)
    inv = np.empty(nr)
    _spectrum(lam, lam0, spec, inv)
    rho = math.sqrt(lam0 + delta) - math.sqrt(lam0)
    return f, _single_radius(delta, rho, spec, inv, dl, fro, nn, bk), dl, scale


@_jit
def _lambda_at(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool,
               d: float, reference: int, rows: np.ndarray, jh: np.ndarray,
               gh: np.ndarray) -> float:
    """lambda_min(G(d)) alone (probes and the polish)."""
    _path_point(J0, p0, g, k, translation, d, reference, jh, gh)
    nr = rows.shape[0]
    n = jh.shape[1]
    a = np.empty((nr, nr))
    for i in range(nr):
        for j in range(i, nr):
            s = 0.0
            for c in range(n):
                s += jh[rows[i], c] * jh[rows[j], c]
            a[i, j] = s
            a[j, i] = s
    return np.linalg.eigvalsh(a)[0]


@_jit
def _det_shifted(jh: np.ndarray, rows: np.ndarray, lam0: float) -> float:
    """det(G - lambda_0 I) on the selected rows, by elimination with partial pivoting."""
    nr = rows.shape[0]
    n = jh.shape[1]
    a = np.empty((nr, nr))
    for i in range(nr):
        for j in range(i, nr):
            s = 0.0
            for c in range(n):
                s += jh[rows[i], c] * jh[rows[j], c]
            a[i, j] = s
            a[j, i] = s
        a[i, i] -= lam0
    det = 1.0
    for col in range(nr):
        piv = col
        big = abs(a[col, col])
        for r in range(col + 1, nr):
            if abs(a[r, col]) > big:
                big = abs(a[r, col])
                piv = r
        if big == 0.0:
            return 0.0
        if piv != col:
            for t in range(nr):
                tmp = a[col, t]
                a[col, t] = a[piv, t]
                a[piv, t] = tmp
            det = -det
        d = a[col, col]
        det *= d
        for r in range(col + 1, nr):
            fct = a[r, col] / d
            for t in range(col + 1, nr):
                a[r, t] -= fct * a[col, t]
    return det


@_jit
def _f_direct(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool,
              d: float, reference: int, rows: np.ndarray, lam0: float, jh: np.ndarray,
              gh: np.ndarray) -> float:
    """f(d) = det(G(d) - lambda_0 I) moving element e alone by d."""
    _path_point(J0, p0, g, k, translation, d, reference, jh, gh)
    return _det_shifted(jh, rows, lam0)


@_jit
def _taylor_step(t: np.ndarray, J: int, rem: float, hbar: float, hmax: float) -> float:
    """A step h with f(x + h') > 0 for all 0 <= h' <= h, from the Taylor coefficients
    t_j = f^(j)(x) / j! along the search direction (t_0 > 0) and a remainder bound
    |f(x + h) - sum_j t_j h^j| <= rem h^(J+1).

    phi(h) = t_0 + t_1 h - sum_{j>=2} |t_j| h^j - rem h^(J+1) is concave, so phi(h) > 0 at one h
    holds on all of [0, h]. For h <= hbar the subtracted part is <= Q(hbar) h^2, which gives the
    closed-form root h* of t_0 + t_1 h - Q h^2; min(hbar, h*) is certified for every hbar.
    """
    best = 0.0
    for _ in range(5):
        q = rem * hbar ** (J - 1)
        pw = 1.0
        for j in range(2, J + 1):
            q += abs(t[j]) * pw
            pw *= hbar
        if q <= 0.0:
            hs = math.inf if t[1] >= 0.0 else t[0] / -t[1]
        else:
            hs = (t[1] + math.sqrt(t[1] * t[1] + 4.0 * q * t[0])) / (2.0 * q)
        if hs >= hbar:
            if hbar > best:
                best = hbar
            if hbar >= hmax:
                break
            hbar = min(2.0 * hbar, hmax)
        else:
            if hs > best:
                best = hs
            hbar = 0.5 * (hs + hbar)
    return best


@_jit
def _trig_taylor(a: np.ndarray, b: np.ndarray, x: float, J: int, sign: float,
                 t: np.ndarray) -> None:
    """t_j = (sign d/dx)^j f(x) / j! of f(x) = sum_k a_k cos kx + b_k sin kx."""
    D = a.shape[0] - 1
    for j in range(J + 1):
        t[j] = 0.0
    for kk in range(D + 1):
        c = math.cos(kk * x)
        s = math.sin(kk * x)
        # derivatives of a cos + b sin: (a c + b s), k(-a s + b c), k^2 (-a c - b s), ...
        u = a[kk] * c + b[kk] * s
        v = -a[kk] * s + b[kk] * c
        fk = 1.0
        for j in range(J + 1):
            ph = j % 4
            val = u if ph == 0 else (v if ph == 1 else (-u if ph == 2 else -v))
            t[j] += fk * val
            fk *= kk * sign
    fact = 1.0
    for j in range(1, J + 1):
        fact *= j
        t[j] /= fact


@_jit
def _poly_taylor(c: np.ndarray, u: float, sign: float, t: np.ndarray) -> None:
    """t_j = (sign d/du)^j f(u) / j! of f(u) = sum_i c_i u^i (exact Taylor shift)."""
    D = c.shape[0] - 1
    for j in range(D + 1):
        s = 0.0
        binom = 1.0  # C(i, j) for i = j, j+1, ...
        pw = 1.0
        for i in range(j, D + 1):
            s += c[i] * binom * pw
            binom = binom * (i + 1) / (i + 1 - j)
            pw *= u
        t[j] = s * sign ** j


@_jit
def _exact_direction_certified(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int,
                               translation: bool, sign: float, reference: int,
                               rows: np.ndarray, lam0: float, rng: float, tol: float,
                               maxit: int, start: float) -> tuple:
    """Fallback: step by the certified radius of e alone (max(C, D'), docs/derivation.md §2) at the
    current point, from ``start`` on; it rules out a crossing within it and is >= g / K_e (§1)
    since ||D_e|| <= K_e. Returns (margin, status, steps)."""
    n = J0.shape[1]
    nr = rows.shape[0]
    lin = False
    ang = False
    for i in range(nr):
        if rows[i] < 3:
            lin = True
        else:
            ang = True
    jh = np.empty((6, n))
    gh = np.empty(6)
    lam = np.empty(nr)
    xe = np.empty((6, nr))
    S = np.empty((n + 1, 6))
    Gs = np.empty((n + 1, 6, 6))
    A = np.empty((n + 1, 3))
    x0 = np.empty(6)
    bk = np.empty(nr)
    pos = start  # [0, start] is already known to hold no crossing
    f, h, _, _ = _point(J0, p0, g, k, translation, sign * pos, reference, rows, lin, ang, lam0,
                        jh, gh, lam, xe, S, Gs, A, x0, bk)
    if f < 0.0:
        return pos, EXACT_FOUND, 1
    for it in range(maxit):
        if pos + h >= rng:
            return math.inf, EXACT_NOT_REACHED, it + 1
        if h < 0.25 * tol:
            probe = min(pos + 0.5 * tol, rng)
            fp = _lambda_at(J0, p0, g, k, translation, sign * probe, reference, rows, jh,
                            gh) - lam0
            if fp < 0.0:
                val = pos + f * (probe - pos) / (f - fp) if f > 0.0 else pos
                return val, EXACT_FOUND, it + 1
            if h <= 0.0:
                return pos, EXACT_TOUCH, it + 1
        pos = pos + h
        f, h, _, _ = _point(J0, p0, g, k, translation, sign * pos, reference, rows, lin, ang,
                            lam0, jh, gh, lam, xe, S, Gs, A, x0, bk)
        if f < 0.0:  # only by rounding at a crossing
            return pos, EXACT_FOUND, it + 1
    return math.nan, EXACT_UNRESOLVED, maxit


#: Taylor order of the trig-polynomial stepping (the remainder is bounded from the coefficients).
TAYLOR_ORDER = 4


@_jit
def exact_element(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool,
                  reference: int, rows: np.ndarray, lam0: float, rng: float, tol: float,
                  maxit: int, out: np.ndarray, status: np.ndarray, steps: np.ndarray) -> None:
    """Exact margin of one element in both directions (docs/derivation.md §1).

    J0 (6, n): spatial Jacobian of the real columns; p0: tip position; g: e's spatial twist
    (unit omega, or omega = 0 for a translation); k: first column e moves; lambda_min(J0) must
    be >= lambda_0 (the caller handles the inside of the region).

    Moving e alone, J(d) = A + B cos d + C sin d for a rotation (exp(d ad) = I + sin d ad +
    (1 - cos d) ad^2 for a unit zero-pitch twist; the tip, hence A(p(d)), moves the same way)
    and J(d) = A + B d for a translation. So f(d) = det(G(d) - lambda_0 I) is a trigonometric
    polynomial of degree <= 2r (an algebraic one of degree 2r), known exactly from 4r + 1
    samples (2r + 1 Chebyshev samples on [-rng, rng]). Before the first crossing every
    eigenvalue exceeds lambda_0, so f > 0 there and the first crossing is f's first root.
    From a point with f > 0, :func:`_taylor_step` gives a step with no root inside (Taylor of
    order 4 with the remainder sum_k k^5 |c_k| / 5!; exact for the algebraic case), so no dip is
    ever skipped, however narrow. A step below tol / 4 triggers a probe at + tol / 2; the
    bracket is confirmed on the direct determinant and polished by regula falsi on it. If the
    interpolant disagrees with two direct checks, or a bracket fails the direct test, that
    direction falls back to :func:`_exact_direction_certified`.
    out[0] (+), out[1] (-): the margin, inf when not reached within rng.
    """
    n = J0.shape[1]
    nr = rows.shape[0]
    jh = np.empty((6, n))
    gh = np.empty(6)
    D = 2 * nr
    trig = not translation
    coef_a = np.zeros(D + 1)
    coef_b = np.zeros(D + 1)
    scale = 0.0
    if trig:
        M = 2 * D + 1
        vals = np.empty(M)
        for j in range(M):
            vals[j] = _f_direct(J0, p0, g, k, translation, 2.0 * math.pi * j / M, reference,
                                rows, lam0, jh, gh)
            scale = max(scale, abs(vals[j]))
        for kk in range(D + 1):
            sa = 0.0
            sb = 0.0
            for j in range(M):
                x = 2.0 * math.pi * j / M
                sa += vals[j] * math.cos(kk * x)
                sb += vals[j] * math.sin(kk * x)
            coef_a[kk] = (1.0 if kk == 0 else 2.0) * sa / M
            coef_b[kk] = 2.0 * sb / M
        J = TAYLOR_ORDER
        rem = 0.0
        for kk in range(D + 1):
            rem += float(kk) ** (J + 1) * math.sqrt(coef_a[kk] ** 2 + coef_b[kk] ** 2)
        fact = 1.0
        for j in range(1, J + 2):
            fact *= j
        rem /= fact
        unit = 1.0
    else:
        # Chebyshev samples -> Chebyshev coefficients -> monomial coefficients in u = d / rng
        M = D + 1
        vals = np.empty(M)
        for j in range(M):
            u = math.cos(math.pi * (j + 0.5) / M)
            vals[j] = _f_direct(J0, p0, g, k, translation, rng * u, reference, rows, lam0,
                                jh, gh)
            scale = max(scale, abs(vals[j]))
        cheb = np.empty(M)
        for kk in range(M):
            s = 0.0
            for j in range(M):
                s += vals[j] * math.cos(kk * math.pi * (j + 0.5) / M)
            cheb[kk] = (1.0 if kk == 0 else 2.0) * s / M
        tkm = np.zeros(M)
        tk = np.zeros(M)
        tkm[0] = 1.0  # T_0
        for i in range(M):
            coef_a[i] = cheb[0] * tkm[i]
        if M > 1:
            tk[1] = 1.0  # T_1
            for i in range(M):
                coef_a[i] += cheb[1] * tk[i]
        for kk in range(2, M):
            tn = np.zeros(M)
            for i in range(M):
                tn[i] = -tkm[i] + (2.0 * tk[i - 1] if i > 0 else 0.0)
            for i in range(M):
                coef_a[i] += cheb[kk] * tn[i]
            tkm = tk
            tk = tn
        J = D
        rem = 0.0
        unit = rng
    # two direct checks of the interpolant (a wrong degree assumption would show here)
    ok = scale > 0.0
    t = np.empty(D + 1)
    for x in (0.3719, -0.8123):
        d = x * (math.pi if trig else rng)
        if trig:
            _trig_taylor(coef_a, coef_b, d, 0, 1.0, t)
        else:
            _poly_taylor(coef_a, d / rng, 1.0, t)
        fd = _f_direct(J0, p0, g, k, translation, d, reference, rows, lam0, jh, gh)
        if abs(t[0] - fd) > 1e-9 * scale:
            ok = False
    touch = 1e-13 * scale
    tol_u = tol / unit
    hmax = rng / unit
    for side in range(2):
        sign = 1.0 if side == 0 else -1.0
        done = False
        steps[side] = 0
        pos = 0.0
        if ok:
            hbar = 0.25 * hmax
            for it in range(maxit):
                steps[side] = it + 1
                if trig:
                    _trig_taylor(coef_a, coef_b, sign * pos, J, sign, t)
                else:
                    _poly_taylor(coef_a, sign * pos, sign, t)
                if t[0] <= touch:
                    # f within rounding of 0: a touch if lambda_min itself is at lambda_0,
                    # else the polynomial has run out of digits: certified steps from here
                    lm = _lambda_at(J0, p0, g, k, translation, sign * pos * unit, reference,
                                    rows, jh, gh)
                    if lm - lam0 <= SAFETY * max(1.0, lam0):
                        out[side] = pos * unit
                        status[side] = EXACT_TOUCH
                        done = True
                    break
                h = _taylor_step(t, J, rem, hbar, hmax)
                if pos + h >= hmax:
                    out[side] = math.inf
                    status[side] = EXACT_NOT_REACHED
                    done = True
                    break
                if h < 0.25 * tol_u:
                    probe = min(pos + 0.5 * tol_u, hmax)
                    lo_d, hi_d = sign * pos * unit, sign * probe * unit
                    fl = _f_direct(J0, p0, g, k, translation, lo_d, reference, rows, lam0,
                                   jh, gh)
                    fh = _f_direct(J0, p0, g, k, translation, hi_d, reference, rows, lam0,
                                   jh, gh)
                    if fh <= 0.0 < fl:
                        out[side] = (pos + fl * (probe - pos) / (fl - fh)) * unit
                        status[side] = EXACT_FOUND
                        done = True
                        break
                    if fh <= 0.0 or fl <= 0.0:
                        break  # interpolant and direct values disagree: fall back
                hbar = max(2.0 * h, 4.0 * tol_u)
                pos += h
        if not done:
            start = pos * unit if ok else 0.0
            val, st, sp = _exact_direction_certified(J0, p0, g, k, translation, sign, reference,
                                                     rows, lam0, rng, tol, maxit, start)
            out[side] = val
            status[side] = st
            steps[side] += sp


@_jit
def exact_kernel(q: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                 prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray, reference: int,
                 lam0: float, locs: np.ndarray, which: np.ndarray, range_rot: float,
                 range_trans: float, tol: float, maxit: int, plus: np.ndarray,
                 minus: np.ndarray, status: np.ndarray, steps: np.ndarray) -> None:
    """Exact margins of the elements (MarginModel order) with which[e] set; status/steps (E, 2).

    An element that cannot change J needs no special case: D_e = 0 and N_ee = 0 make its
    certified radius inf, so the first step leaves the range (not reached)."""
    m = q.shape[0]
    nl = locs.shape[0]
    jac = np.empty((6, m))
    frames = np.empty((m + 1, 4, 4))
    tip = np.empty((4, 4))
    K.poe_kernel(q, twists, frames0, tip0, prismatic, jac, frames, tip)
    p0 = np.empty(3)
    for i in range(3):
        p0[i] = tip[i, 3]
    g = np.empty(6)
    out = np.empty(2)
    st = np.empty(2, dtype=np.int64)
    sp = np.empty(2, dtype=np.int64)
    lam_min = _lambda_at(jac, p0, jac[:, 0].copy(), m, False, 0.0, reference, rows,
                         np.empty((6, m)), np.empty(6))
    for e in range(m + 6 * nl):
        if not which[e]:
            continue
        if lam0 <= 0.0 or lam_min < lam0:
            v = math.inf if lam0 <= 0.0 else 0.0
            code = EXACT_NOT_REACHED if lam0 <= 0.0 else EXACT_INSIDE
            plus[e] = v
            minus[e] = v
            status[e, 0] = code
            status[e, 1] = code
            steps[e, 0] = 0
            steps[e, 1] = 0
            continue
        if e < m:
            for r in range(6):
                g[r] = jac[r, e]
            k = e + 1
            translation = prismatic[e]
        else:
            li = (e - m) // 6
            ax = (e - m) % 6
            _virtual_twist(frames, locs[li], ax, g)
            k = locs[li]
            translation = ax < 3
        rng = range_trans if translation else range_rot
        exact_element(jac, p0, g, k, translation, reference, rows, lam0, rng, tol, maxit, out,
                      st, sp)
        plus[e] = out[0]
        minus[e] = out[1]
        status[e, 0] = st[0]
        status[e, 1] = st[1]
        steps[e, 0] = sp[0]
        steps[e, 1] = sp[1]


@_jit
def exact_columns_kernel(x: np.ndarray, twists: np.ndarray, frames0: np.ndarray,
                         tip0: np.ndarray, prismatic: np.ndarray, real: np.ndarray,
                         rows: np.ndarray, reference: int, lam0: float, cols: np.ndarray,
                         ranges: np.ndarray, tol: float, maxit: int, plus: np.ndarray,
                         minus: np.ndarray, status: np.ndarray, steps: np.ndarray) -> None:
    """Exact margins of chain columns ``cols`` (real or virtual) of a chain at x, e.g. the
    virtual joints of an augmented chain (eq. 16) at a non-zero geometry error alpha."""
    m = x.shape[0]
    jac = np.empty((6, m))
    frames = np.empty((m + 1, 4, 4))
    tip = np.empty((4, 4))
    K.poe_kernel(x, twists, frames0, tip0, prismatic, jac, frames, tip)
    nreal = 0
    for c in range(m):
        if real[c]:
            nreal += 1
    J0 = np.empty((6, nreal))
    before = np.empty(m + 1, dtype=np.int64)  # real columns before column c
    j = 0
    for c in range(m):
        before[c] = j
        if real[c]:
            for r in range(6):
                J0[r, j] = jac[r, c]
            j += 1
    p0 = np.empty(3)
    for i in range(3):
        p0[i] = tip[i, 3]
    g = np.empty(6)
    out = np.empty(2)
    st = np.empty(2, dtype=np.int64)
    sp = np.empty(2, dtype=np.int64)
    lam_min = _lambda_at(J0, p0, J0[:, 0].copy(), nreal, False, 0.0, reference, rows,
                         np.empty((6, nreal)), np.empty(6))
    for i in range(cols.shape[0]):
        c = cols[i]
        if lam0 <= 0.0 or lam_min < lam0:
            v = math.inf if lam0 <= 0.0 else 0.0
            code = EXACT_NOT_REACHED if lam0 <= 0.0 else EXACT_INSIDE
            plus[i] = v
            minus[i] = v
            status[i, 0] = code
            status[i, 1] = code
            steps[i, 0] = 0
            steps[i, 1] = 0
            continue
        for r in range(6):
            g[r] = jac[r, c]
        k = before[c] + 1 if real[c] else before[c]
        exact_element(J0, p0, g, k, prismatic[c], reference, rows, lam0, ranges[i], tol, maxit,
                      out, st, sp)
        plus[i] = out[0]
        minus[i] = out[1]
        status[i, 0] = st[0]
        status[i, 1] = st[1]
        steps[i, 0] = sp[0]
        steps[i, 1] = sp[1]


# ----------------------------------------------------------------------------------------------
# Witness search (CERTIFIED.md §4)


@_jit
def _aug_lambda(x: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray, reference: int,
                lam0: float, eig: np.ndarray, dcol: np.ndarray, mcol: np.ndarray) -> float:
    """lambda_min and its right derivative in every column of the augmented chain at x."""
    none = np.zeros(0, dtype=np.int64)
    e6 = np.empty((0, 6))
    K.margins_kernel(x, twists, frames0, tip0, prismatic, real, rows, reference, lam0, none,
                     eig, dcol, mcol, e6, e6)
    return eig[0]


@_jit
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
    best = _aug_lambda(xt, twists, frames0, tip0, prismatic, real, rows, reference, lam0, eig,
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
        val = _aug_lambda(xt, twists, frames0, tip0, prismatic, real, rows, reference, lam0,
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


# ----------------------------------------------------------------------------------------------
# Inspection (tests, benchmarks): the per-element quantities the bounds use


@_jit
def element_kernel(q: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                   prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray, reference: int,
                   locs: np.ndarray, lam: np.ndarray, xe: np.ndarray, dl: np.ndarray,
                   fro: np.ndarray, nn: np.ndarray, bk: np.ndarray, twist: np.ndarray) -> None:
    """Per element at q: lambda'_e (dl), ||D_e||_F on the rows (fro), N_ee along e alone (nn),
    b_ke (bk (E, r), column 0 = |lambda'_e| / 2) and e's reference twist (twist (E, 6));
    lam / xe: the eigen-decomposition used (xe embedded in 6-space)."""
    m = q.shape[0]
    nr = rows.shape[0]
    nl = locs.shape[0]
    jac = np.empty((6, m))
    frames = np.empty((m + 1, 4, 4))
    tip = np.empty((4, 4))
    K.poe_kernel(q, twists, frames0, tip0, prismatic, jac, frames, tip)
    p = np.empty(3)
    for i in range(3):
        p[i] = tip[i, 3]
    jh = np.empty((6, m))
    _to_reference(jac, p, reference, jh)
    _eigen(jh, rows, lam, xe)
    lin = False
    ang = False
    for i in range(nr):
        if rows[i] < 3:
            lin = True
        else:
            ang = True
    S = np.empty((m + 1, 6))
    Gs = np.empty((m + 1, 6, 6))
    A = np.empty((m + 1, 3))
    x0 = np.empty(6)
    for i in range(6):
        x0[i] = xe[i, 0]
    _suffixes(jh, x0, S, Gs, A)
    tw = np.empty((m + 6 * nl, 6))
    kk = np.empty(m + 6 * nl, dtype=np.int64)
    _element_twists(jac, frames, locs, p, reference, tw, kk)
    for e in range(m + 6 * nl):
        dl[e], fro[e], nn[e] = _element(tw, e, kk[e], reference, lin, ang, S, Gs, A, xe, nr, bk)
        for r in range(6):
            twist[e, r] = tw[e, r]


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) the certified kernels now, as
    kinematics.warm_up does for the margins kernel: a node calls it before rclpy.init."""
    twists = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 1.0], [0.0, -0.5, 0.0, 0.0, 0.0, 1.0]])
    frames0 = np.repeat(np.eye(4)[None], 2, axis=0)
    frames0[1, 0, 3] = 0.5
    tip0 = np.eye(4)
    tip0[0, 3] = 1.0
    prismatic = np.zeros(2, dtype=np.bool_)
    real = np.ones(2, dtype=np.bool_)
    rows = np.array([0, 1, 5], dtype=np.int64)
    locs = np.array([1], dtype=np.int64)
    E = 8
    q = np.array([0.1, 0.7])
    args = (twists, frames0, tip0, prismatic, real, rows, 0, 0.01, locs,
            pack_certified(np.full(E, 0.01), np.zeros(E, dtype=np.bool_), 0.1, 0.0, BOX_OK,
                           np.full(2, np.inf)))
    tick_kernel(q, *args, np.empty(3), np.empty(2), np.empty(2), np.empty((1, 6)),
                np.empty((1, 6)), np.empty(E), np.empty(E), np.empty(4))
    tick_batch_kernel(q[None], *args, np.empty((1, 3)), np.empty((1, 2)), np.empty((1, 2)),
                      np.empty((1, 1, 6)), np.empty((1, 1, 6)), np.empty((1, E)),
                      np.empty((1, 0)), np.empty((1, 4)), np.empty(1, dtype=np.int64))
    exact_kernel(q, twists, frames0, tip0, prismatic, real, rows, 0, 0.01, locs,
                 np.ones(E, dtype=np.bool_), math.pi, 1.0, 1e-10, 100, np.empty(E),
                 np.empty(E), np.empty((E, 2), dtype=np.int64), np.empty((E, 2), dtype=np.int64))
    # the monitor's slow thread: the witness search on the chain itself taken as augmented
    cols = np.arange(2, dtype=np.int64)
    witness_kernel(q, cols, cols, twists, frames0, tip0, prismatic, real, rows, 0, 0.01,
                   np.full(2, 0.1), np.ones(2), 2, np.empty(2))
