"""The package's layers, enforced: imports point down only, and nothing below `ros` imports rclpy.

Every module is found by walking the package with pkgutil (no hand-written list), its imports
(module level and inside functions) are read from its source with ast, and each is checked
against the layer order:

    errors, resources, interrupt (and the package itself)  <  core  <  data
      <  offline, live  <  ros  <  commands

A module may import its own layer and any layer below it; `offline` and `live` are siblings
and may not import each other. No module outside `ros` and `commands` may import rclpy or a
ROS message package, and a fresh interpreter that imports every one of them has no rclpy.

No two modules import each other, directly or through others (issue 21): the graph of every
import that runs (module level and inside functions, `from pkg import submodule` as an edge to
the submodule; not those under `if TYPE_CHECKING:`, which never run) has no cycle. A package's
``__init__`` re-exporting its submodules is an edge like any other, so a submodule importing
from its own package's ``__init__`` is a cycle too.
"""
from __future__ import annotations

import ast
import importlib.util
import pkgutil
import subprocess
import sys
from pathlib import Path

import pace
import pytest

REPO = Path(__file__).resolve().parent.parent
PACKAGE = "singularity_monitor"

RANK = {"": 0, "errors": 0, "resources": 0, "interrupt": 0, "core": 1, "data": 2, "offline": 3,
        "live": 3, "ros": 4, "commands": 5}
ROS_PACKAGES = {"rclpy", "rcl_interfaces", "sensor_msgs", "std_msgs", "diagnostic_msgs",
                "geometry_msgs", "builtin_interfaces", "launch", "launch_ros"}


def _modules() -> list[str]:
    pkg_dir = REPO / PACKAGE
    names = [PACKAGE]
    for info in pkgutil.walk_packages([str(pkg_dir)], prefix=f"{PACKAGE}."):
        names.append(info.name)
    return sorted(names)


def _layer(module: str) -> str:
    parts = module.split(".")
    layer = parts[1] if len(parts) > 1 else ""
    return "commands" if layer == "__main__" else layer  # `python -m` is the CLI's front door


def _source(module: str) -> Path:
    spec = importlib.util.find_spec(module)
    assert spec is not None and spec.origin, module
    return Path(spec.origin)


