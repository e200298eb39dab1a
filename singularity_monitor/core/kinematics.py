"""Product-of-exponentials kinematics and the O(n) eigenvalue-derivative kernel.

Everything that runs per configuration is one compiled kernel (numba), so the monitor node (one
configuration per tick), the tracer and the offline replay (many configurations) run the same
code: :func:`margins_kernel` evaluates one configuration and :func:`margins_batch_kernel` loops
it over rows. The plain-numpy functions at the bottom (:func:`jacobian_derivative`,
:func:`virtual_jacobian_derivative`) form the full closed-form matrices of eq. 12 and eq. 15 for
inspection and tests; the kernel never builds them.

Conventions: twists are (nu, omega), nu first. ``reference`` 0 is the paper's spatial Jacobian
J = [xi_1, xi'_2, ..., xi'_n] (eq. 4); 1 is the end-effector Jacobian, whose linear rows are the
velocity of the tip-frame origin p in base axes: J_ee = A(p) J with A = [[I, -hat(p)], [0, I]].
"""
from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numba as nb
import numpy as np

from singularity_monitor.core.lie import bracket

if TYPE_CHECKING:
    from singularity_monitor.core.chain import Chain

SPATIAL, END_EFFECTOR = 0, 1
REFERENCES = {"spatial": SPATIAL, "end_effector": END_EFFECTOR}
ROWS = {"full": (0, 1, 2, 3, 4, 5), "translation": (0, 1, 2), "rotation": (3, 4, 5)}

#: |dlambda| at or below DLAMBDA_TOL * max(1, lambda_max) counts as zero: margin unbounded.
DLAMBDA_TOL = 1e-12
#: Eigenvalues within REPEATED_TOL * max(1, lambda_max) of lambda_min count as repeated.
REPEATED_TOL = 1e-9

_jit = nb.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
#: Small helpers shared by kernels here and in core/kernels/ are inlined at the numba level:
#: the same code as written out in each caller, without a call (as kernels.common.inline).
_inline = nb.njit(cache=True, nogil=True, fastmath=False, error_model="numpy", inline="always")


