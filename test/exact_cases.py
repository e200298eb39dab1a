"""One arm's exact-margin kernel next to its independent kinematics (test/independent.py), for
the enclosure proofs of test_exact_trig.py and bench/verify_certified.py."""
from __future__ import annotations

import math

import numpy as np
from independent import IndependentArm
from robots import arm_case, our_chain

from singularity_monitor.core import kinematics as K
from singularity_monitor.core.kernels.exact_margins import exact_kernel
from singularity_monitor.core.margins import MarginModel, MarginSettings


class Case:
    """A model, its kernel arrays and the independent arm with the same locations."""

    def __init__(self, name: str, reference: str, rows: str, length_scale: float = 1.0):
        text, base, tip = arm_case(name)
        self.chain = our_chain(text, base, tip)
        locs = ("base",) + tuple(j.name for j in self.chain.joints[1:5:2])
        self.model = MarginModel(self.chain, MarginSettings(
            reference=reference, rows=rows, locations=locs, length_scale=length_scale))
        self.arm = IndependentArm(text, base, tip, locs)
        self.reference, self.rows, self.scale = reference, rows, length_scale
        kc = self.model.kernel_chain
        self.arrays = K.chain_arrays(kc)
        self.rows_idx = np.array(K.ROWS[rows], dtype=np.int64)
        self.locs = np.array([kc.location_index(loc) for loc in locs], dtype=np.int64)
        self.E = self.chain.n + 6 * len(locs)
        self.cannot = np.array([not e.affects_jacobian for e in self.model.elements])
        self.length = np.asarray(self.model.element_length, dtype=float)

    def lam(self, q: np.ndarray, e: int, d: np.ndarray) -> np.ndarray:
        """Independent lambda_min (length-scaled rows) moving element e by each d (physical)."""
        n = self.chain.n
        qs = np.repeat(q[None], len(d), axis=0)
        virt = np.zeros((len(d), self.E - n))
        if e < n:
            qs[:, e] += d
        else:
            virt[:, e - n] = d
        J = self.arm.jacobian(qs, virt, self.reference)
        J[:, :3, :] /= self.scale
        J = J[:, K.ROWS[self.rows], :]
        return np.linalg.eigvalsh(J @ np.swapaxes(J, 1, 2))[:, 0]

    def exact(self, q: np.ndarray, lam0: float, range_trans: float = 1.0) -> tuple:
        E = self.E
        value, lower, upper = (np.full((E, 2), np.nan) for _ in range(3))
        status = np.zeros((E, 2), dtype=np.int64)
        steps = np.zeros((E, 2), dtype=np.int64)
        method = np.zeros(E, dtype=np.int64)
        n = self.chain.n
        for part, rng in ((np.arange(E) < n, range_trans),
                          (np.arange(E) >= n, range_trans / self.scale)):
            exact_kernel(q, *self.arrays, self.rows_idx, K.REFERENCES[self.reference], lam0,
                         self.locs, np.ascontiguousarray(part), self.cannot, math.pi, rng,
                         1e-10, 20000, value, lower, upper, status, steps, method)
        L = self.length[:, None]
        return value * L, lower * L, upper * L, status, method