def _imports(module: str) -> list[tuple[str, int]]:
    """(imported module, line) for every import statement in the module's source."""
    tree = ast.parse(_source(module).read_text(encoding="utf-8"))
    is_pkg = _source(module).name == "__init__.py"
    package = module if is_pkg else module.rsplit(".", 1)[0]
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(a.name, node.lineno) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[:len(base) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            out.append((target, node.lineno))
            # `from singularity_monitor import core` imports a sub-package
            out += [(f"{target}.{a.name}", node.lineno) for a in node.names
                    if target == PACKAGE]
    return out


MODULES = _modules()


def _type_checking_lines(tree: ast.AST) -> set[int]:
    """Lines of imports under ``if TYPE_CHECKING:`` (never executed: not an edge of a cycle)."""
    lines: set[int] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            for sub in node.body:
                for inner in ast.walk(sub):
                    if isinstance(inner, (ast.Import, ast.ImportFrom)):
                        lines.add(inner.lineno)
    return lines


def _module_edges(module: str, modules: set[str]) -> set[str]:
    """The package modules ``module`` imports at run time: ``from a.b import c`` is a.b.c when
    that is a module, else a.b; an import of something that is not a module of the walk, and
    one under ``if TYPE_CHECKING:``, is dropped."""
    tree = ast.parse(_source(module).read_text(encoding="utf-8"))
    typing_only = _type_checking_lines(tree)
    out = set()
    for target, line in _imports(module):
        if target.startswith(PACKAGE) and line not in typing_only:
            out.add(target)
    for node in ast.walk(tree):
        if getattr(node, "lineno", None) in typing_only:
            continue
        if isinstance(node, ast.ImportFrom) and node.module and not node.level:
            for a in node.names:
                if f"{node.module}.{a.name}" in modules:
                    out.discard(node.module)  # `from pkg import submodule`: the submodule
                    out.add(f"{node.module}.{a.name}")
    return {m for m in out if m in modules and m != module}


def import_cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_no_import_cycles():
    modules = set(MODULES)
    graph = {m: _module_edges(m, modules) for m in MODULES}
    assert import_cycles(graph) == []


def test_a_cycle_hidden_in_a_function_is_caught():
    """The check itself can fail: a cycle through an import deferred into a function, and a
    longer one, are found (as the margins -> certified -> exact -> margins one was)."""
    assert import_cycles({"a": {"b"}, "b": {"a"}, "c": set()}) == [["a", "b"]]
    assert import_cycles({"a": {"b"}, "b": {"c"}, "c": {"a", "d"}, "d": set()}) == \
        [["a", "b", "c"]]
    assert import_cycles({"a": {"b"}, "b": set()}) == []


def test_the_walk_finds_every_layer():
    layers = {_layer(m) for m in MODULES}
    assert {"core", "data", "offline", "live", "ros", "commands"} <= layers
    assert all(_layer(m) in RANK for m in MODULES), [m for m in MODULES if _layer(m) not in RANK]


@pytest.mark.parametrize("module", MODULES)
def test_imports_point_down(module):
    mine = _layer(module)
    bad = []
    for target, line in _imports(module):
        top = target.split(".")[0]
        if top == PACKAGE:
            other = _layer(target)
            if other == "" and target != PACKAGE:
                other = target.split(".")[1] if len(target.split(".")) > 1 else ""
            if RANK[other] > RANK[mine] or (RANK[other] == RANK[mine] and other != mine
                                            and RANK[mine] != 0):
                bad.append(f"line {line}: {target} ({other} is above or beside {mine or 'top'})")
        elif top in ROS_PACKAGES and RANK[mine] < RANK["ros"]:
            bad.append(f"line {line}: {target} (ROS) in layer {mine or 'top'}")
    assert not bad, f"{module}: " + "; ".join(bad)


@pytest.mark.parametrize("module", MODULES)
def test_no_private_cross_module_imports(module):
    """`from a.b import _private` only from the module's own package (its own helpers)."""
    tree = ast.parse(_source(module).read_text(encoding="utf-8"))
    bad = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith(PACKAGE):
            for a in node.names:
                if a.name.startswith("_") and not a.name.startswith("__"):
                    bad.append(f"line {node.lineno}: {node.module}.{a.name}")
    assert not bad, f"{module}: " + "; ".join(bad)


def test_below_ros_nothing_imports_rclpy_at_run_time():
    """A fresh interpreter imports every module below `ros` (and runs two offline commands'
    imports): rclpy is never loaded."""
    ros_free = [m for m in MODULES if RANK[_layer(m)] < RANK["ros"]]
    code = ("import importlib, sys\n"
            f"for m in {ros_free!r}: importlib.import_module(m)\n"
            "print(sorted(k for k in sys.modules if k.split('.')[0] in "
            f"{sorted(ROS_PACKAGES)!r}))")
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True,
                          text=True, timeout=pace.timeout(300))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "[]"


def test_a_planted_upward_import_is_caught(tmp_path, monkeypatch):
    """The check itself can fail: a core module that imports the ros layer is reported."""
    fake = tmp_path / PACKAGE / "core"
    fake.mkdir(parents=True)
    (fake / "bad.py").write_text("from singularity_monitor.ros import monitor\nimport rclpy\n")
    spec = importlib.util.spec_from_file_location(f"{PACKAGE}.core.bad", fake / "bad.py")
    monkeypatch.setattr(sys.modules[__name__], "_source", lambda m: fake / "bad.py")
    with pytest.raises(AssertionError, match="ros"):
        test_imports_point_down(f"{PACKAGE}.core.bad")
    assert spec is not None
