"""Exact single-error margins by certified stepping (docs/derivation.md §1): Taylor steps with a
rigorous remainder on det(J J^T - lambda_0 I) along one element, polished on the real kinematics,
with the certified radius of §2 as the step of last resort. :func:`exact_kernel` runs every
element of a configuration, :func:`exact_columns_kernel` given columns of a chain."""
from __future__ import annotations

import math

import numpy as np

from singularity_monitor.core import kinematics
from singularity_monitor.core.kernels.common import (
    EXACT_FOUND,
    EXACT_INSIDE,
    EXACT_NOT_REACHED,
    EXACT_TOUCH,
    EXACT_UNRESOLVED,
    SAFETY,
    inline,
    jit,
)
from singularity_monitor.core.kernels.element_terms import (
    eigen,
    element,
    element_twist,
    row_kinds,
    suffixes,
    twist_to_reference,
)
from singularity_monitor.core.kernels.radii import single_radius, spectrum

# ----------------------------------------------------------------------------------------------
# Exact single-error margins (docs/derivation.md §1)


@jit
def _path_point(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool,
                d: float, reference: int, jh: np.ndarray, gh: np.ndarray) -> None:
    """J and e's twist in reference coordinates after moving element e alone by d.

    Columns before e are unchanged, the columns from k on become Ad(exp(eps d)) xi' and the tip
    p -> exp(eps d) p (derivation.md §1: J(d) = [J_before, Ad J_after]); e's own spatial twist is
    unchanged (exp(eps d) fixes it)."""
    n = J0.shape[1]
    e = np.empty((4, 4))
    kinematics._exp_twist(g[:3], g[3:], translation, d, e)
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
    twist_to_reference(g, p, reference, gh)


@jit
def _point(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool, d: float,
           reference: int, rows: np.ndarray, lin: bool, ang: bool, lam0: float,
           jh: np.ndarray, gh: np.ndarray, lam: np.ndarray, xe: np.ndarray, S: np.ndarray,
           Gs: np.ndarray, A: np.ndarray, x0: np.ndarray, bk: np.ndarray) -> tuple:
    """(lambda_1 - lambda_0, certified radius around d for e alone, lambda'_e, scale) at d."""
    nr = rows.shape[0]
    _path_point(J0, p0, g, k, translation, d, reference, jh, gh)
    eigen(jh, rows, lam, xe)
    scale = max(1.0, abs(lam[nr - 1]))
    f = lam[0] - lam0
    delta = f - SAFETY * scale
    if delta <= 0.0:
        return f, 0.0, 0.0, scale
    for i in range(6):
        x0[i] = xe[i, 0]
    suffixes(jh, x0, S, Gs, A)
    tw = gh.reshape(1, 6)
    bk2 = bk.reshape(1, nr)
    dl, fro, nn = element(tw, 0, k, reference, lin, ang, S, Gs, A, xe, nr, bk2)
    spec = np.empty(9)
    inv = np.empty(nr)
    spectrum(lam, lam0, spec, inv)
    rho = math.sqrt(lam0 + delta) - math.sqrt(lam0)
    return f, single_radius(delta, rho, spec, inv, dl, fro, nn, bk), dl, scale


@jit
def lambda_at(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool,
               d: float, reference: int, rows: np.ndarray, jh: np.ndarray,
               gh: np.ndarray) -> float:
    """lambda_min(G(d)) alone (probes and the polish)."""
    _path_point(J0, p0, g, k, translation, d, reference, jh, gh)
    nr = rows.shape[0]
    a = np.empty((nr, nr))
    kinematics.gram(jh, rows, a)
    return np.linalg.eigvalsh(a)[0]


@jit
def lambda_min_at(J0: np.ndarray, p0: np.ndarray, reference: int, rows: np.ndarray) -> float:
    """lambda_min(G) of J0 itself: :func:`lambda_at` with no column moved (k = n, d = 0)."""
    n = J0.shape[1]
    # np.bool_: no literal argument, no second compile (element_terms.row_kinds)
    return lambda_at(J0, p0, J0[:, 0].copy(), n, np.bool_(False), 0.0, reference, rows,
                     np.empty((6, n)), np.empty(6))


@jit
def _det_shifted(jh: np.ndarray, rows: np.ndarray, lam0: float) -> float:
    """det(G - lambda_0 I) on the selected rows, by elimination with partial pivoting."""
    nr = rows.shape[0]
    a = np.empty((nr, nr))
    kinematics.gram(jh, rows, a)
    for i in range(nr):
        a[i, i] -= lam0
    return lu_det(a, nr)


@jit
def lu_det(a: np.ndarray, nr: int) -> float:
    """det by elimination with partial pivoting (destroys a)."""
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


@jit
def f_direct(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool,
             d: float, reference: int, rows: np.ndarray, lam0: float, jh: np.ndarray,
              gh: np.ndarray) -> float:
    """f(d) = det(G(d) - lambda_0 I) moving element e alone by d."""
    _path_point(J0, p0, g, k, translation, d, reference, jh, gh)
    return _det_shifted(jh, rows, lam0)


@jit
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


@jit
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


@jit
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


