"""No compiled kernel is compiled twice for a literal argument (issue 19: the cold compile).

numba types a constant argument (``True``, ``2``) passed from compiled code as a Literal type
and compiles the callee, and everything it calls that is not inlined, once more for it: four
copies of the exact search's ``_point`` took 47 of the certified group's 125 s of CPU.

* Statically, over every module of the package (ast): inside a function compiled by numba, no
  call to another compiled function that is not inlined passes a bool or int constant.
* The flags :func:`~singularity_monitor.core.kernels.element_terms.row_kinds` returns (it is
  inlined, and its ``False``/``True`` assignments made its callers' callees compile for
  Literal[bool](False) and for bool) reach a callee as one plain type: one signature.
"""
from __future__ import annotations

import ast
from pathlib import Path

import numba as nb
import numpy as np

PACKAGE = Path(__file__).resolve().parent.parent / "singularity_monitor"


def _kind(decorator: ast.expr) -> str | None:
    """'inline', 'jit' or None for one decorator of the package's styles (common.jit,
    common.inline, a module's ``_jit``, ``nb.njit(...)``, ``njit(...)``)."""
    src = ast.unparse(decorator)
    if src == "inline" or "inline=" in src:
        return "inline"
    if src in ("jit", "_jit") or "njit" in src:
        return "jit"
    return None


def _compiled_functions() -> tuple[dict[Path, ast.Module], set[str], set[str]]:
    trees = {f: ast.parse(f.read_text(encoding="utf-8")) for f in sorted(PACKAGE.rglob("*.py"))}
    jitted: set[str] = set()
    inlined: set[str] = set()
    for tree in trees.values():
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef):
                kinds = {_kind(d) for d in node.decorator_list}
                if "inline" in kinds:
                    inlined.add(node.name)
                elif "jit" in kinds:
                    jitted.add(node.name)
    return trees, jitted, inlined


def test_no_constant_argument_between_compiled_functions():
    trees, jitted, inlined = _compiled_functions()
    assert {"tick_kernel", "exact_kernel", "_point", "exact_direction_certified"} <= jitted
    found = []
    for path, tree in trees.items():
        for fn in ast.walk(tree):
            if not (isinstance(fn, ast.FunctionDef) and
                    any(_kind(d) for d in fn.decorator_list)):
                continue
            for call in ast.walk(fn):
                if not isinstance(call, ast.Call):
                    continue
                f = call.func
                name = f.id if isinstance(f, ast.Name) else getattr(f, "attr", None)
                if name not in jitted or name in inlined:
                    continue
                for arg in [*call.args, *(k.value for k in call.keywords)]:
                    if isinstance(arg, ast.Constant) and isinstance(arg.value, (bool, int)):
                        found.append(f"{path.relative_to(PACKAGE)}:{call.lineno} "
                                     f"{name}(... {ast.unparse(arg)} ...)")
    assert not found, ("a constant argument compiles the callee once more (np.bool_(...) or "
                       "np.int64(...) passes a plain type):\n" + "\n".join(found))


def test_row_kinds_flags_are_plain_bools():
    from singularity_monitor.core.kernels.element_terms import row_kinds

    @nb.njit
    def callee(lin, ang):
        return 1 if lin else 2 if ang else 3

    @nb.njit
    def caller(rows):
        lin, ang = row_kinds(rows)
        return callee(lin, ang)

    assert caller(np.array([0, 1, 5], dtype=np.int64)) == 1
    assert caller(np.array([4, 5], dtype=np.int64)) == 2
    assert [str(t) for t in callee.signatures] == ["(bool, bool)"]
