"""Certified and exact margins, and the guaranteed answer for all errors at once (issue 9).

API
---
::

    unc = Uncertainty(joint=0.01, translation=0.005, rotation=0.01, translation_range=1.0)
    cm = CertifiedModel(model, unc)          # once per (MarginModel, Uncertainty)
    res = cm.evaluate(q)                     # one configuration -> Certified
    bat = cm.evaluate_batch(qs)              # N configurations -> BatchCertified
    ex = cm.exact(q)                         # exact margins alone -> ExactResult

*Elements* (E of them) are, in MarginModel order, ``model.joint_names`` (every real joint) then
``model.virtual_names`` (tx, ty, tz, rx, ry, rz of every configured location); ``cm.names``
spells them ``joint`` and ``location/axis``; ``cm.units`` is "rad" (revolute, continuous, r*)
or "m" (prismatic, t*).

Per element, three numbers (all in the element's unit):

* ``first_order``: the paper's estimate (eq. 9, 14), exactly ``MarginModel.evaluate``'s margins.
* ``exact`` (docs/derivation.md §1): the smallest |delta| > 0 at which lambda_min(J J^T) = lambda_0
  moving that element alone, searched both ways within +-pi (rotations) or
  +-``translation_range`` (translations, prismatic joints), by certified stepping polished to
  1e-10. ``inf`` = not reached within the range (``exact_not_reached`` is set); 0 = already
  inside the singular region; NaN = unresolved (``ExactResult.status`` /
  ``status_names()`` say why per direction; never seen in tests).
* ``certified`` (§2): a radius within which lambda_min >= lambda_0 is guaranteed for that element
  alone: max(bound C, bound D'). 0 inside the region (or at it, within rounding); ``inf`` for an
  element that provably cannot change J (``cm.cannot_change``: K_e = 0 in constants.py, e.g. a
  geometry error after the last joint with the spatial reference, the last joint with the
  spatial reference, a translation with rows = rotation). Never NaN: the single-element radii
  bound the second derivative along the element's own path (kernels.element_terms.element), which
  needs no joint limits; non-finite kinematics raise KinematicsError instead.

For the uncertainty box (every joint by up to ``joint``, every t* by ``translation``, every r* by
``rotation``, all at once): ``box_scale`` = the largest certified s (the box scaled by s is
guaranteed outside the region; s >= 1: the configured uncertainty is safe; inf when the box is
empty): the max of bounds C, D' and the congruence certificate (``box_scale_k``,
:mod:`singularity_monitor.core.kernels.congruence`, issue 17 §2), NaN with ``box_reason``
when no certificate can be given (an unlimited prismatic joint, or a prismatic joint beyond its
limits); ``outcome`` = "certified" (s >= 1), "unsafe" (a witness: a point of the box,
re-evaluated with the real kinematics, with lambda_min < lambda_0) or "not_certified"
(neither); ``witness`` = None or :class:`Witness`; ``unsafe_scale`` = s_u, the smallest scale
with a known point inside the region (:meth:`CertifiedModel.unsafe_scale`, searched within
UNSAFE_FACTOR times the box when not certified), with ``unsafe_witness``.

Batch (:class:`BatchCertified`, ``evaluate_batch(qs, witness=True, keep_witness=False,
first_order=False)``): ``radius`` (N, E), ``box_scale`` (N,), ``outcome`` (N,) codes (0
certified, 1 not_certified, 2 unsafe), ``witness_lambda`` (N,) (lambda_min at the witness
search's best point; the nominal lambda_min inside the region; NaN where no search ran), the
box status (N,), lambda_min, and with ``first_order=True`` the first-order margins and dlambda
(N, E); with ``keep_witness=True`` the witness points (N, E).

Kernels (for a tick that wants one call): ``kernels.tick.tick_kernel(q,
*cm.tick_args(), eig, dcol, mcol, dloc, mloc, radius, lamprime, box)`` writes exactly
``margins_kernel``'s outputs (bit for bit) plus the radii and box = [scale, scale_C, scale_D',
status(, scale_congruence)] from one forward kinematics;
``tick_batch_kernel`` over rows; ``warm_up()`` compiles them.

Nothing here imports ROS; bad input raises :class:`~singularity_monitor.errors.ModelError` or
:class:`~singularity_monitor.errors.KinematicsError`.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from singularity_monitor.core import kinematics
from singularity_monitor.core.constants import ChainConstants, chain_constants
from singularity_monitor.core.exact import MAXIT as EXACT_MAXIT
from singularity_monitor.core.exact import TOL as EXACT_TOL
from singularity_monitor.core.exact import ExactResult, ExactSolver
from singularity_monitor.core.kernels import tick
from singularity_monitor.core.kernels.common import (
    BOX_NO_CONSTANTS,
    BOX_OK,
    BOX_OUTSIDE_LIMITS,
    NOT_CERTIFIED,
    UNSAFE,
)
from singularity_monitor.core.kernels.radii import pack_certified
from singularity_monitor.core.kernels.tick import element_kernel
from singularity_monitor.core.kernels.witness import (
    aug_lambda,
    witness_batch_kernel,
    witness_kernel,
)
from singularity_monitor.core.outcomes import OUTCOMES, box_outcome
from singularity_monitor.errors import KinematicsError, ModelError

if TYPE_CHECKING:  # margins imports this module at run time
    from singularity_monitor.core.margins import MarginModel

__all__ = ["BatchCertified", "Certified", "CertifiedModel", "ExactResult", "OUTCOMES",
           "Uncertainty", "Witness", "EXACT_MAXIT", "EXACT_TOL", "WITNESS_STEPS", "box_outcome",
           "certified_radius"]

#: Projected-gradient steps of the witness search after the first-order worst corner.
WITNESS_STEPS = 6
#: The unsafe-scale search (issue 17 §2) looks for a witness within this many times the stated
#: box; the box status is WARN when it finds one there (live/diagnostics.box_status).
UNSAFE_FACTOR = 2.0
#: Bisection steps that move a witness towards the box centre along its ray (smaller s_u).
UNSAFE_SHRINK_STEPS = 12

_BOX_REASONS = {
    BOX_OUTSIDE_LIMITS: "a prismatic joint is beyond its position limits, which the box "
                           "constants (docs/derivation.md §3) assume",
}
_EMPTY = np.empty(0)


#: The static arguments of the tick kernels after q: twists, frames0, tip0, prismatic, real,
#: rows, reference, lambda_0, locations, the packed certificate data.
TickArgs = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, int,
                 float, np.ndarray, np.ndarray]




def _nonneg(value: float, what: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ModelError(f"{what} must be a number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v >= 0):
        raise ModelError(f"{what} must be a finite number >= 0, got {value!r}")
    return v


@dataclass(frozen=True)
class Uncertainty:
    """The configured uncertainties (issue 9 §1).

    joint: rad (m for prismatic joints); one value for every joint or one per joint (base to
    tip). translation: m, every t* virtual joint; rotation: rad, every r* virtual joint.
    translation_range: m, the exact-margin search range of translations and prismatic joints.

    Each uncertainty is at most MAX (1e6 rad or m, the monitor's parameter range for them;
    issue 16: 1e308 overflowed the box's w^T N w to inf and made the witness kernel fail with a
    SystemError). Far beyond any real error; up to it the box's sums stay finite.
    """

    #: largest stated uncertainty, rad or m (= the monitor parameters' declared upper bound)
    MAX = 1e6

    joint: float | tuple[float, ...] = 0.0
    translation: float = 0.0
    rotation: float = 0.0
    translation_range: float = 1.0

    def __post_init__(self) -> None:
        def bounded(value: Any, what: str, unit: str) -> float:
            v = _nonneg(value, what)
            if v > self.MAX:
                raise ModelError(f"{what} {value!r} is over the limit of {self.MAX:g} {unit}")
            return v

        if isinstance(self.joint, (list, tuple, np.ndarray)):
            object.__setattr__(self, "joint", tuple(bounded(v, "joint uncertainty", "rad or m")
                                                    for v in self.joint))
        else:
            bounded(self.joint, "joint uncertainty", "rad or m")
        bounded(self.translation, "translation uncertainty", "m")
        bounded(self.rotation, "rotation uncertainty", "rad")
        if _nonneg(self.translation_range, "translation_range") <= 0:
            raise ModelError("translation_range must be > 0")

    def weights(self, n_joints: int, n_locations: int) -> np.ndarray:
        """w (E,) in MarginModel element order."""
        if isinstance(self.joint, tuple):
            if len(self.joint) != n_joints:
                raise ModelError(f"joint uncertainty has {len(self.joint)} values, the chain "
                                 f"has {n_joints} joints")
            wj = np.array(self.joint, dtype=float)
        else:
            wj = np.full(n_joints, float(self.joint))
        wv = np.tile([self.translation] * 3 + [self.rotation] * 3, n_locations)
        return np.concatenate([wj, wv.astype(float)])


@dataclass(frozen=True)
class Witness:
    """A point of the uncertainty box and lambda_min there (real kinematics, not a bound)."""

    joints: np.ndarray          # (n,) joint errors, rad or m
    virtual_joints: np.ndarray  # (6 L,) virtual-joint errors in MarginModel.virtual_names order
    lambda_min: float
    #: the point's own box scale max_e |delta_e| / w_e: <= 1 inside the stated box (unsafe),
    #: above 1 a point of a larger box (s_u, issue 17 §2: the stated box is not proven unsafe)
    scale: float = 1.0

    @property
    def inside(self) -> bool:
        """A point of the stated box (the box is unsafe)."""
        return bool(self.scale <= 1.0)

    def to_dict(self) -> dict:
        return {"joints": [float(v) for v in self.joints],
                "virtual_joints": [float(v) for v in self.virtual_joints],
                "lambda_min": float(self.lambda_min), "scale": float(self.scale)}




def certified_radius(taylor: np.ndarray, lower: np.ndarray | None
                     ) -> tuple[np.ndarray, tuple[str, ...]]:
    """The published certified radius of each element: the exact enclosure's lower end
    (``lower`` = ExactResult.radius, same units) where it is available (both are certified:
    the larger is), else the Taylor radius max(C, D'). One rule for evaluate and MarginModel."""
    if lower is None:
        return taylor, ("taylor",) * len(taylor)
    use = np.isfinite(lower) & (lower > taylor) | (np.isinf(lower) & ~np.isinf(taylor))
    out = np.where(use, lower, taylor)
    return out, tuple("exact" if u else "taylor" for u in use)


@dataclass(frozen=True)
class Certified:
    """Everything one configuration yields (see the module docstring for value semantics)."""

    lambda_min: float
    lambda_0: float
    eigenvalues: np.ndarray
    repeated: bool
    names: tuple[str, ...]
    units: tuple[str, ...]
    dlambda: np.ndarray        # (E,) right derivative of lambda_min (eq. 11, 14)
    first_order: np.ndarray    # (E,) the paper's margins
    certified: np.ndarray      # (E,)
    #: (E,) which bound each certified radius is: "exact" (the lower end of the exact
    #: enclosure) or "taylor" (max(C, D'), docs/derivation.md §2, when no exact margin was computed)
    certified_by: tuple[str, ...]
    exact: ExactResult | None
    box_scale: float
    box_scale_c: float
    box_scale_d: float
    box_reason: str | None
    outcome: str
    witness: Witness | None
    #: the congruence certificate alone (kernels/congruence.py; box_scale is the max of
    #: it, C and D'); s_u: the smallest scale with a known witness (inf: none found within
    #: UNSAFE_FACTOR, NaN: not searched) and that witness
    box_scale_k: float = math.nan
    unsafe_scale: float = math.nan
    unsafe_witness: Witness | None = None

    @property
    def singular(self) -> bool:
        return bool(self.lambda_min < self.lambda_0)

    def to_dict(self) -> dict:
        """JSON-ready: per element first_order / exact / certified (null for inf or NaN)."""
        num = lambda v: None if not math.isfinite(v) else float(v)
        ex = self.exact
        out: dict[str, Any] = {"elements": [], "box": {
            "certified_scale": num(self.box_scale),
            "unsafe_scale": num(self.unsafe_scale),
            "outcome": self.outcome,
            "witness": None if self.witness is None else self.witness.to_dict(),
            "reason": self.box_reason}}
        exact, not_reached = (None, None) if ex is None else (ex.value, ex.not_reached)
        for i, name in enumerate(self.names):
            row: dict[str, Any] = {
                "name": name, "unit": self.units[i], "first_order": num(self.first_order[i]),
                   "certified": num(self.certified[i]), "certified_by": self.certified_by[i]}
            if ex is not None and exact is not None and not_reached is not None:
                row["exact"] = num(exact[i])
                row["exact_not_reached"] = bool(not_reached[i])
                # its own status per direction: an unresolved value is never "unbounded"
                row["exact_status"] = list(ex.status_names()[i])
            out["elements"].append(row)
        return out


@dataclass(frozen=True)
class BatchCertified:
    """:class:`Certified` for N configurations as arrays (no exact margins)."""

    lambda_min: np.ndarray     # (N,)
    eigenvalues: np.ndarray    # (N, rows)
    first_order: np.ndarray | None  # (N, E) with evaluate_batch(first_order=True), else None
    dlambda: np.ndarray | None      # (N, E) likewise (lambda' of eq. 11 / 14)
    radius: np.ndarray         # (N, E) certified radii
    box_scale: np.ndarray      # (N,)
    box_status: np.ndarray     # (N,) kernels.common.BOX_* codes
    outcome: np.ndarray        # (N,) 0 certified, 1 not_certified, 2 unsafe
    witness_lambda: np.ndarray  # (N,) lambda_min at the witness search's best point, or NaN
    witness_delta: np.ndarray | None = None  # (N, E) that point (element order), or None


@dataclass
class CertifiedModel:
    """A built MarginModel plus an :class:`Uncertainty`, prepared once (constants, box, maps).

    Static facts: ``names``, ``units``, ``weights`` (E,), ``cannot_change`` (E,) bool,
    ``reasons`` (E,) (None, or why an element's global constants are unbounded - the
    single-element radii never need them, see kernels.element_terms.element), ``box_reason``
    (None, or why the box has no certificate), ``constants`` (docs/derivation.md §3).
    """

    model: MarginModel
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    witness_steps: int = WITNESS_STEPS
    exact_tol: float = EXACT_TOL
    exact_maxit: int = EXACT_MAXIT

    def __post_init__(self) -> None:
        model = self.model
        # the kernels' chain (lengths over length_scale); geometry translations move in its
        # unit: their weights are divided by element_length here, their outputs multiplied
        chain, st = model.kernel_chain, model.settings
        self._length: np.ndarray = np.asarray(model.element_length, dtype=float)
        if not bool(np.all(chain.is_real)):
            raise ModelError("certified margins need a MarginModel on a chain of real joints")
        if not (self.exact_tol > 0 and math.isfinite(self.exact_tol)):
            raise ModelError("exact_tol must be a finite number > 0")
        self.chain = chain
        self.lambda_0 = float(st.lambda_0)
        self.locations = tuple(model.locations)
        self._arrays = kinematics.chain_arrays(chain)
        self._rows = np.array(kinematics.ROWS[st.rows], dtype=np.int64)
        self._reference = kinematics.REFERENCES[st.reference]
        self._locs = np.array([chain.location_index(loc) for loc in self.locations], dtype=np.int64)
        self.constants: ChainConstants = chain_constants(chain, self.locations, st.reference,
                                                         st.rows)
        table = self.constants.elements
        self.names = table.names
        n = chain.n
        self.n = n
        self.units = tuple(("rad" if table.rotation[e] else "m") for e in range(table.size))
        #: the box half-widths in physical units (rad, m); ``_w`` in the kernels' units
        self.weights = self.uncertainty.weights(n, len(self.locations))
        self._w = self.weights / self._length
        self.cannot_change = self.constants.cannot_change.copy()
        self.reasons = tuple(None if math.isfinite(self.constants.N0[e, e]) else
                             "global bound unbounded: " + ", ".join(self.constants.unlimited)
                             + " has no position limits" for e in range(table.size))
        self.b0, self.b1, self.box_reason = self.constants.box(self._w)
        self._box_static = BOX_OK if self.box_reason is None else BOX_NO_CONSTANTS
        # positions are compared with the limits in metres (a prismatic joint's position is
        # never scaled by length_scale; constants.reach is a length in the scaled unit)
        self._limit = np.where(chain.is_prismatic, self.constants.limit[:n], np.inf)
        self._range_trans = float(self.uncertainty.translation_range)
        self._exact: ExactSolver | None = None
        self._aug: tuple[tuple, np.ndarray, np.ndarray] | None = None
        self._tick = self.tick_args()

    # -- shared plumbing ------------------------------------------------------------------------

    @property
    def size(self) -> int:
        return len(self.names)

    def _check(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64)
        if q.shape[-1] != self.n:
            raise ModelError(f"expected {self.n} joint positions, got {q.shape[-1]}")
        if not np.isfinite(q).all():
            raise ModelError("joint positions contain NaN or inf")
        return q

    def tick_args(self) -> TickArgs:
        """The static arguments of kernels.tick.tick_kernel after q."""
        twists, frames0, tip0, prismatic, real = self._arrays
        cert = pack_certified(self._w, self.cannot_change, self.b0, self.b1,
                                 self._box_static, self._limit)
        return (twists, frames0, tip0, prismatic, real, self._rows, self._reference,
                self.lambda_0, self._locs, cert)

    def _augmented(self) -> tuple[tuple, np.ndarray, np.ndarray]:
        """The chain with every uncertainty chain written in, and the column maps."""
        if self._aug is None:
            aug = self.chain
            for loc in self.locations:
                aug = aug.with_uncertainty_chain(loc)
            index = {name: i for i, name in enumerate(aug.names)}
            col_of = np.array([index[nm] for nm in self.names], dtype=np.int64)
            joint_col = col_of[:self.n].copy()
            self._aug = (kinematics.chain_arrays(aug), col_of, joint_col)
        return self._aug

    def _box_reason(self, status: int) -> str | None:
        if status == BOX_OK:
            return None
        if status == BOX_NO_CONSTANTS:
            return self.box_reason
        return _BOX_REASONS[status]

    # -- one configuration ----------------------------------------------------------------------

    def evaluate(self, q: Iterable[float], exact: bool = True, witness: bool = True
                 ) -> Certified:
        """Margins, certified radii, box scale, outcome (+ exact margins and the witness)."""
        q = self._check(np.asarray(q, dtype=np.float64).reshape(-1))
        nr, m, nl, E = len(self._rows), self.n, len(self._locs), self.size
        # one buffer, viewed as the kernel's outputs: no concatenation afterwards
        buf = np.empty(nr + 3 * E + 5)
        eig, dl, fo = buf[:nr], buf[nr:nr + E], buf[nr + E:nr + 2 * E]
        radius, box = buf[nr + 2 * E:nr + 3 * E], buf[nr + 3 * E:]
        mult = tick.tick_kernel(q, *self._tick, eig, dl[:m], fo[:m], dl[m:].reshape(nl, 6),
                                fo[m:].reshape(nl, 6), radius, _EMPTY, box)
        if not math.isfinite(eig[0]) or np.isnan(radius).any():
            raise KinematicsError("non-finite numbers in the certified kernel at this "
                                  "configuration")
        lamprime = dl.copy()  # the kernels' units: the witness corner's signs
        self._to_physical(radius, fo, dl)
        status = int(box[3])
        scale = float(box[0])
        wit = unsafe = None
        s_u = math.nan
        code = int(box_outcome(eig[0], self.lambda_0, scale))
        outcome = OUTCOMES[code]
        if code == UNSAFE:
            wit = unsafe = Witness(np.zeros(m), np.zeros(6 * nl), float(eig[0]), 0.0)
            s_u = 0.0
            # (delta = 0 is a point of every box: the nominal configuration itself)
        elif code == NOT_CERTIFIED:
            if witness and np.any(self.weights > 0):
                s_u, unsafe = self.unsafe_scale(q, lamprime)
                if unsafe is not None and unsafe.inside:
                    outcome = "unsafe"
                    wit = unsafe
        ex = self.exact(q) if exact else None
        radius, source = certified_radius(radius, None if ex is None else ex.radius)
        return Certified(
            lambda_min=float(eig[0]), lambda_0=self.lambda_0, eigenvalues=eig,
            repeated=mult > 1, names=self.names, units=self.units, dlambda=dl,
            first_order=fo, certified=radius, certified_by=source, exact=ex,
            box_scale=scale, box_scale_c=float(box[1]), box_scale_d=float(box[2]),
            box_reason=self._box_reason(status), outcome=outcome, witness=wit,
            box_scale_k=float(box[4]), unsafe_scale=s_u, unsafe_witness=unsafe)

    def _to_physical(self, *element_arrays: np.ndarray) -> None:
        """Kernel units -> physical, in place: lengths of geometry translations (radii,
        margins) times length_scale; the last array, a per-length rate (dlambda), divided."""
        if np.all(self._length == 1.0):
            return
        *lengths, rate = element_arrays
        for a in lengths:
            a *= self._length
        if rate.size:
            rate /= self._length

    def witness(self, q: np.ndarray, lamprime: np.ndarray | None = None
                ) -> tuple[np.ndarray, float]:
        """(delta (E,) in physical units, lambda_min there): the witness search of
        docs/derivation.md §4 at q, from the corner -sign(lamprime) w (lamprime in the kernels'
        units; default: the first-order derivatives at q)."""
        q = self._check(np.asarray(q, dtype=np.float64).reshape(-1))
        if lamprime is None:
            lamprime = self.evaluate(q, exact=False, witness=False).dlambda * self._length
        (twists, frames0, tip0, prismatic, real), col_of, joint_col = self._augmented()
        delta = np.empty(self.size)
        lam = witness_kernel(q, col_of, joint_col, twists, frames0, tip0, prismatic, real,
                                self._rows, self._reference, self.lambda_0, self._w,
                                np.ascontiguousarray(lamprime, dtype=np.float64),
                                int(self.witness_steps), delta)
        return delta * self._length, float(lam)

    def _lambda_at(self, q: np.ndarray, delta: np.ndarray) -> float:
        """lambda_min with the errors delta (E,, kernels' units) on the augmented chain (the
        witness search's own evaluation: real kinematics, not a bound)."""
        (twists, frames0, tip0, prismatic, real), col_of, joint_col = self._augmented()
        x = np.zeros(twists.shape[0])
        x[joint_col] = q
        np.add.at(x, col_of, delta)
        nr, mc = len(self._rows), twists.shape[0]
        return float(aug_lambda(x, twists, frames0, tip0, prismatic, real, self._rows,
                                    self._reference, self.lambda_0, np.empty(nr),
                                    np.empty(mc), np.empty(mc)))

    def unsafe_scale(self, q: np.ndarray, lamprime: np.ndarray | None = None,
                     factor: float = UNSAFE_FACTOR) -> tuple[float, Witness | None]:
        """(s_u, its witness): the smallest box scale at which a point inside the region is
        known (issue 17 §2), with the witness search of docs/derivation.md §4 in the stated box,
        then (none found) in the box scaled by ``factor``; the point found is then moved towards the
        centre along its ray by bisection on lambda_min < lambda_0 (each step re-evaluated with
        the real kinematics). Its scale max_e |delta_e| / w_e is s_u (<= 1: the stated box is
        unsafe). (inf, None) when no point is found within ``factor``."""
        q = self._check(np.asarray(q, dtype=np.float64).reshape(-1))
        if lamprime is None:
            lamprime = self.evaluate(q, exact=False, witness=False).dlambda * self._length
        active = self._w > 0
        if not active.any():
            return math.inf, None
        (twists, frames0, tip0, prismatic, real), col_of, joint_col = self._augmented()
        lp = np.ascontiguousarray(lamprime, dtype=np.float64)
        for f in (1.0, float(factor)) if factor > 1.0 else (1.0,):
            delta = np.empty(self.size)
            lam = witness_kernel(q, col_of, joint_col, twists, frames0, tip0, prismatic,
                                    real, self._rows, self._reference, self.lambda_0,
                                    self._w * f, lp, int(self.witness_steps), delta)
            if lam < self.lambda_0:
                break
        else:
            return math.inf, None
        lo, hi = 0.0, 1.0  # lambda_min(hi delta) < lambda_0 is known
        for _ in range(UNSAFE_SHRINK_STEPS):
            mid = 0.5 * (lo + hi)
            val = self._lambda_at(q, mid * delta)
            if val < self.lambda_0:
                hi, lam = mid, val
            else:
                lo = mid
        delta = hi * delta
        s_u = float(np.max(np.abs(delta[active]) / self._w[active]))
        d = delta * self._length
        m = self.n
        return s_u, Witness(d[:m], d[m:], float(lam), s_u)

    def exact(self, q: Iterable[float], which: Sequence[int] | None = None) -> ExactResult:
        """Exact margins (docs/derivation.md §1) of every element, or of the indices in ``which``
        (:class:`~singularity_monitor.core.exact.ExactSolver`, the one implementation)."""
        if self._exact is None:
            self._exact = ExactSolver(self.model, range_trans=self._range_trans,
                                      tol=self.exact_tol, maxit=self.exact_maxit)
        return self._exact.elements(np.asarray(q, dtype=np.float64), which)

    # -- many configurations --------------------------------------------------------------------

    def evaluate_batch(self, qs: np.ndarray, witness: bool = True, keep_witness: bool = False,
                       first_order: bool = False) -> BatchCertified:
        """Certified radii, box scale and outcome for every row of qs (N, n).

        ``first_order``: also return the first-order margins and dlambda (N, E) (the same
        kernel computes them; off by default because they double the memory traffic)."""
        qs = self._check(np.atleast_2d(qs))
        N, nr, m, nl, E = qs.shape[0], len(self._rows), self.n, len(self._locs), self.size
        eig = np.empty((N, nr))
        dl, fo = np.empty((N, E)), np.empty((N, E))
        radius, box = np.empty((N, E)), np.empty((N, 4))
        mult = np.empty(N, dtype=np.int64)
        tick.tick_batch_kernel(qs, *self._tick, eig, dl[:, :m], fo[:, :m],
                               dl[:, m:].reshape(N, nl, 6), fo[:, m:].reshape(N, nl, 6), radius,
                               np.empty((N, 0)), box, mult)
        lamprime = dl.copy() if witness else dl  # the kernels' units: the corners' signs
        if first_order:
            self._to_physical(radius, fo, dl)
        else:
            self._to_physical(radius, dl[:0])
        lam = eig[:, 0].copy()
        scale = box[:, 0].copy()
        outcome = box_outcome(lam, self.lambda_0, scale).astype(np.int8)
        wl = np.where(outcome == UNSAFE, lam, np.nan)
        wd = np.zeros((N, E)) if keep_witness else None
        todo = np.flatnonzero(outcome == NOT_CERTIFIED)
        if witness and todo.size and np.any(self.weights > 0):
            (twists, frames0, tip0, prismatic, real), col_of, joint_col = self._augmented()
            deltas = np.zeros((todo.size, E))
            vals = np.empty(todo.size)
            # corner signs from the first-order right derivatives (lambda'_e if simple)
            witness_batch_kernel(qs[todo], col_of, joint_col, twists, frames0, tip0,
                                    prismatic, real, self._rows, self._reference,
                                    self.lambda_0, self._w, lamprime[todo],
                                    int(self.witness_steps), deltas, vals)
            wl[todo] = vals
            outcome[todo[vals < self.lambda_0]] = UNSAFE
            if wd is not None:
                wd[todo] = deltas * self._length
        return BatchCertified(
            lambda_min=lam, eigenvalues=eig, first_order=fo if first_order else None,
            dlambda=dl if first_order else None, radius=radius, box_scale=scale,
            box_status=box[:, 3].astype(np.int8), outcome=outcome, witness_lambda=wl,
            witness_delta=wd)

    # -- inspection -----------------------------------------------------------------------------

    def element_quantities(self, q: np.ndarray) -> dict:
        """lambda'_e, ||D_e||_F, N_ee (along e alone), b_ke, reference twists at q (tests)."""
        q = self._check(np.asarray(q, dtype=np.float64).reshape(-1))
        nr, E = len(self._rows), self.size
        lam, xe = np.empty(nr), np.empty((6, nr))
        dl, fro, nn = np.empty(E), np.empty(E), np.empty(E)
        bk, tw = np.empty((E, nr)), np.empty((E, 6))
        twists, frames0, tip0, prismatic, real = self._arrays
        element_kernel(q, twists, frames0, tip0, prismatic, real, self._rows,
                          self._reference, self._locs, lam, xe, dl, fro, nn, bk, tw)
        return {"eigenvalues": lam, "eigenvectors": xe, "dlambda": dl, "frobenius": fro,
                "n_path": nn, "b": bk, "twist": tw}
