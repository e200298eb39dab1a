"""The scalar bounds C and D' of docs/derivation.md §2.

A certified radius from the gap lambda_1 - lambda_0, the first derivative and a bound on the
second (the D' relaxation, with its bisection check).
"""
from __future__ import annotations

import math

import numpy as np

from singularity_monitor.core.kernels.common import SHRINK, inline, jit

# ----------------------------------------------------------------------------------------------
# Scalar bounds C and D' (docs/derivation.md §2)


@inline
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


@jit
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


@jit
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


@jit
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


@inline
def falsi_update(h: float, t: float, lo: float, phi_lo: float, hi: float, phi_hi: float,
                 best: float) -> tuple:
    """One regula falsi step on phi(h) = s*(h) - h (:func:`bound_dprime`) given t = s*(h) at
    the new point h: h replaces the bracket end of its sign of phi, and best keeps the largest
    certified scale (min(h, s*(h)) is certified for every h). Returns (lo, phi_lo, hi, phi_hi,
    best)."""
    phi = t - h
    if phi >= 0.0:
        lo, phi_lo = h, phi
        if h > best:
            best = h
    else:
        hi, phi_hi = h, phi
        if t > best:
            best = t
    return lo, phi_lo, hi, phi_hi, best


@jit
def bound_dprime(delta: float, L: float, a: float, b0: float, b1: float, bk: np.ndarray,
                 lam: np.ndarray, lam0: float, evals: int) -> float:
    """Bound D' (derivation.md §2): a certified scale, approaching the largest one. As s -> 0 the
    condition becomes s sum w_e |lambda'_e| <= lambda_1 - lambda_0: Theorem 1 (eq. 9) and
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
        lo, phi_lo, hi, phi_hi, best = falsi_update(h, t, lo, phi_lo, hi, phi_hi, best)
    return best * SHRINK


@jit
def bound_dprime_bisect(delta: float, L: float, a: float, b0: float, b1: float, bk: np.ndarray,
                        lam: np.ndarray, lam0: float, steps: int) -> float:
    """Bound D' by bisection on :func:`dprime_holds` (docs/derivation.md §2: left side falls, right
    side grows with s). Returns the largest scale found to pass. A reference for the tests
    (test_certified checks bound_dprime against it); neither the radii nor the box use it
    (they use :func:`bound_dprime` and :func:`element_radii`)."""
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
