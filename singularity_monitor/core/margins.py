"""lambda_min, Theorem 1 and Theorem 2 margins: the one result type and the one way to get it.

:class:`MarginModel` is built once per (chain, settings) and owns every derived fact of that
chain: its elements (:mod:`~singularity_monitor.core.elements`: keys, units, which cannot
change J), its notes (with a code and a severity, never matched by wording), whether it is
always singular, and the fields it outputs (:mod:`~singularity_monitor.core.schema`). It
evaluates one configuration (:meth:`MarginModel.evaluate` -> :class:`Margins`: the monitor's
tick and the CLI) or many (:meth:`MarginModel.evaluate_batch` -> :class:`BatchMargins`:
replay). Both run the same compiled kernel (:mod:`~singularity_monitor.core.kinematics`).

Margin rules (eq. 9 and 14): 0 when lambda_min < lambda_0 (already inside the singular region
D of eq. 5); unbounded (``inf``; ``null`` in JSON) when |dlambda| <= DLAMBDA_TOL * max(1,
lambda_max); otherwise (lambda_min - lambda_0) / rate. For a simple lambda_min the rate is
|lambda'|. When lambda_min is repeated (eigenvalues within REPEATED_TOL * max(1, lambda_max) of
it) lambda_min is not differentiable: ``dlambda`` is then the right derivative (the smallest
eigenvalue of X^T d(J J^T) X over the eigenspace X), the left derivative is the largest, the rate
is the faster fall of the two directions, and ``repeated`` is set.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field, replace
from enum import Enum
from typing import Any

import numpy as np

from singularity_monitor.core import kinematics, schema
from singularity_monitor.core.certified import (
    CertifiedModel,
    Uncertainty,
    Witness,
    certified_radius,
)
from singularity_monitor.core.chain import Chain
from singularity_monitor.core.defaults import DEFAULT_LAMBDA_0
from singularity_monitor.core.elements import BASE, VIRTUAL_AXES, Element
from singularity_monitor.core.extremes import Bottleneck, bottleneck
from singularity_monitor.core.kernels import tick
from singularity_monitor.errors import KinematicsError, ModelError

__all__ = ["BASE", "BatchMargins", "DEFAULT_LAMBDA_0", "MarginModel", "MarginSettings", "Margins",
           "ModelNote", "NoteCode", "parse_locations"]



class NoteCode(str, Enum):
    """What a model note is about (consumers test the code, never the wording)."""

    TOOL_FRAME = "tool_frame_no_effect"
    RANK_DEFICIENT = "rank_deficient"


class ModelNote(str):
    """A note about a model: the text, with a :class:`NoteCode` and a severity
    (``info`` or ``warning``). It is a ``str`` so it prints and serialises as its text."""

    code: NoteCode
    severity: str

    def __new__(cls, code: NoteCode, text: str, severity: str = "info") -> ModelNote:
        note = super().__new__(cls, text)
        note.code, note.severity = code, severity
        return note

    def __reduce__(self) -> tuple[type, tuple[object, str, object]]:
        # picklable (a model crosses processes in the fleet's Dask tasks)
        return (ModelNote, (self.code, str(self), self.severity))


@dataclass(frozen=True)
class MarginSettings:
    """What to compute: threshold, Jacobian reference, task rows and uncertainty locations."""

    lambda_0: float = DEFAULT_LAMBDA_0
    reference: str = "spatial"  # spatial | end_effector
    rows: str = "full"  # full | translation | rotation
    locations: tuple[str, ...] | None = None  # None: all (base and after every joint)
    #: metres per length unit of J's linear rows (J's linear rows are divided by it): makes
    #: lambda_0 mean the same on a small and a large arm (docs/core.md, "Choosing lambda_0")
    length_scale: float = 1.0
    #: the stated uncertainties, all errors at once (the certified box, docs/derivation.md §2, §4)
    uncertainty: Uncertainty = field(default_factory=Uncertainty)
    #: also compute the exact single-error margins every tick (~1 ms per configuration)
    exact: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.lambda_0, (int, float)) and math.isfinite(self.lambda_0)
                and self.lambda_0 >= 0):
            raise ModelError(f"lambda_0 must be a finite number >= 0, got {self.lambda_0!r}")
        if self.reference not in kinematics.REFERENCES:
            raise ModelError(f"reference must be one of {', '.join(kinematics.REFERENCES)}, "
                             f"got {self.reference!r}")
        if self.rows not in kinematics.ROWS:
            raise ModelError(f"rows must be one of {', '.join(kinematics.ROWS)}, got {self.rows!r}")
        if self.rows == "translation" and self.reference == "spatial":
            raise ModelError("rows=translation with reference=spatial is the velocity of the point "
                             "at the base origin, not of the tool: use reference=end_effector "
                             "for translation rows")
        if not (isinstance(self.length_scale, (int, float)) and math.isfinite(self.length_scale)
                and self.length_scale > 0):
            raise ModelError(f"length_scale must be a finite number > 0 (metres), got "
                             f"{self.length_scale!r}")


def parse_locations(text: str | Sequence[str] | None) -> tuple[str, ...] | None:
    """'all' | 'none' | 'base,JOINT,...' (or a list) -> None (all), () or the names."""
    if text is None:
        return None
    raw = text.split(",") if isinstance(text, str) else list(text)
    items = [s.strip() for s in raw if s.strip()]
    if items == ["all"]:
        return None
    if items in ([], ["none"]):
        return ()
    return tuple(items)


class _Result:
    """Field values with named views: ``values[name]`` holds a tick field's value(s) or an
    element field's values in element order (joints, then virtual joints)."""

    values: dict[str, Any]
    model: MarginModel

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    def joints(self, name: str) -> np.ndarray:
        """An element field's values for the joints."""
        return self.values[name][..., :self.model.n_joints]

    def virtual(self, name: str) -> np.ndarray:
        """An element field's values for the virtual joints."""
        return self.values[name][..., self.model.n_joints:]

    joint_dlambda = property(lambda self: self.joints("dlambda"), doc="dlambda of the joints")
    joint_margin = property(lambda self: self.joints("margin"), doc="margins of the joints")
    virtual_dlambda = property(lambda self: self.virtual("dlambda"),
                               doc="dlambda of the virtual joints")
    virtual_margin = property(lambda self: self.virtual("margin"),
                              doc="margins of the virtual joints")


