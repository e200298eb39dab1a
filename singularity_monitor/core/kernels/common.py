"""What the kernels share: the numba decorators, the rounding allowances and the status codes.

The allowances (SAFETY, ROUND_FRO, SHRINK) are the margins every certificate keeps against the
last bits of the arithmetic (docs/derivation.md §2); the codes are what the kernels write into their
integer status outputs.
"""
from __future__ import annotations

import numba as nb

jit = nb.njit(cache=True, nogil=True, fastmath=False, error_model="numpy")
#: Small hot helpers are inlined at the numba level: no call, no reference counting of their
#: array arguments (which cost more than their arithmetic).
inline = nb.njit(cache=True, nogil=True, fastmath=False, error_model="numpy", inline="always")

#: Rounding allowance on lambda_1 - lambda_0 (relative to max(1, lambda_max)): the eigensolver's
#: backward error is a few ulps of ||G||, so a certificate never relies on the last digits.
SAFETY = 1e-12
#: Rounding allowance on ||D_e||_F^2 relative to (|omega_e|^2 + |nu_e|^2) tr(J J^T).
ROUND_FRO = 1e-14
#: Every certified scale is multiplied by this: a bound that is exact at its boundary (D' at its
#: fixed point, C at its root) must not rely on the last bits of the arithmetic.
SHRINK = 1.0 - 1e-9
#: Evaluations of the D' relaxation per single-element radius and per box (bound_dprime).
SINGLE_EVALS = 5
BOX_EVALS = 12
#: Outcome codes of the box (docs/derivation.md §4).
CERTIFIED, NOT_CERTIFIED, UNSAFE = 0, 1, 2
#: Box status codes: why a box scale is NaN.
BOX_OK, BOX_NO_CONSTANTS, BOX_OUTSIDE_LIMITS = 0, 1, 2
#: Exact-margin status codes per direction.
EXACT_FOUND, EXACT_NOT_REACHED, EXACT_INSIDE, EXACT_UNRESOLVED, EXACT_TOUCH = 0, 1, 2, 3, 4
