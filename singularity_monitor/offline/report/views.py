"""What a page's tables are made of, as plain data the templates render (and escape).

A :class:`Table` is a header and :class:`Row` s of :class:`Cell` s; a cell's text is one line or
several (rendered with line breaks), its ``attrs`` become HTML attributes (``class``,
``data-field``...). Nothing here is markup: every string is escaped by the template engine's
autoescape, so a joint called ``<script>`` is shown as text.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Cell", "Row", "Table", "cell", "get", "num", "row", "seconds", "table"]


@dataclass
class Cell:
    """One ``<td>`` (or ``<th>`` when ``head``): its text lines and attributes."""

    lines: tuple[str, ...]
    attrs: dict[str, Any] = field(default_factory=dict)
    head: bool = False


@dataclass
class Row:
    cells: list[Cell]
    attrs: dict[str, Any] = field(default_factory=dict)


@dataclass
class Table:
    header: list[str]
    rows: list[Row]
    attrs: dict[str, Any] = field(default_factory=dict)


def cell(text: Any, cls: str | None = None, head: bool = False, **attrs: Any) -> Cell:
    """A cell of ``text`` (a string, or a sequence of lines); ``data_x`` attributes are
    written ``data-x``; None attributes are left out."""
    lines = tuple(str(x) for x in text) if isinstance(text, (list, tuple)) else (
        "" if text is None else str(text),)
    out = {k.rstrip("_").replace("_", "-"): v for k, v in attrs.items() if v is not None}
    if cls:
        out["class"] = cls
    return Cell(lines, out, head)


def row(cells: Sequence[Any], **attrs: Any) -> Row:
    """A row; plain values become cells."""
    out = {k.rstrip("_").replace("_", "-"): v for k, v in attrs.items() if v is not None}
    return Row([c if isinstance(c, Cell) else cell(c) for c in cells], out)


def table(header: Sequence[str], rows: Sequence[Row | Sequence[Any]],
          **attrs: Any) -> Table:
    out = {k.rstrip("_").replace("_", "-"): v for k, v in attrs.items() if v is not None}
    return Table(list(header), [r if isinstance(r, Row) else row(r) for r in rows], out)


def num(v: float | None, unit: str = "", none: str = "unbounded") -> str:
    """4 significant digits and the unit; None/inf -> ``none``."""
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return none
    return f"{float(v):.4g} {unit}".strip()


def seconds(v: float | None) -> str:
    return "—" if v is None else f"{v:.2f} s"


def get(entry: Mapping[str, Any] | None, key: str) -> Any:
    return None if entry is None else entry.get(key)
