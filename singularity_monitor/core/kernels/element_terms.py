"""Per-element terms at one configuration: the state in reference coordinates, the eigen-
decomposition of the selected rows, the suffix sums, and each element's derivative terms
(lambda'_e, ||D_e||_F, b_ke) and reference twist (docs/derivation.md §2).

Notation (derivation.md): G = J J^T on the selected rows, eigenvalues lambda_1 <= ... <= lambda_r,
eigenvectors x_k, sigma_k = sqrt(lambda_k), y = J^T x_1. Everything is computed in *reference
coordinates*: the spatial twists for ``reference`` 0, and the tip-relative twists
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

import numpy as np

from singularity_monitor.core import kinematics
from singularity_monitor.core.kernels.common import ROUND_FRO, inline, jit

# ----------------------------------------------------------------------------------------------
# The state at one configuration in reference coordinates


@jit
def to_reference(jac: np.ndarray, p: np.ndarray, reference: int, out: np.ndarray) -> None:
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


@inline
def twist_to_reference(g: np.ndarray, p: np.ndarray, reference: int, out: np.ndarray) -> None:
    for r in range(6):
        out[r] = g[r]
    if reference == 1:
        out[0] += g[4] * p[2] - g[5] * p[1]
        out[1] += g[5] * p[0] - g[3] * p[2]
        out[2] += g[3] * p[1] - g[4] * p[0]


@jit
def eigen(jh: np.ndarray, rows: np.ndarray, lam: np.ndarray, xe: np.ndarray) -> None:
    """Eigen-decomposition of G = J J^T on the selected rows; xe (6, r): eigenvectors embedded
    in 6-space (zero on unselected rows), ascending eigenvalues in lam."""
    nr = rows.shape[0]
    a = np.empty((nr, nr))
    kinematics.gram(jh, rows, a)
    w, vec = np.linalg.eigh(a)
    for i in range(6):
        for k in range(nr):
            xe[i, k] = 0.0
    for k in range(nr):
        lam[k] = w[k]
        for i in range(nr):
            xe[rows[i], k] = vec[i, k]


@inline
def configuration(q: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                  prismatic: np.ndarray, rows: np.ndarray, reference: int) -> tuple:
    """The state at q: (jac, frames, p, jh, lam, xe). jac, frames, p: the spatial Jacobian,
    frames and tip position (kinematics.forward_state, eq. 2-4); jh: J in reference
    coordinates (:func:`to_reference`); lam, xe: the eigen-decomposition of G = J J^T on the
    rows (:func:`eigen`)."""
    nr = rows.shape[0]
    jac, frames, p = kinematics.forward_state(q, twists, frames0, tip0, prismatic)
    jh = np.empty((6, q.shape[0]))
    to_reference(jac, p, reference, jh)
    lam = np.empty(nr)
    xe = np.empty((6, nr))
    eigen(jh, rows, lam, xe)
    return jac, frames, p, jh, lam, xe


@jit
def suffixes(jh: np.ndarray, x0: np.ndarray, S: np.ndarray, Gs: np.ndarray,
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


@inline
def suffix_sums(jh: np.ndarray, xe: np.ndarray) -> tuple:
    """:func:`suffixes` into new arrays: (S, Gs, A), with y = J^T x_1 from xe's first column."""
    m = jh.shape[1]
    S = np.empty((m + 1, 6))
    Gs = np.empty((m + 1, 6, 6))
    A = np.empty((m + 1, 3))
    x0 = np.empty(6)
    for i in range(6):
        x0[i] = xe[i, 0]
    suffixes(jh, x0, S, Gs, A)
    return S, Gs, A


@inline
def row_kinds(rows: np.ndarray) -> tuple:
    """(lin, ang): whether the selected rows include linear (0-2) and angular (3-5) ones.

    np.bool_, not the literals True/False: numba types a literal argument as Literal[bool] and
    compiles every callee it reaches once more for it (issue 19: four copies of the exact
    search's _point, 47 s of a cold compile)."""
    lin: np.bool_ = np.bool_(False)
    ang: np.bool_ = np.bool_(False)
    for i in range(rows.shape[0]):
        if rows[i] < 3:
            lin = np.bool_(True)
        else:
            ang = np.bool_(True)
    return lin, ang


@inline
def _quad3(G: np.ndarray, k: int, i: int, j: int, a0: float, a1: float, a2: float,
           b0: float, b1: float, b2: float) -> float:
    """a^T G[k, i:i+3, j:j+3] b (indices, not a view: no reference counting per call)."""
    return (a0 * (G[k, i, j] * b0 + G[k, i, j + 1] * b1 + G[k, i, j + 2] * b2)
            + a1 * (G[k, i + 1, j] * b0 + G[k, i + 1, j + 1] * b1 + G[k, i + 1, j + 2] * b2)
            + a2 * (G[k, i + 2, j] * b0 + G[k, i + 2, j + 1] * b1 + G[k, i + 2, j + 2] * b2))


@inline
def _row6(G: np.ndarray, k: int, i: int, p0: float, p1: float, p2: float, p3: float,
          p4: float, p5: float) -> float:
    return (G[k, i, 0] * p0 + G[k, i, 1] * p1 + G[k, i, 2] * p2 + G[k, i, 3] * p3
            + G[k, i, 4] * p4 + G[k, i, 5] * p5)


@inline
def _row3(G: np.ndarray, k: int, i: int, q3: float, q4: float, q5: float) -> float:
    return G[k, i, 3] * q3 + G[k, i, 4] * q4 + G[k, i, 5] * q5


@inline
def _element_translation(v0: float, v1: float, v2: float, k: int, reference: int, lin: bool,
                         ang: bool, S: np.ndarray, Gs: np.ndarray, xe: np.ndarray, r: int,
                         bk: np.ndarray, e: int) -> tuple:
    """:func:`element` for a translation (omega = 0), with the vanishing terms left out.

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


@inline
def element(tw: np.ndarray, e: int, k: int, reference: int, lin: bool, ang: bool,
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


@inline
def virtual_twist(frames: np.ndarray, fi: int, axis: int, out: np.ndarray) -> None:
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


@jit
def element_twist(e: int, m: int, jac: np.ndarray, frames: np.ndarray, locs: np.ndarray,
                  prismatic: np.ndarray, g: np.ndarray) -> tuple:
    """Element e's spatial twist into g and (k, translation): the first column it moves and
    whether it is a translation. Joint c: (xi'_c, c + 1, prismatic); virtual axis a at frame
    f: (chi'_a (eq. 16), f, a < 3)."""
    if e < m:
        for r in range(6):
            g[r] = jac[r, e]
        return e + 1, bool(prismatic[e])
    li = (e - m) // 6
    ax = (e - m) % 6
    virtual_twist(frames, locs[li], ax, g)
    return locs[li], ax < 3


@jit
def element_twists(jac: np.ndarray, frames: np.ndarray, locs: np.ndarray, p: np.ndarray,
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
