"""The per-tick output schema: every number a tick publishes, declared once.

Each :class:`OutputField` says what one output is (name, unit, description, scope: one value
per tick or one per element) and how it is computed from the compiled kernel's raw arrays
(:class:`Raw`). Every consumer iterates over :data:`FIELDS` instead of naming outputs itself:

* replay's ``margins.csv`` / Parquet columns (:func:`columns`, :func:`table`);
* the monitor's diagnostics keys (:attr:`OutputField.status_key`) and per-tick topics
  (:attr:`OutputField.topic_slot`);
* ``summary.json``'s per-element minima (:attr:`OutputField.summary`);
* plot labels (:attr:`OutputField.label`) and ``analyze``'s table and JSON.

Adding a metric is one entry here plus its computation; ``docs/design.md`` shows it for the
condition number σmax/σmin.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from singularity_monitor.core.elements import Element, check_unique_keys
from singularity_monitor.core.outcomes import box_outcome
from singularity_monitor.errors import ModelError

__all__ = ["FIELDS", "Column", "OutputField", "Raw", "Scope", "columns", "element_fields",
           "field", "json_value", "table", "tick_fields"]


class Scope(str, Enum):
    """One value per tick, or one value per element (joint or virtual joint) per tick."""

    TICK = "tick"
    ELEMENT = "element"


@dataclass(slots=True)  # not frozen: built every tick, and a frozen init costs 1 us more
class Raw:
    """The compiled kernels' outputs for N configurations (N = 1 for one tick), in the
    kernels' units (the model converts them to rad and m with each field's length power).

    ``dlambda``, ``margin``, ``certified`` and ``exact`` are (N, E) in element order (the
    model's joints, then its virtual joints); ``eigenvalues`` (N, rows) ascending;
    ``multiplicity`` (N,) of lambda_min; ``box`` (N, 4): certified scale, its bound C and D'
    parts, status; ``certified`` / ``box`` are None for a model without certificates,
    ``exact`` None unless exact margins were asked for.
    """

    eigenvalues: np.ndarray
    multiplicity: np.ndarray
    dlambda: np.ndarray
    margin: np.ndarray
    certified: np.ndarray | None = None
    box: np.ndarray | None = None
    lambda_0: float = 0.0
    exact: np.ndarray | None = None


@dataclass(frozen=True)
class OutputField:
    """One declared output.

    ``unit``: the unit of a tick field; for an element field a template in which ``{unit}``
    is the element's own unit (``rad`` or ``m``). ``status_key``: the diagnostics key template
    (``{key}`` = element key), None when the field is not in the statuses. ``topic_slot``: the
    JointState array (position, velocity, effort) that carries an element field on the
    per-tick margin topics, or ``"data"`` for the tick field published as std_msgs/Float64.
    ``summary``: summary.json records the field's smallest value outside the singular region
    per element, and the bottleneck is sought on it (the first such field is the primary one).
    ``reduce``: how neighbouring ticks are merged when a series is decimated for a plot
    (``min`` keeps dips, ``absmax`` the value of largest magnitude, ``max`` any true flag).
    ``needs``: ``certified`` (a chain of real joints: every model the commands and nodes
    build) or ``exact`` (exact margins asked for: MarginSettings.exact, ~1 ms per tick);
    the model leaves the field out otherwise. ``nan_label``: what a NaN value of the field
    means, written in its place where a number cannot show it (JSON, the analyze table), so
    that it is never read as null = unbounded; None when the field has no such value.
    """

    name: str
    scope: Scope
    description: str
    unit: str
    compute: Callable[[Raw], np.ndarray]
    label: str
    kind: type = float
    status_key: str | None = None
    topic_slot: str | None = None
    summary: bool = False
    reduce: str = "min"
    needs: str | None = None
    nan_label: str | None = None

    @property
    def length_power(self) -> int:
        """How an element field scales with the element's length unit: 1 for a length
        (``{unit}``), -1 for a rate per length (``1/{unit}``), 0 otherwise."""
        return {"{unit}": 1, "1/{unit}": -1}.get(self.unit, 0)

    def unit_of(self, element: Element | None = None) -> str:
        if self.scope is Scope.ELEMENT:
            assert element is not None
            return self.unit.format(unit=element.unit)
        return self.unit

    def column(self, element: Element | None = None) -> str:
        """Its column name: ``name`` for a tick field, ``name/<element key>`` otherwise."""
        return self.name if element is None else f"{self.name}/{element.key}"

    def key(self, element: Element) -> str:
        """Its diagnostics key for ``element`` (only for fields with a status_key)."""
        assert self.status_key is not None
        return self.status_key.format(key=element.key, name=self.name)


def _present(value: np.ndarray | None, name: str) -> np.ndarray:
    """An optional Raw output a field needs (the model leaves such fields out without it)."""
    if value is None:
        raise ModelError(f"no {name} outputs in this evaluation: the fields that need them "
                         "apply only to a model that computes them")
    return value


def _lambda_min(raw: Raw) -> np.ndarray:
    return raw.eigenvalues[:, 0]


def _repeated(raw: Raw) -> np.ndarray:
    return raw.multiplicity > 1


def _box_outcome(raw: Raw) -> np.ndarray:
    """docs/derivation.md §4 per tick by the one rule, certified.box_outcome: 2 unsafe (inside the
    region: the nominal configuration is a point of every box; never with lambda_0 <= 0),
    0 certified (scale >= 1), 1 not certified (also NaN). A witness search, which can turn 1
    into 2, is not run per tick (MarginModel.witness, the monitor's slow thread)."""
    return box_outcome(raw.eigenvalues[:, 0], raw.lambda_0, _present(raw.box, "box")[:, 0])


#: Every per-tick output, in column order (tick fields first, then element fields).
FIELDS: tuple[OutputField, ...] = (
    OutputField(
        "lambda_min", Scope.TICK, "smallest eigenvalue of J J^T; the arm is in the singular "
        "region D when it is below lambda_0 (eq. 5)", "mixed (J J^T of the selected rows)",
        _lambda_min, label="λmin(J Jᵀ)", status_key="lambda_min", topic_slot="data", reduce="min"),
    OutputField(
        "repeated", Scope.TICK, "lambda_min is a repeated eigenvalue: its derivatives are "
        "one-sided (the faster-falling side is used)", "", _repeated, label="λmin repeated",
        kind=bool, reduce="max"),
    OutputField(
        "certified_scale", Scope.TICK, "largest scale s of the configured uncertainty box "
        "(every joint, translation and rotation error at once) that is certified outside the "
        "region: s >= 1 guarantees it for every combination of errors within the stated "
        "uncertainties (the largest of docs/derivation.md §2's bounds C and D' and the congruence "
        "certificate of docs/certified.md, issue 17); inf with no uncertainty configured, "
        "NaN when no certificate can be given (a prismatic joint without limits)", "1",
        lambda raw: _present(raw.box, "box")[:, 0], label="certified box scale s",
        status_key="certified_scale", topic_slot=None, reduce="min", needs="certified"),
    OutputField(
        "box_outcome", Scope.TICK, "the uncertainty box per tick: 0 certified (scale >= 1), "
        "1 not certified, 2 unsafe (inside the region)", "", _box_outcome,
        label="box outcome", kind=int, reduce="max", needs="certified"),
    OutputField(
        "dlambda", Scope.ELEMENT, "derivative of lambda_min along the element (eq. 11 for "
        "joints, eq. 14-16 for virtual joints); the right derivative when lambda_min is "
        "repeated", "1/{unit}", lambda raw: raw.dlambda, label="∂λmin/∂e",
        status_key="dlambda/{key}", topic_slot="velocity", reduce="absmax"),
    OutputField(
        "margin", Scope.ELEMENT, "first-order estimate of the error the element can bear "
        "before lambda_min reaches lambda_0 (Theorem 1 eq. 9, Theorem 2 eq. 14): NOT a "
        "guarantee (it is larger than the true margin in 24-68 % of cases); 0 inside the "
        "region, inf when lambda_min does not change to first order", "{unit}",
        lambda raw: raw.margin, label="first-order estimate γ (eq. 9, 14)", status_key="{key}",
        topic_slot="position", summary=True, reduce="min"),
    OutputField(
        "certified", Scope.ELEMENT, "certified radius: while this error alone stays within "
        "it, lambda_min >= lambda_0 is guaranteed (docs/derivation.md §2, max of bounds C and D'); "
        "0 inside the region, inf when the element cannot change J", "{unit}",
        lambda raw: _present(raw.certified, "certified"), label="certified radius",
        status_key="certified/{key}", topic_slot="effort", summary=True, reduce="min",
        needs="certified"),
    OutputField(
        "exact", Scope.ELEMENT, "exact margin: the smallest |delta| at which lambda_min "
        "reaches lambda_0 moving this error alone (docs/derivation.md §1: the first root of a "
        "degree-4 polynomial with a certified enclosure, docs/certified.md), searched within "
        "±pi rad or ±translation_range m; inf when not reached within the range, 0 inside the "
        "region, NaN (\"unresolved\" in JSON and tables) when the search could not decide",
        "{unit}", lambda raw: _present(raw.exact, "exact"), label="exact margin",
        status_key="exact/{key}", summary=True, reduce="min", needs="exact",
        nan_label="unresolved"),
)


def field(name: str) -> OutputField:
    """The declared field called ``name`` (KeyError when there is none)."""
    for f in FIELDS:
        if f.name == name:
            return f
    raise KeyError(name)


def tick_fields(fields: Sequence[OutputField] = FIELDS) -> list[OutputField]:
    return [f for f in fields if f.scope is Scope.TICK]


def element_fields(fields: Sequence[OutputField] = FIELDS) -> list[OutputField]:
    return [f for f in fields if f.scope is Scope.ELEMENT]


@dataclass(frozen=True)
class Column:
    """One column of the per-tick table: a field, for one element when it is per element."""

    name: str
    field: OutputField
    element: Element | None = None
    index: int = -1  # the element's position in the model's element order

    @property
    def unit(self) -> str:
        return self.field.unit_of(self.element)


def columns(elements: Sequence[Element], fields: Sequence[OutputField] = FIELDS) -> list[Column]:
    """The per-tick table's columns: tick fields, then for the joints and then the virtual
    joints, every element field for every element of the group (``dlambda/<j>`` ...,
    ``margin/<j>`` ..., ``dlambda/<after>/<axis>`` ...)."""
    check_unique_keys(elements)
    _check_status_keys(elements, fields)
    out = [Column(f.name, f) for f in tick_fields(fields)]
    groups = ([k for k, e in enumerate(elements) if not e.is_virtual],
              [k for k, e in enumerate(elements) if e.is_virtual])
    for group in groups:
        for f in element_fields(fields):
            out += [Column(f.column(elements[k]), f, elements[k], k) for k in group]
    # unique by construction: field names have no '/', so 'field/key' is unique with the keys
    return out


def _check_status_keys(elements: Sequence[Element], fields: Sequence[OutputField]) -> None:
    """ModelError when a joint name makes one diagnostics key twice (a joint named
    ``lambda_min``, or ``dlambda/j2``: the margin key of that joint is the dlambda key of
    ``j2``); the monitor's statuses are keyed by these, one value per key."""
    seen: dict[str, str] = {}
    for f in fields:
        if f.status_key is None:
            continue
        for e in (None,) if f.scope is Scope.TICK else elements:
            key = f.status_key if e is None else f.key(e)
            what = f.name if e is None else f"{f.name} of {e.key!r}"
            first = seen.setdefault(key, what)
            if first != what:
                raise ModelError(f"the diagnostics key {key!r} would hold both {first} and "
                                 f"{what}: rename the joint")


def table(cols: Sequence[Column], values: dict[str, np.ndarray]) -> np.ndarray:
    """The float64 (N, len(cols)) matrix of ``values`` (field name -> (N,) or (N, E))."""
    n = len(next(iter(values.values())))
    out = np.empty((n, len(cols)))
    for c, col in enumerate(cols):
        v = values[col.field.name]
        out[:, c] = v if col.element is None else v[:, col.index]
    return out


def json_value(value: Any, nan_label: str | None = None) -> Any:
    """A field value for JSON: booleans stay, infinite floats (unbounded) become null, a NaN
    becomes the field's ``nan_label`` (e.g. "unresolved") where it has one, else null."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    v = float(value)
    if math.isnan(v) and nan_label is not None:
        return nan_label
    return v if math.isfinite(v) else None
