"""``numba.njit`` typed for mypy: the compiled kernel keeps the Python function's signature.

numba is untyped here (``pyproject.toml`` skips it), so a bare ``@nb.njit(...)`` makes every
kernel ``Any`` and mypy checks none of its calls. :func:`njit` is the same call with the
decorated function's own type, so a wrong argument count or type at a call site is reported
(numba itself still types the kernel from its arguments when it compiles).
"""
from __future__ import annotations

from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba as nb

__all__ = ["njit"]

Kernel = TypeVar("Kernel", bound=Callable[..., Any])


def njit(**options: Any) -> Callable[[Kernel], Kernel]:
    """``numba.njit(**options)`` as a decorator typed to return the function it compiles."""
    return cast(Callable[[Kernel], Kernel], nb.njit(**options))
