"""Exact single-element margins from the degree-4 structure of det(J J^T - lambda_0 I)
(docs/certified.md §1-2), with a certified enclosure [lo, hi] of each first crossing.

Moving element e alone by d, J(d) = J0 + sin d B + (1 - cos d) C (rotation) or J0 + d B
(translation) column by column (docs/certified.md §1, the table in :func:`element_matrices`),
and p(d) = det(G(d) - lambda_0 I) is a trigonometric polynomial / polynomial of degree <= 4.
Outside the region p > 0 up to the first crossing, where it vanishes: the exact margin each way
is p's first root (docs/derivation.md §1).

* Rotation: nine equispaced samples give p's nine trigonometric coefficients exactly; with
  t = tan(d/2), P(t) = (1 + t^2)^4 p(d) is a degree-8 polynomial, searched on t in [0, 1]
  (d in [0, pi/2]) and on s = 1/t in [0, 1] (d in [pi/2, pi]), t -> -t for the other way.
* Translation: searched on pieces [0, L], [L, 2L], [2L, 4L], ... of [0, R], each interpolated
  from five Chebyshev samples *on that piece*. Interpolating over the whole of [-R, R] (the
  stepping search's way) made values near d ~ 1 m rounding noise relative to p(+-R) at R = 1000:
  the root of issue 16. Per piece the error allowance is relative to the piece's own samples.

Every sample carries a rigorous error bound E(d) (:func:`sample_det`); it is carried through
the coefficients to the Bernstein coefficients (``e``), so an excluded interval certainly holds
no crossing and ``lo`` is a certified lower bound; ``hi`` is a point where the interpolant is
certainly negative (lambda_min < lambda_0 there). The consistency check (one direct determinant
on the real kinematics against the interpolant) sends the element to the stepping search
(:mod:`.exact_stepping`) if it ever disagrees.
"""
from __future__ import annotations

import math

import numpy as np

from singularity_monitor.core.kernels.bernstein import AMBIGUOUS, ISOLATED, first_root, polish
from singularity_monitor.core.kernels.common import (
    EXACT_FOUND,
    EXACT_NOT_REACHED,
    EXACT_TOUCH,
    inline,
    jit,
)
from singularity_monitor.core.kernels.exact_stepping import f_direct, lu_det
from singularity_monitor.core.kernels.trig_tables import (
    CHEB_NODES_4,
    MONO_TO_BERN_8,
    ROT_ANGLES,
    ROT_COS,
    ROT_SIN,
    TAN_ABS,
    TAN_POLY,
    VAL_TO_BERN_4,
)

_U = 2.0 ** -53
#: Subdivision stops below this width of a piece's parameter (then: a touch).
XTOL = 1e-12
#: The consistency check's point (rotations: rad; translations: fraction of the first piece).
CHECK_ANGLE = 1.2345
CHECK_FRACTION = 0.618
#: First translation piece, in the kernels' length unit; the next ones double.
FIRST_PIECE = 1.0


@inline
def _cross_into(a0: float, a1: float, a2: float, b0: float, b1: float, b2: float,
                out: np.ndarray, r: int, c: int) -> None:
    """out[r:r+3, c] = a x b."""
    out[r, c] = a1 * b2 - a2 * b1
    out[r + 1, c] = a2 * b0 - a0 * b2
    out[r + 2, c] = a0 * b1 - a1 * b0


