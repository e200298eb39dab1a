"""Ctrl-C and SIGTERM for the offline commands: stop at the next safe point, never half-way.

The handler raises KeyboardInterrupt as Python's own SIGINT handler does, and also records the
request. When the signal lands inside a callback that swallows exceptions (numba's compiler
notifies its on-disk cache through a ctypes callback, which reports an exception as "Exception
ignored ..." and carries on), the recorded request is not lost: :func:`check`, called between
blocks of work, raises it again, and the unraisable report is silenced. So a stop always ends
the command with exit 130 and no partial output, whatever it was doing.
"""
from __future__ import annotations

import signal
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from types import FrameType
from typing import Any

__all__ = ["check", "install", "requested", "restore"]

_Handler = Callable[[int, FrameType | None], Any] | int | signal.Handlers | None


@dataclass
class _InterruptState:
    """What :func:`install` changed (to put back) and whether a stop was asked for."""
    requested: bool = False
    previous: dict[int, _Handler] = field(default_factory=dict)
    hook: Callable[[sys.UnraisableHookArgs], Any] | None = None


_state = _InterruptState()


def requested() -> bool:
    return bool(_state.requested)


def _handler(signum: int, _frame: FrameType | None) -> None:
    _state.requested = True
    raise KeyboardInterrupt


def _unraisable(info: sys.UnraisableHookArgs) -> None:
    if info.exc_type is not None and issubclass(info.exc_type, KeyboardInterrupt):
        _state.requested = True  # swallowed where it was raised: check() raises it again
        return
    hook = _state.hook or sys.__unraisablehook__
    hook(info)


def install() -> None:
    """SIGINT and SIGTERM -> a recorded KeyboardInterrupt (main thread only)."""
    _state.requested = False
    if threading.current_thread() is not threading.main_thread():
        return
    for sig in (signal.SIGINT, signal.SIGTERM):
        _state.previous[sig] = signal.signal(sig, _handler)
    _state.hook, sys.unraisablehook = sys.unraisablehook, _unraisable


def restore() -> None:
    """Put back the signal handlers and the unraisable hook that :func:`install` replaced."""
    for sig, handler in _state.previous.items():
        signal.signal(sig, handler)
    _state.previous.clear()
    if _state.hook is not None:
        sys.unraisablehook = _state.hook
        _state.hook = None


def check() -> None:
    """Raise KeyboardInterrupt if a stop was requested (a safe point between blocks)."""
    if _state.requested:
        raise KeyboardInterrupt
