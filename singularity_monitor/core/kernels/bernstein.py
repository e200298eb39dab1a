"""First root of a polynomial on [0, 1] from its Bernstein coefficients, with a rigorous error
allowance (docs/certified.md §2, items 7-9).

``e`` bounds the Bernstein coefficients of the difference between the computed polynomial and
the true one; de Casteljau subdivision is a convex combination, so it bounds them on every
sub-interval too, and the polynomial itself there (the Bernstein basis is a partition of unity).
"""
from __future__ import annotations

import numpy as np

from singularity_monitor.core.kernels.common import inline, jit

#: Leaf kinds of :func:`first_root`.
NO_ROOT, ISOLATED, AMBIGUOUS = 0, 1, 2
#: Subdivision depth cap (2^-40 of the piece) and the stack it needs.
MAX_DEPTH = 40
_U = 2.0 ** -53


@inline
def casteljau_split(b: np.ndarray, D: int, left: np.ndarray, right: np.ndarray) -> None:
    """Bernstein coefficients of the two halves [0, 1/2], [1/2, 1]."""
    w = np.empty(D + 1)
    for j in range(D + 1):
        w[j] = b[j]
    for r in range(D + 1):
        left[r] = w[0]
        right[D - r] = w[D - r]
        for j in range(D - r):
            w[j] = 0.5 * (w[j] + w[j + 1])


@inline
def casteljau_value(b: np.ndarray, D: int, u: float) -> float:
    """The polynomial at u in [0, 1]."""
    w = np.empty(D + 1)
    for j in range(D + 1):
        w[j] = b[j]
    for r in range(D):
        for j in range(D - r):
            w[j] = (1.0 - u) * w[j] + u * w[j + 1]
    return w[0]


@jit
def first_root(b0: np.ndarray, D: int, e: float, xtol: float, leaf: np.ndarray) -> tuple:
    """(kind, x_left, x_right, visited): the leftmost interval of [0, 1] not excluded.

    Depth first, left half first, so every interval left of the returned one is excluded (the
    polynomial is > e > 0 there). ISOLATED: exactly one simple root inside (end values of
    opposite signs beyond e, no coefficient within e, one sign variation), ``leaf`` holds the
    interval's coefficients. AMBIGUOUS: the left end is within e of zero, or the interval got
    narrower than xtol (a touch, or two roots closer than xtol). NO_ROOT: all excluded.
    """
    stack = np.empty((MAX_DEPTH + 2, D + 1))
    lo = np.empty(MAX_DEPTH + 2)
    hi = np.empty(MAX_DEPTH + 2)
    depth = np.empty(MAX_DEPTH + 2, dtype=np.int64)
    left = np.empty(D + 1)
    right = np.empty(D + 1)
    for j in range(D + 1):
        stack[0, j] = b0[j]
    lo[0], hi[0], depth[0] = 0.0, 1.0, 0
    top = 1
    visited = 0
    while top > 0:
        top -= 1
        visited += 1
        b = stack[top]
        a, c, dp = lo[top], hi[top], depth[top]
        excluded = True
        near = False
        for j in range(D + 1):
            if b[j] <= e:
                excluded = False
            if abs(b[j]) <= e:
                near = True
        if excluded:
            continue
        if b[0] <= e:
            for j in range(D + 1):
                leaf[j] = b[j]
            return AMBIGUOUS, a, c, visited
        if not near and b[D] < 0.0:
            changes = 0
            for j in range(D):
                if (b[j] > 0.0) != (b[j + 1] > 0.0):
                    changes += 1
            if changes == 1:
                for j in range(D + 1):
                    leaf[j] = b[j]
                return ISOLATED, a, c, visited
        if c - a < xtol or dp >= MAX_DEPTH:
            for j in range(D + 1):
                leaf[j] = b[j]
            return AMBIGUOUS, a, c, visited
        casteljau_split(b, D, left, right)
        mid = 0.5 * (a + c)
        for j in range(D + 1):
            stack[top, j] = right[j]
            stack[top + 1, j] = left[j]
        lo[top], hi[top], depth[top] = mid, c, dp + 1
        lo[top + 1], hi[top + 1], depth[top + 1] = a, mid, dp + 1
        top += 2
    return NO_ROOT, 1.0, 1.0, visited


@jit
def polish(leaf: np.ndarray, D: int, e: float) -> tuple:
    """(u, u_lo, u_hi, lo_ok, hi_ok) in an isolating leaf's own [0, 1]: the root by Illinois on
    the interpolant, and the narrowest bracket around it (widened x10 from 1e-13) whose ends are
    certified against the allowance e: value > e at u_lo (with the leaf's single root, no root
    in [0, u_lo)) and < -e at u_hi; lo_ok / hi_ok say whether that end is certified."""
    a, c = 0.0, 1.0
    fa, fc = leaf[0], leaf[D]
    side = 0
    u = 0.5
    for _ in range(100):
        u = (a * fc - c * fa) / (fc - fa)
        if not (a < u < c):
            u = 0.5 * (a + c)
        fu = casteljau_value(leaf, D, u)
        if fu == 0.0 or c - a <= 1e-15:
            break
        if fu > 0.0:
            a, fa = u, fu
            if side == 1:
                fc *= 0.5
            side = 1
        else:
            c, fc = u, fu
            if side == -1:
                fa *= 0.5
            side = -1
    big = 0.0
    for j in range(D + 1):
        big = max(big, abs(leaf[j]))
    allow = e + 4.0 * (D + 1) * _U * big  # the evaluation's own rounding
    u_lo, u_hi = 0.0, 1.0
    lo_ok = leaf[0] > allow
    hi_ok = leaf[D] < -allow
    w = 1e-13
    found_lo = False
    found_hi = False
    while w < 1.0 and not (found_lo and found_hi):
        if not found_lo and u - w > 0.0 and casteljau_value(leaf, D, u - w) > allow:
            u_lo, found_lo, lo_ok = u - w, True, True
        if not found_hi and u + w < 1.0 and casteljau_value(leaf, D, u + w) < -allow:
            u_hi, found_hi, hi_ok = u + w, True, True
        w *= 10.0
    return u, u_lo, u_hi, lo_ok, hi_ok