@dataclass(eq=False, slots=True)  # built every tick: a frozen init costs 0.6 us more
class Margins(_Result):
    """Everything one configuration yields (:data:`~singularity_monitor.core.schema.FIELDS`).
    Margins are in the element's unit (rad or m); ``inf`` means unbounded. Read-only by
    convention (not frozen, for the per-tick cost)."""

    model: MarginModel
    values: dict[str, Any]
    eigenvalues: np.ndarray

    @property
    def lambda_min(self) -> float:
        return float(self.values["lambda_min"])

    @property
    def lambda_0(self) -> float:
        return float(self.model.settings.lambda_0)

    @property
    def repeated(self) -> bool:
        return bool(self.values["repeated"])

    @property
    def singular(self) -> bool:
        """Inside the singular region D = {0 <= lambda_min < lambda_0} (eq. 5)."""
        return bool(self.lambda_min < self.lambda_0)

    @property
    def joint_names(self) -> tuple[str, ...]:
        return self.model.joint_names

    @property
    def virtual_names(self) -> tuple[tuple[str, str], ...]:
        return self.model.virtual_names

    @property
    def virtual_affects(self) -> np.ndarray:
        return self.model.virtual_affects

    @property
    def notes(self) -> tuple[ModelNote, ...]:
        return self.model.notes

    def bottleneck_joint(self) -> Bottleneck | None:
        """The joint with the smallest margin; None inside the region or when every margin is
        unbounded (:func:`~singularity_monitor.core.extremes.bottleneck`)."""
        return self.model.bottleneck(self.joint_margin, self.singular, virtual=False)

    def bottleneck_virtual_joint(self) -> Bottleneck | None:
        """The virtual joint ('after/axis') with the smallest margin, or None."""
        return self.model.bottleneck(self.virtual_margin, self.singular, virtual=True)

    def to_dict(self) -> dict[str, Any]:
        """The JSON shape of `analyze --json`: the tick fields, then per joint and per virtual
        joint every element field (unbounded: null; a NaN: the field's nan_label, e.g. an
        exact margin the search could not decide is "unresolved")."""
        model = self.model
        out: dict[str, Any] = {}
        for f in model.tick_fields:
            out[f.name] = schema.json_value(self.values[f.name], f.nan_label)
        out.update(lambda_0=self.lambda_0, singular=self.singular,
                   eigenvalues=[float(v) for v in self.eigenvalues])
        efields = model.element_fields
        joints, virtual = [], []
        for k, e in enumerate(model.elements):
            entry: dict[str, Any] = {"name": e.key} if not e.is_virtual else \
                {"after": e.location, "axis": e.axis}
            entry.update({f.name: schema.json_value(self.values[f.name][k], f.nan_label)
                          for f in efields})
            entry["unit"] = e.unit
            if e.is_virtual:
                entry["affects_jacobian"] = e.affects_jacobian
                virtual.append(entry)
            else:
                joints.append(entry)
        out.update(joints=joints, virtual_joints=virtual, notes=list(self.notes))
        return out


