"""The certified single-element radii and the spectrum terms they use (docs/derivation.md §2): per
element max(bound C, bound D') from the element terms of :mod:`.element_terms`."""
from __future__ import annotations

import math

import numpy as np

from singularity_monitor.core.kernels.bounds import bound_c, falsi_update
from singularity_monitor.core.kernels.common import SHRINK, SINGLE_EVALS, inline, jit


@inline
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


@inline
def single_radius(delta: float, rho: float, spec: np.ndarray, inv: np.ndarray, dl: float,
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
        lo, phi_lo, hi, phi_hi, best = falsi_update(h, t, lo, phi_lo, hi, phi_hi, best)
    return sc if sc >= best * SHRINK else best * SHRINK


@inline
def _relaxed_lane(h: float, delta: float, L: float, a: float, nn: float, b2: float, p0: float,
                  p1: float, sig1: float, inv_sig2: float, sigmax: float, lam2: float,
                  lam0: float, mu3: float, p2: float, r: int) -> float:
    """:func:`_single_relaxed` without branches on the data (selects only), for the
    vectorised element loops of :func:`element_radii`; the two quotients of Q share one division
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


@jit
def element_radii(delta: float, rho: float, spec: np.ndarray, inv: np.ndarray, skip: np.ndarray,
           dl: np.ndarray, fro: np.ndarray, nn: np.ndarray, bk: np.ndarray,
           radius: np.ndarray, work: np.ndarray) -> None:
    """max(bound C, bound D') of every element alone (docs/derivation.md §2), as
    :func:`single_radius` computes it for one, in loops over the elements whose bodies have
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


@jit
def spectrum(lam: np.ndarray, lam0: float, spec: np.ndarray, inv: np.ndarray) -> None:
    """The per-tick constants of :func:`single_radius` (see :func:`_single_relaxed`)."""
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


@inline
def unpack_certified(cert: np.ndarray, m: int, E: int) -> tuple:
    """The parts of :func:`pack_certified`'s array for m joints and E elements: (b0, b1, box
    status, weights (E,), cannot (E,) as booleans, limit (m,))."""
    weights = cert[3:3 + E]
    cannot = cert[3 + E:3 + 2 * E] != 0.0
    limit = cert[3 + 2 * E:3 + 2 * E + m]
    return cert[0], cert[1], int(cert[2]), weights, cannot, limit
