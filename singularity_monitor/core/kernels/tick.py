"""The per-tick kernel (derivation.md §2, §4): lambda_min and the first-order margins exactly as
:func:`singularity_monitor.core.kinematics.margins_kernel` (eq. 9, 11, 14), plus the certified
radius of every element and the certified scale of the uncertainty box (bounds C, D' and the
congruence certificate of :mod:`singularity_monitor.core.kernels.congruence`), from one forward
kinematics and one eigen-decomposition; :func:`tick_batch_kernel` runs it over rows and
:func:`element_kernel` exposes the per-element quantities to tests and benchmarks."""
from __future__ import annotations

import math

import numba as nb
import numpy as np

from singularity_monitor.core import kinematics
from singularity_monitor.core.kernels.bounds import bound_c, bound_dprime
from singularity_monitor.core.kernels.common import (
    BOX_EVALS,
    BOX_OK,
    BOX_OUTSIDE_LIMITS,
    SAFETY,
    jit,
)
from singularity_monitor.core.kernels.congruence import congruence_scale
from singularity_monitor.core.kernels.element_terms import (
    configuration,
    element,
    element_twists,
    row_kinds,
    suffix_sums,
    virtual_twist,
)
from singularity_monitor.core.kernels.radii import element_radii, spectrum, unpack_certified

# ----------------------------------------------------------------------------------------------
# The per-tick kernel


@jit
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
    scale_D', status] and, when box has a fifth entry, the congruence scale alone in box[4]
    (scale is the largest of the three: each certifies the box).
    Returns the multiplicity of lambda_min (as margins_kernel).

    The congruence scale (kernels.congruence) reuses this kernel's J, eigen-decomposition,
    suffix Grams and element twists: computed from q in a kernel of its own it cost 17-18 us
    per PR2 tick on top of this kernel's 20 us (docs/monitor.md, "Several chains").
    """
    m = q.shape[0]
    E = m + 6 * locs.shape[0]
    b0, b1, box_static, weights, cannot, reach = unpack_certified(cert, m, E)
    nr = rows.shape[0]
    nl = locs.shape[0]
    jac, frames, p, jh, lam, xe = configuration(q, twists, frames0, tip0, prismatic, rows,
                                                reference)
    for i in range(nr):
        eig_out[i] = lam[i]
    lam_min = lam[0]
    scale = max(1.0, abs(lam[nr - 1]))

    # --- first-order margins, exactly as kinematics.margins_kernel (eq. 9, 11, 14) ---
    mult = 1
    while mult < nr and lam[mult] - lam_min <= kinematics.REPEATED_TOL * scale:
        mult += 1
    zero_tol = kinematics.DLAMBDA_TOL * scale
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
        right, left = kinematics._generator(g, suffix, c + 1, xt, xf, p, reference, mult, mbuf)
        dcol[c] = right
        mcol[c] = kinematics._margin(lam_min, lam0, right, left, zero_tol)
    for li in range(nl):
        fi = locs[li]
        for k in range(6):
            virtual_twist(frames, fi, k, g)
            right, left = kinematics._generator(g, suffix, fi, xt, xf, p, reference, mult, mbuf)
            dloc[li, k] = right
            mloc[li, k] = kinematics._margin(lam_min, lam0, right, left, zero_tol)

    # --- certified radii (docs/derivation.md §2) ---
    delta = lam_min - lam0 - SAFETY * scale
    lin, ang = row_kinds(rows)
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
        if box.shape[0] > 4:
            box[4] = math.inf
        return mult
    status = box_static
    if status == BOX_OK:
        for c in range(m):
            if prismatic[c] and abs(q[c]) > reach[c]:
                status = BOX_OUTSIDE_LIMITS
    if delta <= 0.0:
        for e in range(E):
            radius[e] = 0.0
            if keep_lp:
                lamprime[e] = 0.0
        box[0] = 0.0
        box[1] = 0.0
        box[2] = 0.0
        box[3] = BOX_OK
        if box.shape[0] > 4:  # without constants the congruence scale is unknown, not 0
            box[4] = 0.0 if status == BOX_OK else math.nan
        return mult
    S, Gs, A = suffix_sums(jh, xe)
    bk = np.empty((E, nr))
    spec = np.empty(9)
    inv = np.empty(nr)
    spectrum(lam, lam0, spec, inv)
    rho = math.sqrt(lam0 + delta) - math.sqrt(lam0)
    fro_e = np.empty(E)
    nn_e = np.empty(E)
    dl_e = np.empty(E)
    tw = np.empty((E, 6))
    kk = np.empty(E, dtype=np.int64)
    element_twists(jac, frames, locs, p, reference, tw, kk)
    for e in range(E):
        if cannot[e]:
            radius[e] = math.inf
            dl_e[e] = 0.0
            fro_e[e] = 0.0
            nn_e[e] = 0.0
            for j in range(nr):
                bk[e, j] = 0.0
            continue
        dl, fro, nn = element(tw, e, kk[e], reference, lin, ang, S, Gs, A, xe, nr, bk)
        dl_e[e] = dl
        fro_e[e] = fro
        nn_e[e] = nn
    if keep_lp:
        for e in range(E):
            lamprime[e] = dl_e[e]
    element_radii(delta, rho, spec, inv, cannot, dl_e, fro_e, nn_e, bk, radius, np.empty((10, E)))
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

    # --- the uncertainty box (docs/derivation.md §2, §4) ---
    if status != BOX_OK:
        box[0] = math.nan
        box[1] = math.nan
        box[2] = math.nan
        sk = math.nan
    else:
        sc = bound_c(rho, box_a, b0, b1)
        sd = bound_dprime(delta, box_L, box_a, b0, b1, box_bk, lam, lam0, BOX_EVALS)
        sk = congruence_scale(lam, xe, lam0, SAFETY * scale, tw, kk, Gs, reference, weights,
                              cannot, b0, b1)
        best = sc if sc >= sd else sd
        box[0] = sk if sk > best else best  # best where sk is NaN
        box[1] = sc
        box[2] = sd
    box[3] = status
    if box.shape[0] > 4:
        box[4] = sk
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
# Inspection (tests, benchmarks): the per-element quantities the bounds use


@jit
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
    jac, frames, p, jh, lam_q, xe_q = configuration(q, twists, frames0, tip0, prismatic, rows,
                                                    reference)
    lam[:] = lam_q  # into the caller's arrays
    xe[:, :] = xe_q
    lin, ang = row_kinds(rows)
    S, Gs, A = suffix_sums(jh, xe)
    tw = np.empty((m + 6 * nl, 6))
    kk = np.empty(m + 6 * nl, dtype=np.int64)
    element_twists(jac, frames, locs, p, reference, tw, kk)
    for e in range(m + 6 * nl):
        dl[e], fro[e], nn[e] = element(tw, e, kk[e], reference, lin, ang, S, Gs, A, xe, nr, bk)
        for r in range(6):
            twist[e, r] = tw[e, r]
