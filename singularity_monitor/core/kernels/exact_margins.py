"""The per-configuration kernel of the exact margins (docs/derivation.md §1, docs/certified.md §2).

One forward kinematics, then every requested element: the degree-4 search of
:mod:`.exact_trig` with its certified enclosure, the stepping search of :mod:`.exact_stepping`
where the consistency check fails (or a rotation range beyond pi), and three shortcuts that
need no search: an element that cannot change J (K_e = 0, ``constants.cannot_change``, passed
in), a rotation moving every column (k = 0, end-effector reference: J -> diag(R, R) J leaves
lambda_min unchanged), and an element with the same kind, k and twist as an earlier one (it
moves J along the same path: its results are copied).
"""
from __future__ import annotations

import math

import numpy as np

from singularity_monitor.core import kinematics
from singularity_monitor.core.kernels.common import (
    EXACT_FOUND,
    EXACT_INSIDE,
    EXACT_NOT_REACHED,
    EXACT_TOUCH,
    jit,
)
from singularity_monitor.core.kernels.element_terms import element_twist
from singularity_monitor.core.kernels.exact_stepping import (
    exact_direction_certified,
    exact_element,
    lambda_min_at,
)
from singularity_monitor.core.kernels.exact_trig import (
    element_matrices,
    rotation_element,
    translation_element,
)

#: Which method gave an element's margins (the ``method`` output).
METHOD_TRIG, METHOD_STEPPING, METHOD_SHORTCUT = 0, 1, 2
_U = 2.0 ** -53


@jit
def _singular_values(Jr: np.ndarray, rows: np.ndarray, sv: np.ndarray) -> None:
    """The singular values of J0 on the rows, descending, each widened by the eigensolver's
    error on G0 (the Weyl products of exact_trig.sample_det rely on them as upper bounds)."""
    nr = rows.shape[0]
    G = np.empty((nr, nr))
    kinematics.gram(Jr, rows, G)  # (the products commute: G[j, i] is the same sum as G[i, j])
    fro = 0.0
    for i in range(nr):
        for j in range(nr):
            fro += G[i, j] * G[i, j]
    ev = np.linalg.eigvalsh(G)
    for i in range(nr):
        sv[i] = math.sqrt(max(0.0, ev[nr - 1 - i]) + 64.0 * nr * _U * math.sqrt(fro))


@jit
def _same_path(tw: np.ndarray, kk: np.ndarray, tr: np.ndarray, a: int, b: int) -> bool:
    if kk[a] != kk[b] or tr[a] != tr[b]:
        return False
    for r in range(6):
        if tw[a, r] != tw[b, r]:
            return False
    return True


@jit
def _fallback(jac: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool,
              reference: int, rows: np.ndarray, lam0: float, rng: float, tol: float,
              maxit: int, res: np.ndarray, visits: np.ndarray) -> None:
    """The stepping search (docs/derivation.md §1); lo = value - tol (its final bracket), hi unknown
    (inf): the stepping certifies only the no-crossing side. A translation steps by the
    certified radius from 0 (exact_element's whole-range interpolant is issue 16's defect)."""
    out = np.empty(2)
    st = np.empty(2, dtype=np.int64)
    sp = np.empty(2, dtype=np.int64)
    if translation:
        for side in range(2):
            # translation, not the literal True (or False below): a literal argument makes
            # numba compile the whole stepping search once more (element_terms.row_kinds)
            out[side], st[side], sp[side] = exact_direction_certified(
                jac, p0, g, k, translation, 1.0 - 2.0 * side, reference, rows, lam0, rng, tol,
                maxit, 0.0)
    else:
        exact_element(jac, p0, g, k, translation, reference, rows, lam0, rng, tol, maxit, out,
                      st, sp)
    for side in range(2):
        res[side, 0] = out[side]
        found = st[side] == EXACT_FOUND or st[side] == EXACT_TOUCH
        res[side, 1] = max(0.0, out[side] - tol) if found else out[side]
        res[side, 2] = math.inf
        res[side, 3] = st[side]
        visits[side] = sp[side]