@jit
def element_matrices(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool,
                     reference: int, Jr: np.ndarray, B: np.ndarray, C: np.ndarray) -> None:
    """J0 in the reference (Jr) and the columns B, C of J(d) = Jr + sin d B + (1 - cos d) C
    (translation: Jr + d B, C = 0), all (6, n), from the spatial J0, tip p0 and e's spatial
    twist g = (v, w) moving the columns c >= k (docs/certified.md §1's table)."""
    n = J0.shape[1]
    v0, v1, v2, w0, w1, w2 = g[0], g[1], g[2], g[3], g[4], g[5]
    # the tip's path: p(d) = p0 + sin d a1 + (1 - cos d) a2 (rotation), p0 + d v (translation)
    a1 = np.empty(3)
    a2 = np.empty(3)
    a1[0] = v0 + w1 * p0[2] - w2 * p0[1]
    a1[1] = v1 + w2 * p0[0] - w0 * p0[2]
    a1[2] = v2 + w0 * p0[1] - w1 * p0[0]
    a2[0] = w1 * a1[2] - w2 * a1[1]
    a2[1] = w2 * a1[0] - w0 * a1[2]
    a2[2] = w0 * a1[1] - w1 * a1[0]
    for c in range(n):
        for r in range(6):
            Jr[r, c] = J0[r, c]
            B[r, c] = 0.0
            C[r, c] = 0.0
        if reference == 1:  # tip velocity: nu + omega x p0
            Jr[0, c] += J0[4, c] * p0[2] - J0[5, c] * p0[1]
            Jr[1, c] += J0[5, c] * p0[0] - J0[3, c] * p0[2]
            Jr[2, c] += J0[3, c] * p0[1] - J0[4, c] * p0[0]
        ox, oy, oz = J0[3, c], J0[4, c], J0[5, c]
        if translation:
            if c >= k and reference == 0:    # nu + d v x omega
                _cross_into(v0, v1, v2, ox, oy, oz, B, 0, c)
            elif c < k and reference == 1:   # omega x (p0 + d v)
                _cross_into(ox, oy, oz, v0, v1, v2, B, 0, c)
        elif c >= k:
            if reference == 0:  # B = [g, xi], C = [g, B]
                nx, ny, nz = J0[0, c], J0[1, c], J0[2, c]
                _cross_into(w0, w1, w2, nx, ny, nz, B, 0, c)
                B[0, c] -= oy * v2 - oz * v1
                B[1, c] -= oz * v0 - ox * v2
                B[2, c] -= ox * v1 - oy * v0
                _cross_into(w0, w1, w2, ox, oy, oz, B, 3, c)
                _cross_into(w0, w1, w2, B[0, c], B[1, c], B[2, c], C, 0, c)
                C[0, c] -= B[4, c] * v2 - B[5, c] * v1
                C[1, c] -= B[5, c] * v0 - B[3, c] * v2
                C[2, c] -= B[3, c] * v1 - B[4, c] * v0
                _cross_into(w0, w1, w2, B[3, c], B[4, c], B[5, c], C, 3, c)
            else:  # the columns rotate rigidly: B = w x J, C = w x B (both halves)
                for h in range(2):
                    _cross_into(w0, w1, w2, Jr[3 * h, c], Jr[3 * h + 1, c], Jr[3 * h + 2, c],
                                B, 3 * h, c)
                    _cross_into(w0, w1, w2, B[3 * h, c], B[3 * h + 1, c], B[3 * h + 2, c],
                                C, 3 * h, c)
        elif reference == 1:  # before e: omega_c x p(d)
            _cross_into(ox, oy, oz, a1[0], a1[1], a1[2], B, 0, c)
            _cross_into(ox, oy, oz, a2[0], a2[1], a2[2], C, 0, c)


@jit
def sample_det(Jr: np.ndarray, B: np.ndarray, C: np.ndarray, rows: np.ndarray, s: float,
               cc: float, lam0: float, sv: np.ndarray, norms: np.ndarray, rank: int,
               a: np.ndarray) -> tuple:
    """(p~, E): det(A(d)) of A(d) = J(d) J(d)^T - lambda_0 I on the rows, J(d) = Jr + s B + cc C,
    and a bound E >= |p~ - p| (docs/certified.md §2 item 9).

    ||A~ - A||_F <= eta = (4 S + n + 10) u N^2 + 192 u ||A||_F (S = n + 2 products in the
    kinematics, N = ||Jr|| + |s| ||B|| + |cc| ||C|| >= ||J(d)||_F; the second term the pivoted
    elimination's backward error with growth <= 32); |det(A + D) - det A| <= ||adj||_2
    sqrt(r) ||D||_F along the segment. ||adj||_2 is the product of the r - 1 largest
    |sigma_i(J(d))^2 - lambda_0| <= sigma_i^2 + lambda_0, and sigma_i(J(d)) <= w_i =
    sigma_i(J0) + |s| ||B|| + |cc| ||C|| (Weyl), <= sigma_(i - rank)(J0) when the moving part
    has rank <= ``rank`` (interlacing: a translation moves J by d B with rank B <= 2, so only
    two singular values grow with d - the bound grows like d^4, as p does, not like d^10).
    E = 2 sqrt(r) eta K + r u |p~| (the product of the pivots)."""
    nr = rows.shape[0]
    n = Jr.shape[1]
    for i in range(nr):
        ri = rows[i]
        for j in range(i, nr):
            rj = rows[j]
            acc = 0.0
            for c in range(n):
                x = Jr[ri, c] + s * B[ri, c] + cc * C[ri, c]
                y = Jr[rj, c] + s * B[rj, c] + cc * C[rj, c]
                acc += x * y
            a[i, j] = acc
            a[j, i] = acc
        a[i, i] -= lam0
    fro = 0.0
    for i in range(nr):
        for j in range(nr):
            fro += a[i, j] * a[i, j]
    fro = math.sqrt(fro)
    N = norms[0] + abs(s) * norms[1] + abs(cc) * norms[2]
    eta = ((4.0 * (n + 2) + n + 10.0) * N * N + 192.0 * fro) * _U
    K = (fro * fro / (nr - 1)) ** (0.5 * (nr - 1))
    grow = abs(s) * norms[3] + abs(cc) * norms[4]
    weyl = 1.0
    for i in range(nr - 1):  # sv descending: the r - 1 largest
        w = sv[i] + grow
        if i >= rank:
            w = min(w, sv[i - rank])
        weyl *= w * w + lam0 + eta
    K = min(K + eta, weyl) * (1.0 + 1e-6)
    det = lu_det(a, nr)
    return det, 2.0 * math.sqrt(nr) * eta * K + nr * _U * abs(det)


