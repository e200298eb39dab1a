"""Exact single-error margins (docs/derivation.md §1): the true first crossing, never a grid guess.

The exact margin of a coordinate c (a joint theta_j, or a virtual joint alpha of an uncertainty
chain, eq. 6-8) at a configuration is the smallest |delta| > 0 at which lambda_min of J J^T
(eq. 5), moving c alone along +e_c or -e_c, reaches lambda_0. It is what the first-order bounds
gamma_theta (eq. 9) and gamma_alpha (eq. 14) estimate. Searched within R = ``range_rot`` (rad,
default pi) for revolute joints and r* axes and R = ``range_trans`` (m, default 1) for prismatic
joints and t* axes; no crossing within R is ``inf`` (never a large number), 0 when already inside
the singular region D.

Method (:func:`singularity_monitor.core.kernels.exact_stepping.exact_element`): moving one element,
det(J J^T - lambda_0 I) is an exact trigonometric (rotation) or algebraic (translation)
polynomial of degree <= 2 rows; its first root is the first crossing, found by steps that are
certified to contain no root (Taylor bound with a rigorous remainder), so no dip is missed
however narrow, then polished to ``tol`` (1e-10) on the real kinematics. A fallback steps by
the certified radius of docs/derivation.md §2 (a rigorous Lipschitz-type step >= g / K_e).
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING

import numpy as np

from singularity_monitor.core import kinematics
from singularity_monitor.core.elements import VIRTUAL_AXES
from singularity_monitor.core.kernels.common import EXACT_NOT_REACHED, EXACT_UNRESOLVED
from singularity_monitor.core.kernels.exact_margins import exact_kernel
from singularity_monitor.core.kernels.exact_stepping import exact_columns_kernel
from singularity_monitor.errors import ModelError

if TYPE_CHECKING:  # margins -> certified -> this module at run time: the type only here
    from singularity_monitor.core.margins import MarginModel

__all__ = ["ExactMargins", "ExactResult", "ExactSearch", "ExactSolver", "MAXIT", "RANGE_ROT",
           "RANGE_TRANS", "RANGE_TRANS_MAX", "TOL"]

RANGE_ROT = math.pi   # rad
RANGE_TRANS = 1.0     # m
#: The largest translation range accepted (m; the monitor's translation_range maximum): the one
#: test_exact_trig.py checks against a dense independent scan.
RANGE_TRANS_MAX = 1e3
#: Exact margins are polished to this width of the bracket around the first crossing (rad or m);
#: CertifiedModel's defaults are these (certified.EXACT_TOL / EXACT_MAXIT), one definition.
TOL = 1e-10
#: Iteration cap of the exact stepping per direction (a NaN with status 'unresolved' beyond it).
MAXIT = 20000
_EXACT_STATUS = ("found", "not_reached", "inside", "unresolved", "touch")

@dataclass(frozen=True)
class ExactResult:
    """Exact single-error margins (docs/derivation.md §1) of every element."""

    plus: np.ndarray          # (E,) smallest delta > 0 reaching lambda_0 along +e
    minus: np.ndarray         # (E,) smallest |delta| along -e
    status: np.ndarray        # (E, 2) codes, see status_names
    steps: np.ndarray         # (E, 2) subdivision intervals / certified steps used
    #: (E, 2) the certified enclosure of each direction's crossing: no crossing on [0, lower),
    #: lambda_min < lambda_0 at upper (inf: no inside point certified); NaN = unresolved
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    method: np.ndarray | None = None  # (E,) 0 degree-4 search, 1 stepping, 2 shortcut

    @property
    def radius(self) -> np.ndarray:
        """min(lower+, lower-): a certified radius of each element alone (NaN if unresolved)."""
        if self.lower is None:
            return np.full(len(self.plus), np.nan)
        return np.minimum(self.lower[:, 0], self.lower[:, 1])

    @property
    def value(self) -> np.ndarray:
        """min(plus, minus); NaN if either direction is unresolved."""
        return np.minimum(self.plus, self.minus)  # np.minimum propagates NaN

    @property
    def not_reached(self) -> np.ndarray:
        """No crossing within the range in either direction (value inf)."""
        return (self.status == EXACT_NOT_REACHED).all(axis=1)

    def status_names(self) -> list[tuple[str, str]]:
        return [(_EXACT_STATUS[a], _EXACT_STATUS[b]) for a, b in self.status]


@dataclass(frozen=True)
class ExactSearch:
    """Every output of the exact kernel, per element and direction (E, 2; 0 = +, 1 = -):
    ``value`` the published margin; [``lower``, ``upper``] its certified enclosure (no crossing
    on [0, lower); lambda_min < lambda_0 at upper, inf when no such point was certified);
    ``status`` kernels.common.EXACT_* codes; ``steps``; ``method`` (E,) 0 = the degree-4 search,
    1 = the stepping fallback, 2 = a shortcut (cannot change J, inside the region, a copy)."""

    value: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    status: np.ndarray
    steps: np.ndarray
    method: np.ndarray


@dataclass(frozen=True)
class ExactMargins:
    """Exact margins at one configuration; ``inf`` = no crossing within the range."""

    joint_plus: np.ndarray     # (n,) smallest delta > 0 reaching lambda_0 along +e_j
    joint_minus: np.ndarray    # (n,) smallest |delta| along -e_j
    virtual_plus: np.ndarray   # (6 L,) in MarginModel.virtual_names order
    virtual_minus: np.ndarray
    joint_status: np.ndarray | None = None    # (n, 2) kernels.common.EXACT_* codes
    virtual_status: np.ndarray | None = None  # (6 L, 2)

    @property
    def joint(self) -> np.ndarray:
        return np.minimum(self.joint_plus, self.joint_minus)

    @property
    def virtual(self) -> np.ndarray:
        return np.minimum(self.virtual_plus, self.virtual_minus)


class ExactSolver:
    """Exact margins for every joint and virtual joint of ``model`` (its locations)."""

    def __init__(self, model: MarginModel, range_rot: float = RANGE_ROT,
                 range_trans: float = RANGE_TRANS, tol: float = TOL,
                 maxit: int = MAXIT):
        if not (range_rot > 0 and range_trans > 0):
            raise ModelError("the search ranges must be positive")
        if not (math.isfinite(range_rot) and math.isfinite(range_trans)):
            raise ModelError("the search ranges must be finite")
        if range_trans > RANGE_TRANS_MAX:
            raise ModelError(f"translation_range must be <= {RANGE_TRANS_MAX:g} m (the largest "
                             f"range the exact search is proven at), got {range_trans:g}")
        if not (tol > 0 and math.isfinite(tol)):
            raise ModelError("tol must be a finite number > 0")
        self.model = model
        self.lambda_0 = float(model.settings.lambda_0)
        self.range_rot, self.range_trans = float(range_rot), float(range_trans)
        self.tol, self.maxit = float(tol), int(maxit)
        # the kernels' chain (lengths over length_scale): geometry translations are searched
        # and reported in its unit, converted at the boundary with element_length
        chain = model.kernel_chain
        self._scale = float(model.settings.length_scale)
        self._length = np.asarray(model.element_length, dtype=float)
        self._arrays = kinematics.chain_arrays(chain)
        self._rows = np.array(kinematics.ROWS[model.settings.rows], dtype=np.int64)
        self._reference = kinematics.REFERENCES[model.settings.reference]
        self._locs = np.array([chain.location_index(loc) for loc in model.locations],
                              dtype=np.int64)
        plain = replace(model.settings, locations=())
        self._plain = type(model)(model.chain, plain)  # a MarginModel, with no import cycle
        self._aug: dict[str, tuple] = {}  # kernel arrays of the chain augmented at a location
        self._aug_models: dict[str, MarginModel] = {}
        self._idx = {loc: chain.location_index(loc) for loc in chain.locations}

    def _run(self, q: np.ndarray, locs: np.ndarray, which: np.ndarray
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(plus, minus, status, steps) of the elements in ``which`` (physical units): the
        joints first, then the six virtual joints of each location in ``locs``."""
        res = self._search(q, locs, which)
        return res.value[:, 0], res.value[:, 1], res.status, res.steps

    def _search(self, q: np.ndarray, locs: np.ndarray, which: np.ndarray) -> ExactSearch:
        """Every output of the exact kernel for the elements in ``which`` (physical units)."""
        q = self._plain._check(np.asarray(q, dtype=np.float64).reshape(-1))
        E = len(which)
        value, lower, upper = (np.full((E, 2), np.nan) for _ in range(3))
        status = np.full((E, 2), EXACT_UNRESOLVED, dtype=np.int64)
        steps = np.zeros((E, 2), dtype=np.int64)
        method = np.full(E, -1, dtype=np.int64)
        twists, frames0, tip0, prismatic, real = self._arrays
        which = np.ascontiguousarray(which, dtype=np.bool_)
        cannot = self._cannot_change(locs, E)
        n = self.model.chain.n
        # prismatic joints move in metres, geometry translations in the scaled unit: with a
        # length_scale the two get their own search range (one kernel call each)
        parts = [which] if self._scale == 1.0 else \
            [np.where(np.arange(E) < n, which, False), np.where(np.arange(E) >= n, which, False)]
        for k, mask in enumerate(parts):
            rng = self.range_trans if k == 0 else self.range_trans / self._scale
            if mask.any():
                exact_kernel(q, twists, frames0, tip0, prismatic, real, self._rows,
                             self._reference, self.lambda_0, locs, mask, cannot, self.range_rot,
                             rng, self.tol, self.maxit, value, lower, upper, status, steps,
                             method)
        length = self._element_length(locs, E)[:, None]
        return ExactSearch(value * length, lower * length, upper * length, status, steps,
                           method)

    def _cannot_change(self, locs: np.ndarray, E: int) -> np.ndarray:
        """K_e = 0 (constants.cannot_change, as MarginModel's elements carry it) for the joints
        and the virtual joints of ``locs``; a location the model has no elements for: False
        (searched; the search finds such an element's inf itself)."""
        n = self.model.chain.n
        out = np.zeros(E, dtype=np.bool_)
        out[:n] = [not e.affects_jacobian for e in self.model.joint_elements]
        mine = {self._idx[loc]: i for i, loc in enumerate(self.model.locations)}
        for li, loc in enumerate(locs):
            i = mine.get(int(loc))
            if i is not None:
                out[n + 6 * li:n + 6 * li + 6] = [not e.affects_jacobian for e in
                                                  self.model.virtual_elements[6 * i:6 * i + 6]]
        return out

    def _element_length(self, locs: np.ndarray, E: int) -> np.ndarray:
        """element_length for the joints and the virtual joints of ``locs``."""
        n = self.model.chain.n
        out = np.ones(E)
        out[n:] = np.tile([self._scale] * 3 + [1.0] * 3, (E - n) // 6)
        return out

    def elements(self, q: np.ndarray, which: Sequence[int] | None = None) -> ExactResult:
        """Exact margins of every element of the model (or the indices in ``which``) as a
        :class:`ExactResult`."""
        E = self.model.n_joints + 6 * len(self._locs)
        mask = np.zeros(E, dtype=np.bool_)
        mask[list(range(E)) if which is None else [int(i) for i in which]] = True
        res = self._search(q, self._locs, mask)
        return ExactResult(res.value[:, 0], res.value[:, 1], res.status, res.steps, res.lower,
                           res.upper, res.method)

    def joints(self, q: np.ndarray, joints: Sequence[int] | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """(plus, minus) exact margins of the chain's joints (all, or the given indices)."""
        n = self.model.chain.n
        idx = list(range(n)) if joints is None else [int(j) for j in joints]
        which = np.zeros(n, dtype=np.bool_)
        which[idx] = True
        plus, minus, _, _ = self._run(q, np.zeros(0, dtype=np.int64), which)
        return plus[idx], minus[idx]

    def virtual(self, q: np.ndarray, location: str, axes: Sequence[int] = range(6),
                alpha: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(plus, minus) exact margins of the virtual joints at ``location`` (axes 0..5 =
        tx..rz), from the nominal geometry (alpha = 0) unless ``alpha`` is given."""
        if location not in self._idx:
            self.model.chain.location_index(location)  # raises naming the bad location
        axes = [int(a) for a in axes]
        n = self.model.chain.n
        if alpha is None or not np.any(np.asarray(alpha, dtype=float)):
            which = np.zeros(n + 6, dtype=np.bool_)
            which[[n + a for a in axes]] = True
            locs = np.array([self._idx[location]], dtype=np.int64)
            plus, minus, _, _ = self._run(q, locs, which)
            return plus[[n + a for a in axes]], minus[[n + a for a in axes]]
        return self._virtual_at(q, location, axes, np.asarray(alpha, dtype=float))

    def _virtual_at(self, q: np.ndarray, location: str, axes: list[int], alpha: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """Margins from a perturbed geometry: the augmented chain (eq. 16) at (q, alpha)."""
        if alpha.shape != (6,) or not np.isfinite(alpha).all():
            raise ModelError("alpha must be 6 finite numbers (tx, ty, tz, rx, ry, rz)")
        if location not in self._aug:
            self._aug[location] = kinematics.chain_arrays(
                self.model.kernel_chain.with_uncertainty_chain(location))
        twists, frames0, tip0, prismatic, real = self._aug[location]
        q = self._plain._check(np.asarray(q, dtype=np.float64).reshape(-1))
        i = self._idx[location]
        # geometry translations in the kernels' unit (metres / length_scale)
        unit = np.array([self._scale] * 3 + [1.0] * 3)
        x = np.ascontiguousarray(np.concatenate([q[:i], alpha / unit, q[i:]]))
        cols = np.array([i + a for a in axes], dtype=np.int64)
        ranges = np.array([self.range_trans / self._scale if VIRTUAL_AXES[a].startswith("t")
                           else self.range_rot for a in axes])
        k = len(axes)
        plus, minus = np.full(k, np.nan), np.full(k, np.nan)
        status = np.zeros((k, 2), dtype=np.int64)
        steps = np.zeros((k, 2), dtype=np.int64)
        exact_columns_kernel(x, twists, frames0, tip0, prismatic, real, self._rows,
                                self._reference, self.lambda_0, cols, ranges, self.tol,
                                self.maxit, plus, minus, status, steps)
        length = unit[axes]
        return plus * length, minus * length

    def evaluate(self, q: np.ndarray) -> ExactMargins:
        """Exact margins of every joint and every virtual joint of the model at q."""
        n = self.model.chain.n
        which = np.ones(n + 6 * len(self._locs), dtype=np.bool_)
        plus, minus, status, _ = self._run(q, self._locs, which)
        return ExactMargins(plus[:n], minus[:n], plus[n:], minus[n:], status[:n], status[n:])

    def lambda_min_batch(self, m: MarginModel, x: np.ndarray) -> np.ndarray:
        return m.evaluate_batch(x).lambda_min

    def lambda_min_virtual(self, q: np.ndarray, location: str, alpha: np.ndarray) -> np.ndarray:
        """lambda~min of the perturbed Jacobian (eq. 7-8) for each row of q (N, n) with the
        constant geometry error ``alpha`` (6,) at ``location``."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        i = self._idx[location]
        if location not in self._aug_models:
            self._aug_models[location] = type(self.model)(
                self.model.chain.with_uncertainty_chain(location),
                replace(self.model.settings, locations=()))
        aug = self._aug_models[location]
        a = np.broadcast_to(np.asarray(alpha, dtype=float), (q.shape[0], 6))
        return self.lambda_min_batch(aug, np.hstack([q[:, :i], a, q[:, i:]]))

    def lambda_min_joints(self, q: np.ndarray) -> np.ndarray:
        """lambda_min for each row of q (N, n) (no derivatives)."""
        return self.lambda_min_batch(self._plain, np.atleast_2d(q))
