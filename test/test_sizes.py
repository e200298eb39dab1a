"""Sizes, enforced (issue 21): no module of the package over 600 lines unless docs/design.md
names it with its reason (a row of its "Modules over 600 lines" table), and no function over
100 lines outside the numba kernels (a kernel's body is one compiled loop nest; splitting it
costs calls the compiler does not always inline, docs/design.md "the first-order block").

Lines are physical lines (``wc -l``); a function's lines run from its ``def`` to its last
statement, decorators excluded. A function is a numba kernel when one of its decorators is a
numba ``njit``/``jit`` or one of the package's aliases of it (``jit``, ``_jit``, ``inline``).
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
from paths import REPO

PACKAGE = REPO / "singularity_monitor"
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 100
_KERNEL_DECORATOR = re.compile(r"^(nb\.)?(n?jit|_jit|inline)\b")


def modules() -> list[Path]:
    return sorted(p for p in PACKAGE.rglob("*.py") if "__pycache__" not in p.parts)


def allowed_long_modules() -> set[str]:
    """The modules docs/design.md's "Modules over 600 lines" table names (first column, as a
    path relative to the package), each with its reason."""
    text = (REPO / "docs" / "design.md").read_text(encoding="utf-8")
    match = re.search(r"^## Modules over 600 lines\n(.*?)(?=^## |\Z)", text, re.M | re.S)
    if match is None:
        return set()
    return set(re.findall(r"^\| `([^`]+\.py)` \|", match.group(1), re.M))


def long_functions(source: str, limit: int = MAX_FUNCTION_LINES) -> list[tuple[str, int]]:
    """(name, lines) of every function over ``limit`` lines that is not a numba kernel."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            continue
        if any(_KERNEL_DECORATOR.match(ast.unparse(d)) for d in node.decorator_list):
            continue
        lines = (node.end_lineno or node.lineno) - node.lineno + 1
        if lines > limit:
            out.append((node.name, lines))
    return out


def test_the_walk_finds_the_package():
    names = {p.relative_to(PACKAGE).as_posix() for p in modules()}
    assert {"core/margins.py", "live/monitor_state.py", "ros/monitor.py"} <= names


@pytest.mark.parametrize("path", modules(), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_module_size(path):
    lines = len(path.read_text(encoding="utf-8").splitlines())
    rel = path.relative_to(PACKAGE).as_posix()
    if rel in allowed_long_modules():
        return
    assert lines <= MAX_MODULE_LINES, (
        f"{rel} has {lines} lines (> {MAX_MODULE_LINES}): split it by job, or give the reason "
        "in docs/design.md's 'Modules over 600 lines' table")


@pytest.mark.parametrize("path", modules(), ids=lambda p: p.relative_to(PACKAGE).as_posix())
def test_function_size(path):
    assert long_functions(path.read_text(encoding="utf-8")) == []


def test_a_long_function_is_caught_and_a_kernel_is_not():
    body = "".join(f"    x{k} = {k}\n" for k in range(MAX_FUNCTION_LINES))
    source = f"import numba as nb\n\ndef plain():\n{body}\n\n@nb.njit(cache=True)\ndef k():\n{body}"
    assert long_functions(source) == [("plain", MAX_FUNCTION_LINES + 1)]


def test_every_named_long_module_exists():
    for rel in allowed_long_modules():
        assert (PACKAGE / rel).is_file(), f"docs/design.md names {rel}, which is not there"