@jit
def exact_direction_certified(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int,
                               translation: bool, sign: float, reference: int,
                               rows: np.ndarray, lam0: float, rng: float, tol: float,
                               maxit: int, start: float) -> tuple:
    """Fallback: step by the certified radius of e alone (max(C, D'), docs/derivation.md §2) at the
    current point, from ``start`` on; it rules out a crossing within it and is >= g / K_e (§1)
    since ||D_e|| <= K_e. Returns (margin, status, steps)."""
    n = J0.shape[1]
    nr = rows.shape[0]
    lin, ang = row_kinds(rows)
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
            fp = lambda_at(J0, p0, g, k, translation, sign * probe, reference, rows, jh,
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


@jit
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
    direction falls back to :func:`exact_direction_certified`.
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
            vals[j] = f_direct(J0, p0, g, k, translation, 2.0 * math.pi * j / M, reference,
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
            vals[j] = f_direct(J0, p0, g, k, translation, rng * u, reference, rows, lam0,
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
            _trig_taylor(coef_a, coef_b, d, np.int64(0), 1.0, t)  # np.int64: no literal
        else:
            _poly_taylor(coef_a, d / rng, 1.0, t)
        fd = f_direct(J0, p0, g, k, translation, d, reference, rows, lam0, jh, gh)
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
                    lm = lambda_at(J0, p0, g, k, translation, sign * pos * unit, reference,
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
                    fl = f_direct(J0, p0, g, k, translation, lo_d, reference, rows, lam0,
                                   jh, gh)
                    fh = f_direct(J0, p0, g, k, translation, hi_d, reference, rows, lam0,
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
            val, st, sp = exact_direction_certified(J0, p0, g, k, translation, sign, reference,
                                                     rows, lam0, rng, tol, maxit, start)
            out[side] = val
            status[side] = st
            steps[side] += sp


@inline
def _no_search(i: int, lam0: float, plus: np.ndarray, minus: np.ndarray, status: np.ndarray,
               steps: np.ndarray) -> None:
    """Row i of the outputs where no search is needed: inf, not reached, with lambda_0 <= 0
    (the region is empty); else 0, inside (lambda_min < lambda_0 at the configuration)."""
    v = math.inf if lam0 <= 0.0 else 0.0
    code = EXACT_NOT_REACHED if lam0 <= 0.0 else EXACT_INSIDE
    plus[i] = v
    minus[i] = v
    status[i, 0] = code
    status[i, 1] = code
    steps[i, 0] = 0
    steps[i, 1] = 0


@inline
def _store(i: int, out: np.ndarray, st: np.ndarray, sp: np.ndarray, plus: np.ndarray,
           minus: np.ndarray, status: np.ndarray, steps: np.ndarray) -> None:
    """Both directions of :func:`exact_element` (out, st, sp) into row i of the outputs."""
    plus[i] = out[0]
    minus[i] = out[1]
    status[i, 0] = st[0]
    status[i, 1] = st[1]
    steps[i, 0] = sp[0]
    steps[i, 1] = sp[1]


@jit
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
    jac, frames, p0 = kinematics.forward_state(q, twists, frames0, tip0, prismatic)
    g = np.empty(6)
    out = np.empty(2)
    st = np.empty(2, dtype=np.int64)
    sp = np.empty(2, dtype=np.int64)
    lam_min = lambda_min_at(jac, p0, reference, rows)
    for e in range(m + 6 * nl):
        if not which[e]:
            continue
        if lam0 <= 0.0 or lam_min < lam0:
            _no_search(e, lam0, plus, minus, status, steps)
            continue
        k, translation = element_twist(e, m, jac, frames, locs, prismatic, g)
        rng = range_trans if translation else range_rot
        exact_element(jac, p0, g, k, translation, reference, rows, lam0, rng, tol, maxit, out,
                      st, sp)
        _store(e, out, st, sp, plus, minus, status, steps)


@jit
def exact_columns_kernel(x: np.ndarray, twists: np.ndarray, frames0: np.ndarray,
                         tip0: np.ndarray, prismatic: np.ndarray, real: np.ndarray,
                         rows: np.ndarray, reference: int, lam0: float, cols: np.ndarray,
                         ranges: np.ndarray, tol: float, maxit: int, plus: np.ndarray,
                         minus: np.ndarray, status: np.ndarray, steps: np.ndarray) -> None:
    """Exact margins of chain columns ``cols`` (real or virtual) of a chain at x, e.g. the
    virtual joints of an augmented chain (eq. 16) at a non-zero geometry error alpha."""
    m = x.shape[0]
    jac, _, p0 = kinematics.forward_state(x, twists, frames0, tip0, prismatic)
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
    g = np.empty(6)
    out = np.empty(2)
    st = np.empty(2, dtype=np.int64)
    sp = np.empty(2, dtype=np.int64)
    lam_min = lambda_min_at(J0, p0, reference, rows)
    for i in range(cols.shape[0]):
        c = cols[i]
        if lam0 <= 0.0 or lam_min < lam0:
            _no_search(i, lam0, plus, minus, status, steps)
            continue
        for r in range(6):
            g[r] = jac[r, c]
        k = before[c] + 1 if real[c] else before[c]
        exact_element(J0, p0, g, k, prismatic[c], reference, rows, lam0, ranges[i], tol, maxit,
                      out, st, sp)
        _store(i, out, st, sp, plus, minus, status, steps)
