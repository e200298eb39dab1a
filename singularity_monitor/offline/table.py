"""The per-tick table of a replay: time columns, then the schema's columns for the model.

One definition for every writer (margins.csv, margins.parquet, the fleet's dataset): the
header, the units and descriptions of every column and the float block of a batch of ticks.
"""
from __future__ import annotations

import numpy as np

from singularity_monitor.core.margins import BatchMargins, MarginModel
from singularity_monitor.data.parquet import ColumnSpec

__all__ = ["INT_COLUMNS", "TIME_COLUMNS", "column_specs", "float_block", "float_columns", "header"]

#: (name, unit, description) of the integer time columns, first in every row
INT_COLUMNS = (("stamp_ns", "ns", "joint_states header stamp"),
               ("log_time_ns", "ns", "bag log (receive) time"))
#: (name, unit, description) of the float time column that precedes the schema's columns
TIME_COLUMNS = INT_COLUMNS + (("t", "s", "seconds from the first tick on the bag's clock "
                                     "(header stamps, or log times for unstamped messages)"),)


def header(model: MarginModel) -> list[str]:
    """Every column name, in order."""
    return [c[0] for c in TIME_COLUMNS] + [c.name for c in model.columns]


def column_specs(model: MarginModel) -> list[ColumnSpec]:
    """Every column with its unit, description and type (the int64 time columns first, then
    float64: ``t`` and the schema's columns, flags such as ``repeated`` as 0/1)."""
    out = [ColumnSpec(n, u, d, "int64") for n, u, d in INT_COLUMNS]
    out += [ColumnSpec(n, u, d) for n, u, d in TIME_COLUMNS[len(INT_COLUMNS):]]
    for c in model.columns:
        what = c.field.description if c.element is None else \
            f"{c.field.description} ({c.element.key})"
        out.append(ColumnSpec(c.name, c.unit, what))
    return out


def float_block(t: np.ndarray, res: BatchMargins) -> np.ndarray:
    """The float columns (t, then the schema's) of a block of ticks."""
    return np.column_stack([t, res.table(res.model.columns)])


def float_columns(t: np.ndarray, res: BatchMargins) -> list[np.ndarray]:
    """The float columns of :func:`float_block`, each as its own contiguous array (what a
    columnar writer wants; no (T, columns) matrix is built)."""
    out = [np.asarray(t, dtype=np.float64)]
    by_element: dict[str, np.ndarray] = {}
    for c in res.model.columns:
        v = res.values[c.field.name]
        if c.element is None:
            out.append(np.asarray(v, dtype=np.float64))
            continue
        if c.field.name not in by_element:  # (E, T): one row per element
            by_element[c.field.name] = np.ascontiguousarray(np.asarray(v, dtype=np.float64).T)
        out.append(by_element[c.field.name][c.index])
    return out
