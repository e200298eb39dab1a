"""argparse ``type=`` checkers shared by the commands: a bad value is argparse's one-line
usage error (exit 2), naming what was wrong."""
from __future__ import annotations

import argparse
import re

__all__ = ["finite_float", "nonneg_float", "nonneg_floats", "number", "positive_float",
           "positive_int"]


def number(text: str) -> float:
    """A finite number in the URDF's syntax (:func:`~singularity_monitor.core.urdf.
    parse_number`: ``1.5``, ``-2e-3``; not ``1_0``, ``١٠``, ``0x10`` or ``nan``), surrounding
    spaces allowed."""
    from singularity_monitor.core.urdf import parse_number

    stripped = text.strip()
    try:
        return parse_number(stripped)
    except ValueError:
        pass
    if stripped.lower().lstrip("+-") in ("inf", "infinity", "nan"):
        raise argparse.ArgumentTypeError(f"{text!r} must be finite")
    raise argparse.ArgumentTypeError(f"{text!r} is not a number (a decimal such as 1.5 or "
                                     "-2e-3)")



def finite_float(text: str) -> float:
    """Any finite number."""
    return number(text)


def nonneg_float(text: str) -> float:
    """A finite number >= 0."""
    value = number(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number >= 0")
    return value


def positive_float(text: str) -> float:
    """A finite number > 0."""
    value = number(text)
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{text!r} must be a positive finite number")
    return value


def positive_int(text: str) -> int:
    """An integer >= 1."""
    stripped = text.strip()
    if not re.fullmatch(r"[+]?[0-9]+", stripped):  # ASCII digits, no '_' (int() takes both)
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer")
    value = int(stripped)
    if value < 1:
        raise argparse.ArgumentTypeError(f"{text!r} must be >= 1")
    return value


def nonneg_floats(text: str) -> float | tuple[float, ...]:
    """One finite number >= 0, or a comma-separated list of them (one per joint)."""
    parts = [p for p in text.replace(" ", "").split(",") if p]
    if not parts:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number or a list of numbers")
    values = tuple(nonneg_float(p) for p in parts)
    return values[0] if len(values) == 1 and "," not in text else values