@jit
def _bern_allowance(W: np.ndarray, c: np.ndarray, dc: np.ndarray, bern: np.ndarray) -> float:
    """bern = W c, and the allowance on every Bernstein coefficient (all levels): the
    propagated coefficient errors dc, the product's rounding and the subdivision's (depth 40,
    a convex combination per level)."""
    D = c.shape[0] - 1
    e = 0.0
    big = 0.0
    for j in range(D + 1):
        s = 0.0
        ej = 0.0
        mag = 0.0
        for i in range(D + 1):
            s += W[j, i] * c[i]
            ej += abs(W[j, i]) * dc[i]
            mag += abs(W[j, i] * c[i])
        bern[j] = s
        e = max(e, ej + 2.0 * (D + 1) * _U * mag)
        big = max(big, abs(s))
    return e + 100.0 * _U * big


@jit
def _direction(bern: np.ndarray, D: int, e: float, piece: int, out: np.ndarray,
               leaf: np.ndarray) -> tuple:
    """Search one piece; (done, visited). out = [value, lo, hi, status] in radians or the
    piece's unit: piece 0 (t in [0, 1]) and 1 (x = 1 - 1/t in [0, 1]) for rotations, 2 for a
    translation piece on x in [0, 1] (the caller maps it).

    Where the certified pass ends on an ambiguous interval (the polynomial within its error
    allowance, e.g. at the bottom of a narrow dip), lo is that interval's left end (certified)
    and the published value comes from a second pass with the rounding-level allowance
    (docs/certified.md item 9's fast mode): the interpolant's own first root, never before lo."""
    kind, xl, xr, visited = first_root(bern, D, e, XTOL, leaf)
    if kind == ISOLATED:
        u, ulo, uhi, _, _ = polish(leaf, D, e)
        w = xr - xl
        out[0] = _to_d(xl + u * w, piece)
        out[1] = _to_d(xl + ulo * w, piece)
        out[2] = _to_d(xl + uhi * w, piece)
        out[3] = EXACT_FOUND
        return True, visited
    if kind != AMBIGUOUS:
        return False, visited
    lo = _to_d(xl, piece)
    big = 0.0
    for j in range(D + 1):
        big = max(big, abs(bern[j]))
    fast = min(e, 1e-13 * big)
    kind2, xl2, xr2, vis2 = first_root(bern, D, fast, XTOL, leaf)
    visited += vis2
    out[1] = lo
    out[2] = math.inf
    out[3] = EXACT_TOUCH
    out[0] = lo
    if kind2 == ISOLATED:
        u, _, uhi, _, hi_ok = polish(leaf, D, e)
        w = xr2 - xl2
        out[0] = max(lo, _to_d(xl2 + u * w, piece))
        if hi_ok:
            out[2] = max(out[0], _to_d(xl2 + uhi * w, piece))
        out[3] = EXACT_FOUND
    elif kind2 == AMBIGUOUS:
        out[0] = max(lo, _to_d(xl2, piece))
    return True, visited