@dataclass(frozen=True, eq=False)
class BatchMargins(_Result):
    """:class:`Margins` for N configurations: ``values[name]`` gains a leading N axis."""

    model: MarginModel
    values: dict[str, Any]
    eigenvalues: np.ndarray  # (N, rows)

    @property
    def lambda_min(self) -> np.ndarray:
        return self.values["lambda_min"]

    @property
    def repeated(self) -> np.ndarray:
        return self.values["repeated"]

    @property
    def outside(self) -> np.ndarray:
        """(N,) bool: the tick is outside the singular region (lambda_min >= lambda_0)."""
        return self.values["lambda_min"] >= self.model.settings.lambda_0

    def table(self, cols: Sequence[schema.Column]) -> np.ndarray:
        return schema.table(cols, self.values)

    def row(self, i: int) -> Margins:
        """Configuration i's margins: the values :meth:`MarginModel.evaluate` gives there."""
        return Margins(self.model, {k: (None if v is None else v[i])
                                    for k, v in self.values.items()}, self.eigenvalues[i])


@dataclass(eq=False)
class MarginModel:
    """A chain plus settings, prepared once for the kernel."""

    chain: Chain
    settings: MarginSettings = field(default_factory=MarginSettings)
    #: the outputs: the declared schema (read when the model is built)
    fields: tuple[schema.OutputField, ...] = field(default_factory=lambda: schema.FIELDS)

    def __post_init__(self) -> None:
        self.locations = self._checked_locations()
        self._build_kernel_chain()
        self._build_elements()
        self._build_certifier()
        self._select_fields()
        self.notes: tuple[ModelNote, ...] = self._notes()

    def _checked_locations(self) -> tuple[str, ...]:
        """The uncertainty locations (all when None), each a location of the chain, once."""
        chain, st = self.chain, self.settings
        locations = tuple(chain.locations) if st.locations is None else tuple(st.locations)
        for loc in locations:
            try:
                chain.location_index(loc)
            except ValueError as exc:
                raise ModelError(str(exc)) from None
        if len(set(locations)) != len(locations):
            raise ModelError("a location is listed twice")
        return locations

    def _build_kernel_chain(self) -> None:
        """The kernels' chain and its static arrays."""
        chain, st = self.chain, self.settings
        #: the chain the kernels evaluate: every length divided by length_scale, so its J is the
        #: physical one with the linear rows divided by length_scale (prismatic joints keep
        #: metres: their twists scale); the virtual translations of an uncertainty chain move
        #: in the scaled unit, converted back by element_length
        scale = float(st.length_scale)
        self.kernel_chain = chain if scale == 1.0 else chain.scaled(1.0 / scale)
        self._arrays = kinematics.chain_arrays(self.kernel_chain)
        self._real = self._arrays[4]
        self._rows = np.array(kinematics.ROWS[st.rows], dtype=np.int64)
        self._reference = kinematics.REFERENCES[st.reference]
        self._locs = np.array([chain.location_index(loc) for loc in self.locations],
                              dtype=np.int64)
        self._lambda_0 = float(st.lambda_0)

    def _tool_locations(self) -> set[str]:
        """Locations after the last joint (they move only the tool frame)."""
        return {loc for loc in self.locations
                if self.chain.location_index(loc) == self.chain.n}

    def _build_elements(self) -> None:
        """The elements (joints, then tx..rz of every location), their names and units."""
        chain, locations = self.chain, self.locations
        # A geometry error after the last joint moves only the tool frame: it cannot change the
        # spatial Jacobian (every twist is upstream of it), so its bound is meaningless there.
        # (On a chain of real joints affects_jacobian is set by _build_certifier from the one
        # rule, constants.cannot_change; this is the fallback for chains without certificates.)
        tool = self._tool_locations()
        spatial = self.settings.reference == "spatial"
        self.elements: tuple[Element, ...] = tuple(
            [Element.joint(j.name, j.type) for j in chain.joints if not j.virtual]
            + [Element.virtual(loc, axis, affects_jacobian=not (spatial and loc in tool))
               for loc in locations for axis in VIRTUAL_AXES])
        self.n_joints = int(self._real.sum())
        self.joint_names = tuple(e.key for e in self.elements[:self.n_joints])
        # (location, axis) of every virtual element, in the same order (both are str there)
        self.virtual_names = tuple((loc, axis) for loc in locations for axis in VIRTUAL_AXES)
        self.virtual_keys = tuple(e.key for e in self.elements[self.n_joints:])
        #: physical units per kernel unit of each element: length_scale for the geometry
        #: translations (t* virtual joints), 1 for everything else; element outputs are
        #: converted with it (a length field times it, a per-length field divided by it)
        scale = float(self.settings.length_scale)
        self.element_length = np.array([scale if e.is_virtual and e.is_translation else 1.0
                                        for e in self.elements])
        self._rescale = None
        if scale != 1.0:
            self._rescale = {f.name: self.element_length ** f.length_power
                             for f in self.fields if f.scope is schema.Scope.ELEMENT}

    def _build_certifier(self) -> None:
        """The certified radii and box (docs/derivation.md §2-4) on a chain of real joints (every
        model the nodes and commands build; the augmented chains of the exact search have
        virtual joints and need none), and affects_jacobian from its one rule."""
        self.certifier: CertifiedModel | None = None
        if bool(np.all(self.kernel_chain.is_real)):
            self.certifier = CertifiedModel(self, self.settings.uncertainty)
            self._tick_args = self.certifier.tick_args()
            # affects_jacobian by the one rule: K_e = 0 (constants.cannot_change) - the last
            # joint and the tool frame with the spatial reference, base translations with the
            # end-effector one, every translation with rows = rotation, ...
            assert self.certifier.names == tuple(e.key for e in self.elements)
            self.elements = tuple(replace(e, affects_jacobian=not bool(cannot))
                                  for e, cannot in zip(self.elements,
                                                       self.certifier.cannot_change))
        self.joint_elements = self.elements[:self.n_joints]
        self.virtual_elements = self.elements[self.n_joints:]
        self.virtual_affects = np.array([e.affects_jacobian for e in self.virtual_elements],
                                        dtype=bool)

    def _select_fields(self) -> None:
        """The output fields this model can compute, and their per-tick plumbing."""
        have = {"certified": self.certifier is not None,
                "exact": self.certifier is not None and self.settings.exact}
        self.fields = tuple(f for f in self.fields if f.needs is None or have[f.needs])
        self._computes = tuple((f.name, f.compute) for f in self.fields)
        #: (rows, chain joints, locations, elements): the per-tick buffers' sizes
        self._sizes = (len(self._rows), self.chain.n, len(self._locs), len(self.elements))
        if self._rescale is not None:
            self._rescale = {k: v for k, v in self._rescale.items()
                             if any(f.name == k for f in self.fields)}
        self.tick_fields = schema.tick_fields(self.fields)
        self.element_fields = schema.element_fields(self.fields)
        self.columns = schema.columns(self.elements, self.fields)
        #: the chain has fewer moving joints than task rows: J J^T is singular everywhere
        self.always_singular = self.n_joints < len(self._rows)

    def _notes(self) -> tuple[ModelNote, ...]:
        """What a user should know about this model (tool-frame errors, rank deficiency)."""
        notes = []
        if self.settings.reference == "spatial" and self._tool_locations():
            notes.append(ModelNote(
                NoteCode.TOOL_FRAME, "a geometry error after the last joint (tool frame) "
                "cannot change the spatial Jacobian: its dlambda is 0 and its margin unbounded"))
        if self.always_singular:
            notes.append(ModelNote(
                NoteCode.RANK_DEFICIENT, f"the chain has {self.n_joints} moving joints but the "
                f"task has {len(self._rows)} rows ({self.settings.rows}): J J^T is "
                "rank-deficient, lambda_min = 0 everywhere, always singular; "
                + ("choose rows=translation with reference=end_effector, or rows=rotation "
                   "(python -m singularity_monitor describe suggests settings)"
                   if self.n_joints >= 3 else "monitor a chain of 3 or more joints"),
                severity="warning"))
        return tuple(notes)

    @property
    def n(self) -> int:
        return self.chain.n

    def note(self, code: NoteCode) -> ModelNote | None:
        """The model's note with ``code``, if it has one."""
        return next((n for n in self.notes if n.code is code), None)

    def bottleneck(self, values: np.ndarray, singular: bool, virtual: bool
                   ) -> Bottleneck | None:
        """The bottleneck rule for one tick's (or a run's minimum) ``values`` of the joints or
        the virtual joints: None inside the region (every margin is 0 there)."""
        if singular:
            return None
        return bottleneck(self.virtual_keys if virtual else self.joint_names, values)

    def _check(self, q: np.ndarray) -> np.ndarray:
        q = np.ascontiguousarray(q, dtype=np.float64)
        if q.shape[-1] != self.chain.n:
            raise ModelError(f"expected {self.chain.n} joint positions "
                             f"({', '.join(self.chain.names)}), got {q.shape[-1]}")
        # one configuration: a finite sum of squares proves every value finite (cheaper)
        if not (q.ndim == 1 and math.isfinite(q.dot(q))) and not np.isfinite(q).all():
            raise ModelError("joint positions contain NaN or inf")
        return q

    def _values(self, raw: schema.Raw) -> dict[str, Any]:
        values = {f.name: f.compute(raw) for f in self.fields}
        if self._rescale is not None:
            for name, factor in self._rescale.items():
                values[name] = values[name] * factor
        return values

    def evaluate(self, q: Iterable[float]) -> Margins:
        """Every field at one configuration (positions of the chain's joints, base to tip).

        The per-tick path (the monitor's, ~1 kHz): on a chain of real joints the kernel
        writes dlambda and the margins straight into the element-ordered arrays the result
        keeps (joints, then each location's six axes: views, no copy), and the finiteness
        checks are one dot product each (only a non-finite result looks at every value)."""
        q = self._check(np.asarray(q, dtype=np.float64).reshape(-1))
        nr, m, nl, E = self._sizes
        eig = np.empty(nr)
        radius = box = None
        if self.certifier is not None:  # every joint real: element order = kernel order
            dlambda, margin = np.empty(E), np.empty(E)
            dcol, mcol = dlambda[:m], margin[:m]
            dloc, mloc = dlambda[m:].reshape(nl, 6), margin[m:].reshape(nl, 6)
            radius, box = np.empty(E), np.empty(4)
        else:
            dcol, mcol = np.empty(m), np.empty(m)
            dloc, mloc = np.empty((nl, 6)), np.empty((nl, 6))
        try:
            if self.certifier is None:
                twists, frames0, tip0, prismatic, real = self._arrays
                mult = kinematics.margins_kernel(
                    q, twists, frames0, tip0, prismatic, real, self._rows, self._reference,
                    float(self.settings.lambda_0), self._locs, eig, dcol, mcol, dloc, mloc)
            else:  # margins, certified radii and box scale in one compiled call
                assert radius is not None and box is not None
                mult = tick.tick_kernel(q, *self._tick_args, eig, dcol, mcol, dloc, mloc,
                                        radius, _NO_LAMPRIME, box)
        except Exception as exc:  # noqa: BLE001 - LinAlgError, numba SystemError, ...
            raise _kernel_error(exc) from None
        if self.certifier is None:
            real = self._real
            dlambda = np.concatenate([dcol[real], dloc.reshape(-1)])
            margin = np.concatenate([mcol[real], mloc.reshape(-1)])
        # a sum of squares is finite only if every value is (and NaN only if one is NaN):
        # one dot product each instead of isfinite(...).all() (0.3 us instead of 1 us)
        if not math.isfinite(eig.dot(eig) + dlambda.dot(dlambda)):
            _check_finite(eig, dlambda)
        if radius is not None and math.isnan(radius.dot(radius)):  # radii: >= 0 or inf
            raise KinematicsError("the certified kernel gave NaN radii at this configuration")
        exact = None
        if self.settings.exact and self.certifier is not None:
            ex = self.certifier.exact(q)
            exact = ex.value[None] / self.element_length
            if radius is not None:  # the exact enclosure's lower end, where it is the larger
                radius = certified_radius(radius, ex.radius / self.element_length)[0]
        raw = schema.Raw(eigenvalues=eig[None], multiplicity=np.array([mult]),
                         dlambda=dlambda[None], margin=margin[None],
                         certified=None if radius is None else radius[None],
                         box=None if box is None else box[None],
                         lambda_0=self._lambda_0, exact=exact)
        if self._rescale is None:  # the common case in one pass
            values = {name: compute(raw)[0] for name, compute in self._computes}
        else:
            values = {k: v[0] for k, v in self._values(raw).items()}
        return Margins(self, values, eig)

    def evaluate_batch(self, qs: np.ndarray) -> BatchMargins:
        """Every field for every row of qs (N, n), vectorised in the compiled kernel (exact
        margins, when asked for, one configuration at a time)."""
        qs = self._check(np.atleast_2d(qs))
        n_cfg, nr, m, nl = qs.shape[0], len(self._rows), self.chain.n, len(self._locs)
        E = len(self.elements)
        eig, dcol, mcol = np.empty((n_cfg, nr)), np.empty((n_cfg, m)), np.empty((n_cfg, m))
        dloc, mloc = np.empty((n_cfg, nl, 6)), np.empty((n_cfg, nl, 6))
        mult = np.empty(n_cfg, dtype=np.int64)
        radius = box = None
        try:
            if self.certifier is None:
                twists, frames0, tip0, prismatic, real = self._arrays
                kinematics.margins_batch_kernel(
                    qs, twists, frames0, tip0, prismatic, real, self._rows, self._reference,
                    float(self.settings.lambda_0), self._locs, eig, dcol, mcol, dloc, mloc, mult)
            else:
                radius, box = np.empty((n_cfg, E)), np.empty((n_cfg, 4))
                tick.tick_batch_kernel(qs, *self._tick_args, eig, dcol, mcol, dloc, mloc,
                                       radius, np.empty((n_cfg, 0)), box, mult)
        except Exception as exc:  # noqa: BLE001
            raise _kernel_error(exc) from None
        real = self._real
        _check_finite(eig, dcol[:, real], dloc)
        if radius is not None and np.isnan(radius).any():
            raise KinematicsError("the certified kernel gave NaN radii")
        exact = None
        if self.settings.exact and self.certifier is not None:
            found = [self.certifier.exact(q) for q in qs]
            exact = np.array([ex.value for ex in found]).reshape(n_cfg, E) / self.element_length
            if radius is not None:  # the exact enclosure's lower end, where it is the larger
                lower = np.array([ex.radius for ex in found]).reshape(n_cfg, E)
                radius = np.stack([certified_radius(r, lo / self.element_length)[0]
                                   for r, lo in zip(radius, lower)])
        raw = schema.Raw(eigenvalues=eig, multiplicity=mult,
                         dlambda=np.concatenate([dcol[:, real], dloc.reshape(n_cfg, -1)], axis=1),
                         margin=np.concatenate([mcol[:, real], mloc.reshape(n_cfg, -1)], axis=1),
                         certified=radius, box=box, lambda_0=float(self.settings.lambda_0),
                         exact=exact)
        return BatchMargins(self, self._values(raw), eig)

    def witness(self, q: Iterable[float]) -> Witness | None:
        """The witness search of docs/derivation.md §4 at q - about 0.1-0.3 ms, so not part of a
        tick: a ``Witness`` with ``inside`` (a point of the stated box inside the region: the
        box is unsafe), else the smallest-scale point inside the region found within
        certified.UNSAFE_FACTOR times the box (``scale`` = s_u > 1, issue 17 §2), else None."""
        if self.certifier is None:
            return None
        res = self.certifier.evaluate(q, exact=False, witness=True)
        return res.witness if res.witness is not None else res.unsafe_witness

    def lambda_min(self, q: np.ndarray) -> float:
        """lambda_min of J J^T alone at q (no derivatives)."""
        twists, frames0, tip0, prismatic, real = self._arrays
        try:
            lam = float(kinematics.lambda_min_kernel(self._check(q), twists, frames0, tip0,
                                                     prismatic, real, self._rows,
                                                     self._reference))
        except ModelError:
            raise
        except Exception as exc:  # noqa: BLE001
            raise _kernel_error(exc) from None
        _check_finite(np.array([lam]))
        return lam


_NO_LAMPRIME = np.empty(0)


def _kernel_error(exc: Exception) -> KinematicsError:
    """A failure inside the compiled kernel: no result rather than a wrong one (one line)."""
    return KinematicsError(f"the margins kernel failed: {type(exc).__name__}: {exc}"
                           .splitlines()[0])


def _check_finite(*arrays: np.ndarray) -> None:
    """Eigenvalues and derivatives must be finite (a margin may be inf: unbounded)."""
    if not all(np.isfinite(a).all() for a in arrays):
        raise KinematicsError("the margins kernel returned non-finite eigenvalues or "
                              "derivatives: the chain's numbers are out of double range")