@_jit
def _mul44(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(3):
        for j in range(4):
            s = a[i, 0] * b[0, j] + a[i, 1] * b[1, j] + a[i, 2] * b[2, j]
            if j == 3:
                s += a[i, 3]
            out[i, j] = s
    out[3, 0] = 0.0
    out[3, 1] = 0.0
    out[3, 2] = 0.0
    out[3, 3] = 1.0


@_jit
def _exp_twist(v: np.ndarray, w: np.ndarray, prismatic: bool, theta: float,
               out: np.ndarray) -> None:
    """exp(hat(xi) theta) (eq. 2): Rodrigues for a unit omega, a translation for prismatic."""
    for i in range(4):
        for j in range(4):
            out[i, j] = 1.0 if i == j else 0.0
    if prismatic:
        out[0, 3] = v[0] * theta
        out[1, 3] = v[1] * theta
        out[2, 3] = v[2] * theta
        return
    s, c = math.sin(theta), math.cos(theta)
    k = 1.0 - c
    wx, wy, wz = w[0], w[1], w[2]
    out[0, 0] = c + k * wx * wx
    out[0, 1] = k * wx * wy - s * wz
    out[0, 2] = k * wx * wz + s * wy
    out[1, 0] = k * wy * wx + s * wz
    out[1, 1] = c + k * wy * wy
    out[1, 2] = k * wy * wz - s * wx
    out[2, 0] = k * wz * wx - s * wy
    out[2, 1] = k * wz * wy + s * wx
    out[2, 2] = c + k * wz * wz
    # t = (I - R)(w x v) + w w^T v theta
    cx = wy * v[2] - wz * v[1]
    cy = wz * v[0] - wx * v[2]
    cz = wx * v[1] - wy * v[0]
    wv = (wx * v[0] + wy * v[1] + wz * v[2]) * theta
    for i in range(3):
        out[i, 3] = (cx if i == 0 else (cy if i == 1 else cz)) - (
            out[i, 0] * cx + out[i, 1] * cy + out[i, 2] * cz) + w[i] * wv


@_jit
def poe_kernel(q: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
               prismatic: np.ndarray, jac: np.ndarray, frames: np.ndarray, tip: np.ndarray) -> None:
    """Forward kinematics by the product of exponentials (eq. 2) and the spatial Jacobian.

    Writes jac[:, i] = xi'_i = Ad_{g_{1,i-1}} xi_i (eq. 3, 4), frames[0] = I (base_link),
    frames[i] = g_{1,i} g_{0,i}(0) (child link of joint i) and tip = g_{1,n} g_{0,n}(0).
    """
    n = q.shape[0]
    g = np.eye(4)
    e = np.empty((4, 4))
    tmp = np.empty((4, 4))
    frames[0] = np.eye(4)
    for i in range(n):
        v = twists[i, :3]
        w = twists[i, 3:]
        for r in range(3):
            rw = g[r, 0] * w[0] + g[r, 1] * w[1] + g[r, 2] * w[2]
            jac[3 + r, i] = rw
            jac[r, i] = g[r, 0] * v[0] + g[r, 1] * v[1] + g[r, 2] * v[2]
        # nu' = R nu + t x (R omega)
        t0, t1, t2 = g[0, 3], g[1, 3], g[2, 3]
        a0, a1, a2 = jac[3, i], jac[4, i], jac[5, i]
        jac[0, i] += t1 * a2 - t2 * a1
        jac[1, i] += t2 * a0 - t0 * a2
        jac[2, i] += t0 * a1 - t1 * a0
        _exp_twist(v, w, prismatic[i], q[i], e)
        _mul44(g, e, tmp)
        g[:, :] = tmp
        _mul44(g, frames0[i], frames[i + 1])
    _mul44(g, tip0, tip)


@_inline
def forward_state(q: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                  prismatic: np.ndarray) -> tuple:
    """:func:`poe_kernel` at q into new arrays: (spatial Jacobian (6, m) of every column,
    frames (m + 1, 4, 4), tip position p (3,)), eq. 2-4: what the kernels of core/kernels
    start from."""
    m = q.shape[0]
    jac = np.empty((6, m))
    frames = np.empty((m + 1, 4, 4))
    tip = np.empty((4, 4))
    poe_kernel(q, twists, frames0, tip0, prismatic, jac, frames, tip)
    p = np.empty(3)
    for i in range(3):
        p[i] = tip[i, 3]
    return jac, frames, p


@_jit
def reference_jacobian(jac: np.ndarray, tip: np.ndarray, real: np.ndarray, reference: int,
                       out: np.ndarray) -> None:
    """Columns of the real joints in the chosen reference (spatial, or tip-origin velocity)."""
    px, py, pz = tip[0, 3], tip[1, 3], tip[2, 3]
    k = 0
    for c in range(jac.shape[1]):
        if not real[c]:
            continue
        for r in range(6):
            out[r, k] = jac[r, c]
        if reference == 1:  # nu + omega x p
            wx, wy, wz = jac[3, c], jac[4, c], jac[5, c]
            out[0, k] += wy * pz - wz * py
            out[1, k] += wz * px - wx * pz
            out[2, k] += wx * py - wy * px
        k += 1


@_inline
def gram(jac: np.ndarray, rows: np.ndarray, a: np.ndarray) -> None:
    """a = J J^T on the selected rows (eq. 5) of the columns of jac: a[i, j] = sum_c
    jac[rows[i], c] jac[rows[j], c], summed in column order once per i <= j and mirrored."""
    nr = rows.shape[0]
    n = jac.shape[1]
    for i in range(nr):
        for j in range(i, nr):
            s = 0.0
            for c in range(n):
                s += jac[rows[i], c] * jac[rows[j], c]
            a[i, j] = s
            a[j, i] = s


@_jit
def _gram_kernel(q: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                 prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray,
                 reference: int) -> tuple:
    """Kinematics at q and J J^T of the real columns on the selected rows (eq. 4, 5).

    Returns (J J^T (rows, rows), spatial Jacobian of every column, frames, tip pose).
    """
    m = q.shape[0]
    nreal = 0
    for c in range(m):
        if real[c]:
            nreal += 1
    nr = rows.shape[0]
    jac = np.empty((6, m))
    frames = np.empty((m + 1, 4, 4))
    tip = np.empty((4, 4))
    poe_kernel(q, twists, frames0, tip0, prismatic, jac, frames, tip)
    jr = np.empty((6, nreal))
    reference_jacobian(jac, tip, real, reference, jr)
    a = np.empty((nr, nr))
    gram(jr, rows, a)
    return a, jac, frames, tip


@_jit
def _generator(g: np.ndarray, suffix: np.ndarray, si: int, xt: np.ndarray, xf: np.ndarray,
               p: np.ndarray, reference: int, mult: int, m: np.ndarray) -> tuple:
    """One-sided derivatives of lambda_min along one generator twist g (eq. 11 / eq. 14).

    With y = J^T x, x^T dJ y = xt . [g, s] (+ for the end-effector reference the tip-motion term
    x_lin . (W x v_g)), where s = suffix[si] = sum over affected columns of y_c xi'_c and
    W = angular part of suffix[0]. The bracket is [g, s] = (w_g x v_s - w_s x v_g, w_g x w_s).
    For a repeated lambda_min the matrix M = X^T d(J J^T) X over its eigenspace gives the right
    derivative min eig(M) and the left derivative max eig(M). Returns (right, left).
    (Scalars and whole arrays are passed, not slices: views cost a reference count per call.)
    """
    gv0, gv1, gv2, gw0, gw1, gw2 = g[0], g[1], g[2], g[3], g[4], g[5]
    vg0 = gv0 + gw1 * p[2] - gw2 * p[1]
    vg1 = gv1 + gw2 * p[0] - gw0 * p[2]
    vg2 = gv2 + gw0 * p[1] - gw1 * p[0]
    for b in range(mult):
        vs0, vs1, vs2 = suffix[si, 0, b], suffix[si, 1, b], suffix[si, 2, b]
        ws0, ws1, ws2 = suffix[si, 3, b], suffix[si, 4, b], suffix[si, 5, b]
        l0 = gw1 * vs2 - gw2 * vs1 - (ws1 * gv2 - ws2 * gv1)
        l1 = gw2 * vs0 - gw0 * vs2 - (ws2 * gv0 - ws0 * gv2)
        l2 = gw0 * vs1 - gw1 * vs0 - (ws0 * gv1 - ws1 * gv0)
        r0 = gw1 * ws2 - gw2 * ws1
        r1 = gw2 * ws0 - gw0 * ws2
        r2 = gw0 * ws1 - gw1 * ws0
        c0 = c1 = c2 = 0.0
        if reference == 1:
            w0, w1, w2 = suffix[0, 3, b], suffix[0, 4, b], suffix[0, 5, b]
            c0 = w1 * vg2 - w2 * vg1
            c1 = w2 * vg0 - w0 * vg2
            c2 = w0 * vg1 - w1 * vg0
        for a in range(mult):
            m[a, b] = (xt[0, a] * l0 + xt[1, a] * l1 + xt[2, a] * l2
                       + xt[3, a] * r0 + xt[4, a] * r1 + xt[5, a] * r2
                       + xf[0, a] * c0 + xf[1, a] * c1 + xf[2, a] * c2)
    if mult == 1:
        d = 2.0 * m[0, 0]
        return d, d
    sym = np.empty((mult, mult))
    for a in range(mult):
        for b in range(mult):
            sym[a, b] = m[a, b] + m[b, a]
    mu = np.linalg.eigvalsh(sym)
    return mu[0], mu[mult - 1]


@_jit
def _margin(lam_min: float, lam0: float, right: float, left: float, zero_tol: float) -> float:
    """Bound (9)/(14): 0 inside the region, inf when lambda_min cannot fall, else distance/rate."""
    if lam_min < lam0:
        return 0.0
    # lambda_min(+d) ~ lam_min + d * right, lambda_min(-d) ~ lam_min - d * left.
    rate = max(-right, left)
    if rate <= zero_tol:
        return math.inf
    return (lam_min - lam0) / rate


@_jit
def margins_kernel(q: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                   prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray, reference: int,
                   lam0: float, locs: np.ndarray,
                   eig_out: np.ndarray, dcol: np.ndarray, mcol: np.ndarray,
                   dloc: np.ndarray, mloc: np.ndarray) -> int:
    """lambda_min, Theorem 1 and Theorem 2 for one configuration; returns the multiplicity.

    eig_out: eigenvalues of J J^T (ascending, len(rows)); dcol/mcol: dlambda and margin of every
    chain column (eq. 11, 9); dloc/mloc (L, 6): the same for the six virtual joints tx..rz of an
    uncertainty chain after frame index locs[l] (0 = base_link), eq. 14-16. The derivatives are
    formed in O(n) by suffix sums: lambda'_j = 2 x^T [xi'_j, sum_{c>j} y_c xi'_c], y = J^T x.
    """
    m = q.shape[0]
    nr = rows.shape[0]
    a, jac, frames, tip = _gram_kernel(q, twists, frames0, tip0, prismatic, real, rows, reference)
    p = tip[:3, 3].copy()
    w, vec = np.linalg.eigh(a)
    for i in range(nr):
        eig_out[i] = w[i]
    lam_min = w[0]
    scale = max(1.0, abs(w[nr - 1]))
    mult = 1
    while mult < nr and w[mult] - lam_min <= REPEATED_TOL * scale:
        mult += 1
    zero_tol = DLAMBDA_TOL * scale

    # x in full 6-space (zero on unselected rows); xt = A^T x for the end-effector reference.
    xf = np.zeros((6, mult))
    for b in range(mult):
        for i in range(nr):
            xf[rows[i], b] = vec[i, b]
    xt = xf.copy()
    if reference == 1:
        for b in range(mult):
            xt[3, b] += p[1] * xf[2, b] - p[2] * xf[1, b]
            xt[4, b] += p[2] * xf[0, b] - p[0] * xf[2, b]
            xt[5, b] += p[0] * xf[1, b] - p[1] * xf[0, b]

    # suffix[k] = sum_{c >= k, real} y_c xi'_c with y_c = xi'_c . xt (so J_ref^T x = J^T xt).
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
        right, left = _generator(g, suffix, c + 1, xt, xf, p, reference, mult, mbuf)
        dcol[c] = right
        mcol[c] = _margin(lam_min, lam0, right, left, zero_tol)

    for li in range(locs.shape[0]):
        fi = locs[li]
        for k in range(6):
            ax = k % 3
            if k < 3:  # translation along the frame's axis: chi' = (R e, 0)
                for r in range(3):
                    g[r] = frames[fi, r, ax]
                    g[3 + r] = 0.0
            else:  # rotation about it through the frame origin: chi' = (t x R e, R e)
                for r in range(3):
                    g[3 + r] = frames[fi, r, ax]
                g[0] = frames[fi, 1, 3] * g[5] - frames[fi, 2, 3] * g[4]
                g[1] = frames[fi, 2, 3] * g[3] - frames[fi, 0, 3] * g[5]
                g[2] = frames[fi, 0, 3] * g[4] - frames[fi, 1, 3] * g[3]
            right, left = _generator(g, suffix, fi, xt, xf, p, reference, mult, mbuf)
            dloc[li, k] = right
            mloc[li, k] = _margin(lam_min, lam0, right, left, zero_tol)
    return mult


@nb.njit(cache=True, nogil=True, parallel=True, error_model="numpy")
def margins_batch_kernel(qs: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                         prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray, reference: int,
                         lam0: float, locs: np.ndarray, eig_out: np.ndarray, dcol: np.ndarray,
                         mcol: np.ndarray, dloc: np.ndarray, mloc: np.ndarray,
                         mult: np.ndarray) -> None:
    """:func:`margins_kernel` over the rows of qs (N, m); outputs gain a leading N axis."""
    for k in nb.prange(qs.shape[0]):
        mult[k] = margins_kernel(qs[k], twists, frames0, tip0, prismatic, real, rows, reference,
                                 lam0, locs, eig_out[k], dcol[k], mcol[k], dloc[k], mloc[k])


@_jit
def lambda_min_kernel(q: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                      prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray,
                      reference: int) -> float:
    """lambda_min of J J^T alone (for root finding and perturbed trajectories)."""
    a, _, _, _ = _gram_kernel(q, twists, frames0, tip0, prismatic, real, rows, reference)
    return np.linalg.eigvalsh(a)[0]


# ----------------------------------------------------------------------------------------------
# Plain-numpy entry points over a Chain (set-up, tracer, tests).


def chain_arrays(chain: Chain) -> tuple:
    """The kernel's view of a chain: twists, frames at zero, tip at zero, prismatic, real."""
    return (np.ascontiguousarray(chain.twists, dtype=np.float64),
            np.ascontiguousarray(chain.frames, dtype=np.float64),
            np.ascontiguousarray(chain.tip, dtype=np.float64),
            np.ascontiguousarray(chain.is_prismatic, dtype=np.bool_),
            np.ascontiguousarray(chain.is_real, dtype=np.bool_))


def forward(chain: Chain, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(spatial Jacobian (6, m) of every column, frames (m+1, 4, 4), tip pose (4, 4)) at q."""
    twists, frames0, tip0, prismatic, _ = chain_arrays(chain)
    q = np.ascontiguousarray(q, dtype=np.float64)
    jac = np.empty((6, chain.n))
    frames = np.empty((chain.n + 1, 4, 4))
    tip = np.empty((4, 4))
    poe_kernel(q, twists, frames0, tip0, prismatic, jac, frames, tip)
    return jac, frames, tip


def jacobian(chain: Chain, q: np.ndarray, reference: str = "spatial",
             rows: str = "full") -> np.ndarray:
    """J (eq. 4) of the real joints for a reference and a row choice: shape (len(rows), n_real)."""
    jac, _, tip = forward(chain, q)
    real = np.ascontiguousarray(chain.is_real, dtype=np.bool_)
    out = np.empty((6, int(real.sum())))
    reference_jacobian(jac, tip, real, REFERENCES[reference], out)
    return out[list(ROWS[rows])]


def _tip_term(jac_s: np.ndarray, real: np.ndarray, p: np.ndarray, gen: np.ndarray) -> np.ndarray:
    """d(J_ee)/d(generator) from the tip moving: column c gets (omega'_c x v_g, 0)."""
    v_g = gen[:3] + np.cross(gen[3:], p)
    out = np.zeros((6, int(real.sum())))
    out[:3] = np.cross(jac_s[3:, real].T, v_g).T
    return out


def _derivative(chain: Chain, q: np.ndarray, gens: list[tuple[np.ndarray, int]], reference: str,
                rows: str) -> np.ndarray:
    jac_s, _, tip = forward(chain, q)
    real = np.asarray(chain.is_real, dtype=bool)
    p = tip[:3, 3]
    a = np.eye(6)
    a[:3, 3:] = -np.array([[0, -p[2], p[1]], [p[2], 0, -p[0]], [-p[1], p[0], 0]])
    cols = np.flatnonzero(real)
    out = []
    for gen, first in gens:
        d = np.zeros((6, len(cols)))
        for k, c in enumerate(cols):
            if c >= first:
                d[:, k] = bracket(gen, jac_s[:, c])
        if reference == "end_effector":
            d = a @ d + _tip_term(jac_s, real, p, gen)
        out.append(d[list(ROWS[rows])])
    return np.array(out)


def jacobian_derivative(chain: Chain, q: np.ndarray, reference: str = "spatial",
                        rows: str = "full") -> np.ndarray:
    """dJ/dtheta_j for every column j (eq. 12, 13 with the corrected bracket): (m, rows, n_real).

    Column c of dJ/dtheta_j is [xi'_j, xi'_c] for c > j and 0 otherwise (spatial); the
    end-effector reference adds A [.] and the tip-motion term.
    """
    jac_s, _, _ = forward(chain, q)
    return _derivative(chain, q, [(jac_s[:, j], j + 1) for j in range(chain.n)], reference, rows)


def virtual_twists(frame: np.ndarray) -> np.ndarray:
    """chi'_{i,1..6} (tx, ty, tz, rx, ry, rz) of an uncertainty chain at a frame, eq. 16."""
    rot, t = frame[:3, :3], frame[:3, 3]
    out = np.zeros((6, 6))
    for k in range(3):
        out[k, :3] = rot[:, k]
        out[3 + k, 3:] = rot[:, k]
        out[3 + k, :3] = np.cross(t, rot[:, k])
    return out


def virtual_jacobian_derivative(chain: Chain, q: np.ndarray, location: int,
                                reference: str = "spatial", rows: str = "full") -> np.ndarray:
    """dJ~/dalpha_{i,j} for the six virtual joints after frame index ``location`` (eq. 15, 16)."""
    _, frames, _ = forward(chain, q)
    chis = virtual_twists(frames[location])
    return _derivative(chain, q, [(chi, location) for chi in chis], reference, rows)


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) the per-tick kernels now.

    Nodes call this before rclpy.init: the first joint_states message is then not delayed by
    the compiler, and a Ctrl-C is never swallowed inside LLVM during a first-run compile.
    """
    twists = np.array([[0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])
    frames0 = np.eye(4)[None].copy()
    args = (np.zeros(1), twists, frames0, np.eye(4), np.zeros(1, dtype=np.bool_),
            np.ones(1, dtype=np.bool_), np.arange(6, dtype=np.int64))
    lambda_min_kernel(*args, 0)
    margins_kernel(*args, 0, 0.01, np.zeros(1, dtype=np.int64), np.empty(6), np.empty(1),
                   np.empty(1), np.empty((1, 6)), np.empty((1, 6)))
    jac, frames, tip = np.empty((6, 1)), np.empty((2, 4, 4)), np.empty((4, 4))
    poe_kernel(args[0], twists, frames0, np.eye(4), args[4], jac, frames, tip)
    reference_jacobian(jac, tip, args[5], 1, np.empty((6, 1)))
