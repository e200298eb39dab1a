"""Constant tables of the degree-4 exact margins (docs/certified.md §2, items 4, 7, 9).

Built once with numpy at import, read by the numba kernels as compile-time constants:

* ``TAN_POLY`` (9, 9): P(t) = (1 + t^2)^4 p(d), t = tan(d/2), as integer combinations of the
  trigonometric coefficients [a_0, a_1..a_4, b_1..b_4] of p (Re/Im of (1 + i t)^(2k)
  (1 + t^2)^(4-k)); ``TAN_ABS`` its row-wise absolute sums (error propagation).
* ``MONO_TO_BERN_8``, ``MONO_TO_BERN_4``: monomial -> Bernstein coefficients on [0, 1]
  (b_j = sum_{i<=j} C(j,i)/C(D,i) c_i), both non-negative.
* ``CHEB_NODES_4`` (5,): Chebyshev nodes on [0, 1]; ``VAL_TO_BERN_4`` (5, 5): their values ->
  the Bernstein coefficients of the degree-4 interpolant.
"""
from __future__ import annotations

from math import comb

import numpy as np
from numpy.polynomial import polynomial as P


def _tan_poly() -> np.ndarray:
    out = np.zeros((9, 9))
    one_t2 = np.array([1.0, 0.0, 1.0])
    for k in range(5):
        z = np.array([1.0 + 0j])
        for _ in range(2 * k):
            z = P.polymul(z, np.array([1.0, 1j]))
        rest = np.array([1.0])
        for _ in range(4 - k):
            rest = P.polymul(rest, one_t2)
        re = P.polymul(z.real, rest)
        im = P.polymul(z.imag, rest)
        out[k, :len(re)] = re
        if k > 0:
            out[4 + k, :len(im)] = im
    return out


def _mono_to_bern(D: int) -> np.ndarray:
    w = np.zeros((D + 1, D + 1))
    for j in range(D + 1):
        for i in range(j + 1):
            w[j, i] = comb(j, i) / comb(D, i)
    return w


def _val_to_bern(nodes: np.ndarray) -> np.ndarray:
    D = len(nodes) - 1
    basis = np.array([[comb(D, j) * x ** j * (1 - x) ** (D - j) for j in range(D + 1)]
                      for x in nodes])
    return np.linalg.inv(basis)


TAN_POLY = _tan_poly()
TAN_ABS = np.abs(TAN_POLY).sum(axis=0)  # per power of t: sum over the 9 coefficients
MONO_TO_BERN_8 = _mono_to_bern(8)
MONO_TO_BERN_4 = _mono_to_bern(4)
CHEB_NODES_4 = 0.5 * (1.0 - np.cos(np.pi * (np.arange(5) + 0.5) / 5))
VAL_TO_BERN_4 = _val_to_bern(CHEB_NODES_4)
#: the nine equispaced sample angles of a rotation (item 3) and their cos/sin tables
ROT_ANGLES = 2.0 * np.pi * np.arange(9) / 9.0
ROT_COS = np.cos(np.outer(np.arange(5), ROT_ANGLES))
ROT_SIN = np.sin(np.outer(np.arange(5), ROT_ANGLES))