@inline
def _not_reached(res: np.ndarray, visits: np.ndarray) -> None:
    """No crossing found (yet) either way: what a search reports until a piece finds one."""
    for side in range(2):
        for j in range(3):
            res[side, j] = math.inf
        res[side, 3] = EXACT_NOT_REACHED
        visits[side] = 0


@inline
def _direction_buffers(D: int) -> tuple:
    """(bern, leaf, out): the arrays :func:`_direction` reads and writes for degree D."""
    return np.empty(D + 1), np.empty(D + 1), np.empty(4)


@inline
def _to_d(x: float, piece: int) -> float:
    if piece == 0:
        return 2.0 * math.atan(x)
    if piece == 1:
        return math.pi - 2.0 * math.atan(1.0 - x)
    return x


@jit
def rotation_element(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, reference: int,
                     rows: np.ndarray, lam0: float, rng: float, Jr: np.ndarray, B: np.ndarray,
                     C: np.ndarray, sv: np.ndarray, res: np.ndarray,
                     visits: np.ndarray) -> bool:
    """Both directions of a rotation element (res (2, 4): value, lo, hi, status); False when the
    consistency check fails (the caller runs the stepping search)."""
    nr = rows.shape[0]
    norms = _norms(Jr, B, C, rows)
    a = np.empty((nr, nr))
    p = np.empty(9)
    big = 0.0
    errsum = 0.0
    for j in range(9):
        d = ROT_ANGLES[j]
        p[j], E = sample_det(Jr, B, C, rows, math.sin(d), 1.0 - math.cos(d), lam0, sv,
                             norms, nr, a)
        big = max(big, abs(p[j]))
        errsum += E
    coef = np.zeros(9)  # a_0, a_1..a_4, b_1..b_4
    for kk in range(5):
        sa = 0.0
        sb = 0.0
        for j in range(9):
            sa += p[j] * ROT_COS[kk, j]
            sb += p[j] * ROT_SIN[kk, j]
        coef[kk] = sa / 9.0 if kk == 0 else 2.0 * sa / 9.0
        if kk > 0:
            coef[4 + kk] = 2.0 * sb / 9.0
    dcoef = 2.0 * errsum / 9.0 + 100.0 * _U * big  # bounds every |coefficient error|
    spread = 0.0
    for kk in range(1, 5):
        spread += math.sqrt(coef[kk] ** 2 + coef[4 + kk] ** 2)
    # the consistency check: the interpolant against a direct determinant on the kinematics
    d = CHECK_ANGLE
    interp = coef[0]
    for kk in range(1, 5):
        interp += coef[kk] * math.cos(kk * d) + coef[4 + kk] * math.sin(kk * d)
    _, Ec = sample_det(Jr, B, C, rows, math.sin(d), 1.0 - math.cos(d), lam0, sv, norms,
                       nr, a)
    # np.bool_: no literal argument, no second compile (element_terms.row_kinds)
    direct = f_direct(J0, p0, g, k, np.bool_(False), d, reference, rows, lam0,
                      np.empty(J0.shape), np.empty(6))
    if not abs(interp - direct) <= 1e-9 * big + 10.0 * (Ec + 9.0 * dcoef):
        return False
    _not_reached(res, visits)
    if coef[0] - spread > 9.0 * dcoef + 20.0 * _U * (abs(coef[0]) + spread):
        return True  # whole-range exclusion: p > 0 for every d
    c = np.zeros(9)
    dc = np.zeros(9)
    for i in range(9):
        mag = 0.0
        for kk in range(9):
            c[i] += TAN_POLY[kk, i] * coef[kk]
            mag += abs(TAN_POLY[kk, i] * coef[kk])
        dc[i] = TAN_ABS[i] * dcoef + 16.0 * _U * mag
    cs = np.empty(9)
    dcs = np.empty(9)
    bern, leaf, out = _direction_buffers(8)
    for side in range(2):
        sign = 1.0 if side == 0 else -1.0
        for piece in range(2):
            if piece == 1 and rng <= 0.5 * math.pi:
                break
            for i in range(9):
                # piece 0: P(sign t); piece 1: s^8 P(sign / s), coefficients reversed
                src = i if piece == 0 else 8 - i
                cs[i] = c[src] * (sign ** src)
                dcs[i] = dc[src]
            e = _bern_allowance(MONO_TO_BERN_8, cs, dcs, bern)
            if piece == 1:  # x = 1 - s: reversed Bernstein order
                for j in range(4):
                    tmp = bern[j]
                    bern[j] = bern[8 - j]
                    bern[8 - j] = tmp
            done, vis = _direction(bern, np.int64(8), e, piece, out, leaf)  # no literal
            visits[side] += vis
            if done:
                if out[1] <= rng:
                    for j in range(4):
                        res[side, j] = out[j]
                break
    return True


