"""The uncertainty box's outcome (docs/derivation.md §4): the one rule and the one list of its
names, without the compiled kernels (the output schema uses them per tick)."""
from __future__ import annotations

import numpy as np

from singularity_monitor.core.kernels.common import CERTIFIED, NOT_CERTIFIED, UNSAFE

__all__ = ["OUTCOMES", "box_outcome"]

#: Outcome names by code: OUTCOMES[box_outcome(...)] - the one list every consumer (analyze,
#: validate, the monitor's diagnostics) names them from.
OUTCOMES = ("certified", "not_certified", "unsafe")

def box_outcome(lambda_min: float | np.ndarray, lambda_0: float, scale: float | np.ndarray
                ) -> np.ndarray:
    """The box's outcome code (docs/derivation.md §4) from lambda_min and the certified scale, for
    one configuration (0-d result) or many (arrays): UNSAFE where the nominal configuration
    is inside the region (a point of every box), else CERTIFIED where scale >= 1, else
    NOT_CERTIFIED (a NaN scale too). The one rule: a witness search (CertifiedModel) can
    only turn NOT_CERTIFIED into UNSAFE afterwards.

    With lambda_0 <= 0 the region {lambda_min < lambda_0} of a positive semi-definite J J^T is
    empty, so nothing is inside it: a lambda_min that rounds slightly below 0 (a rank-deficient
    chain) is not "unsafe", and the kernel's certificate there (scale inf) decides."""
    if lambda_0 > 0.0:
        return np.where(lambda_min < lambda_0, UNSAFE,
                        np.where(scale >= 1.0, CERTIFIED, NOT_CERTIFIED))
    return np.where(scale >= 1.0, CERTIFIED, NOT_CERTIFIED)