@jit
def exact_kernel(q: np.ndarray, twists: np.ndarray, frames0: np.ndarray, tip0: np.ndarray,
                 prismatic: np.ndarray, real: np.ndarray, rows: np.ndarray, reference: int,
                 lam0: float, locs: np.ndarray, which: np.ndarray, cannot: np.ndarray,
                 range_rot: float, range_trans: float, tol: float, maxit: int,
                 value: np.ndarray, lower: np.ndarray, upper: np.ndarray, status: np.ndarray,
                 steps: np.ndarray, method: np.ndarray) -> None:
    """Exact margins of the elements (MarginModel order) with which[e] set.

    Per element and direction (E, 2; 0 = +, 1 = -): ``value`` the margin (inf = not reached
    within the range, 0 = inside the region), [``lower``, ``upper``] its certified enclosure
    (no crossing on [0, lower); lambda_min < lambda_0 at ``upper``, inf when not certified),
    ``status`` the EXACT_* code, ``steps`` subdivision intervals (or stepping steps);
    ``method`` (E,) METHOD_* code."""
    m = q.shape[0]
    E = m + 6 * locs.shape[0]
    nr = rows.shape[0]
    jac, frames, p0 = kinematics.forward_state(q, twists, frames0, tip0, prismatic)
    lam_min = lambda_min_at(jac, p0, reference, rows)
    Jr = np.empty((6, m))
    B = np.empty((6, m))
    C = np.empty((6, m))
    sv = np.empty(nr)
    g = np.zeros(6)
    # Jr alone (k = m: no column); np.bool_: no literal (element_terms.row_kinds)
    element_matrices(jac, p0, g, m, np.bool_(False), reference, Jr, B, C)
    _singular_values(Jr, rows, sv)
    tw = np.zeros((E, 6))
    kk = np.zeros(E, dtype=np.int64)
    tr = np.zeros(E, dtype=np.bool_)
    res = np.empty((2, 4))
    visits = np.zeros(2, dtype=np.int64)
    for e in range(E):
        if not which[e]:
            continue
        k, translation = element_twist(e, m, jac, frames, locs, prismatic, g)
        tw[e] = g
        kk[e] = k
        tr[e] = translation
        rng = range_trans if translation else range_rot
        copy_of = -1
        for e2 in range(e):
            if which[e2] and _same_path(tw, kk, tr, e, e2):
                copy_of = e2
                break
        if lam0 <= 0.0 or lam_min < lam0:
            _fill(e, math.inf if lam0 <= 0.0 else 0.0,
                  EXACT_NOT_REACHED if lam0 <= 0.0 else EXACT_INSIDE, METHOD_SHORTCUT,
                  value, lower, upper, status, steps, method)
        elif cannot[e] or (not translation and k == 0 and reference == 1):
            _fill(e, math.inf, np.int64(EXACT_NOT_REACHED), METHOD_SHORTCUT, value, lower, upper,
                  status, steps, method)
        elif copy_of >= 0:
            for side in range(2):
                value[e, side] = value[copy_of, side]
                lower[e, side] = lower[copy_of, side]
                upper[e, side] = upper[copy_of, side]
                status[e, side] = status[copy_of, side]
                steps[e, side] = 0
            method[e] = METHOD_SHORTCUT
        else:
            _search(jac, p0, g, k, translation, reference, rows, lam0, rng, tol, maxit, Jr, B,
                    C, sv, res, visits)
            method[e] = METHOD_TRIG if visits[0] >= 0 else METHOD_STEPPING
            # not reached: certified only up to the range, except a rotation searched over
            # the whole circle both ways (the path is periodic: no crossing at all)
            circle = not translation and rng >= math.pi and \
                res[0, 3] == EXACT_NOT_REACHED and res[1, 3] == EXACT_NOT_REACHED
            for side in range(2):
                value[e, side] = res[side, 0]
                lower[e, side] = res[side, 1]
                if res[side, 3] == EXACT_NOT_REACHED and not circle:
                    lower[e, side] = rng
                upper[e, side] = res[side, 2]
                status[e, side] = int(res[side, 3])
                steps[e, side] = abs(visits[side])


@jit
def _search(jac: np.ndarray, p0: np.ndarray, g: np.ndarray, k: int, translation: bool,
            reference: int, rows: np.ndarray, lam0: float, rng: float, tol: float, maxit: int,
            Jr: np.ndarray, B: np.ndarray, C: np.ndarray, sv: np.ndarray, res: np.ndarray,
            visits: np.ndarray) -> None:
    """One element: the degree-4 search, else the stepping one (visits then negative)."""
    element_matrices(jac, p0, g, k, translation, reference, Jr, B, C)
    if translation:
        ok = translation_element(jac, p0, g, k, reference, rows, lam0, rng, Jr, B, C, sv, res,
                                 visits)
    elif rng <= math.pi:
        ok = rotation_element(jac, p0, g, k, reference, rows, lam0, rng, Jr, B, C, sv, res,
                              visits)
    else:
        ok = False  # beyond pi the path wraps: the stepping search handles it
    if not ok:
        _fallback(jac, p0, g, k, translation, reference, rows, lam0, rng, tol, maxit, res,
                  visits)
        for side in range(2):
            visits[side] = -visits[side] - 1


@jit
def _fill(e: int, v: float, code: int, how: int, value: np.ndarray, lower: np.ndarray,
          upper: np.ndarray, status: np.ndarray, steps: np.ndarray,
          method: np.ndarray) -> None:
    for side in range(2):
        value[e, side] = v
        lower[e, side] = v
        upper[e, side] = math.inf if v > 0.0 else 0.0
        status[e, side] = code
        steps[e, side] = 0
    method[e] = how