@inline
def _norms(Jr: np.ndarray, B: np.ndarray, C: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """Frobenius norms of Jr, B, C over all six rows (the kinematics' error is in every row),
    then of B, C over the selected rows (>= their 2-norms, for the Weyl bounds)."""
    out = np.zeros(5)
    for r in range(6):
        for c in range(Jr.shape[1]):
            out[0] += Jr[r, c] * Jr[r, c]
            out[1] += B[r, c] * B[r, c]
            out[2] += C[r, c] * C[r, c]
    for i in range(rows.shape[0]):
        for c in range(Jr.shape[1]):
            out[3] += B[rows[i], c] * B[rows[i], c]
            out[4] += C[rows[i], c] * C[rows[i], c]
    for i in range(5):
        out[i] = math.sqrt(out[i])
    return out


@jit
def translation_element(J0: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int,
                        reference: int, rows: np.ndarray, lam0: float, rng: float,
                        Jr: np.ndarray, B: np.ndarray, C: np.ndarray, sv: np.ndarray,
                        res: np.ndarray, visits: np.ndarray) -> bool:
    """Both directions of a translation element (prismatic joint, t* axis) on pieces of
    [0, rng] doubling from FIRST_PIECE; False when the consistency check fails."""
    nr = rows.shape[0]
    norms = _norms(Jr, B, C, rows)
    a = np.empty((nr, nr))
    p = np.empty(5)
    dp = np.empty(5)
    bern, leaf, out = _direction_buffers(4)
    _not_reached(res, visits)
    for side in range(2):
        sign = 1.0 if side == 0 else -1.0
        lo_d = 0.0
        hi_d = min(rng, FIRST_PIECE)
        while lo_d < rng:
            width = hi_d - lo_d
            for j in range(5):
                d = sign * (lo_d + width * CHEB_NODES_4[j])
                p[j], dp[j] = sample_det(Jr, B, C, rows, d, 0.0, lam0, sv, norms,
                                         np.int64(2), a)
            e = 0.0
            big = 0.0
            for i in range(5):
                s = 0.0
                ei = 0.0
                for j in range(5):
                    s += VAL_TO_BERN_4[i, j] * p[j]
                    ei += abs(VAL_TO_BERN_4[i, j]) * (dp[j] + 16.0 * _U * abs(p[j]))
                bern[i] = s
                e = max(e, ei)
                big = max(big, abs(s))
            e += 100.0 * _U * big
            if side == 0 and lo_d == 0.0:
                # the consistency check on the first piece: a direct determinant
                x = CHECK_FRACTION
                d = width * x
                interp = 0.0
                for j in range(5):
                    interp += bern[j] * _bern_basis(j, x)
                _, Ec = sample_det(Jr, B, C, rows, d, 0.0, lam0, sv, norms, np.int64(2), a)
                direct = f_direct(J0, p0, g, k, np.bool_(True), d, reference, rows, lam0,
                                  np.empty(J0.shape), np.empty(6))
                if not abs(interp - direct) <= 1e-9 * big + 10.0 * (Ec + e):
                    return False
            done, vis = _direction(bern, np.int64(4), e, np.int64(2), out, leaf)
            visits[side] += vis
            if done:
                if lo_d + width * out[1] <= rng:
                    res[side, 0] = lo_d + width * out[0]
                    res[side, 1] = lo_d + width * out[1]
                    res[side, 2] = lo_d + width * out[2] if math.isfinite(out[2]) else math.inf
                    res[side, 3] = out[3]
                break
            lo_d = hi_d
            hi_d = min(rng, 2.0 * hi_d)
    return True


@inline
def _bern_basis(j: int, x: float) -> float:
    """The degree-4 Bernstein basis polynomial j at x."""
    binom = (1.0, 4.0, 6.0, 4.0, 1.0)
    return binom[j] * x ** j * (1.0 - x) ** (4 - j)
