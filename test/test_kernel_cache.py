"""The numba cache guard (core/kernel_cache.py): numba's cache=True checks only the compiled
function's own file, so a kernel whose callee in another module changed would load stale code;
the guard removes the core's cache files whenever the kernels' sources differ from the ones that
filled the cache.

The first test shows the numba behaviour the guard exists for, on two real modules compiled in
subprocesses: after the callee's file changes, the cached caller still returns the old value,
and with the guard's rule applied the new one.
"""
from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path

from singularity_monitor.core import kernel_cache

CALLER = textwrap.dedent("""
    import numba as nb
    from callee import g

    @nb.njit(cache=True)
    def f(x):
        return g(x) + 1.0
""")


def _callee(value: float) -> str:
    return f"import numba as nb\n\n@nb.njit(cache=True)\ndef g(x):\n    return x * {value}\n"


def _run(folder: Path, guard: bool) -> float:
    code = ("import sys; from pathlib import Path; sys.path.insert(0, sys.argv[1])\n"
            "from singularity_monitor.core.kernel_cache import ensure_fresh\n"
            "d = Path(sys.argv[1])\n"
            + ("ensure_fresh(d / '__pycache__' / 'sources.sha256', (d / '__pycache__',), "
               "(d / 'caller.py', d / 'callee.py'))\n" if guard else "")
            + "from caller import f; print(f(2.0))")
    out = subprocess.run([sys.executable, "-c", code, str(folder)], capture_output=True,
                         text=True, timeout=600, cwd=Path(__file__).resolve().parents[1])
    assert out.returncode == 0, out.stderr
    return float(out.stdout.strip())


def test_a_changed_callee_is_recompiled_only_with_the_guard(tmp_path):
    for guard, folder in ((False, tmp_path / "plain"), (True, tmp_path / "guarded")):
        folder.mkdir()
        (folder / "caller.py").write_text(CALLER)
        (folder / "callee.py").write_text(_callee(10.0))
        assert _run(folder, guard) == 21.0
        (folder / "callee.py").write_text(_callee(100.0))  # only the callee's file changes
        # numba alone: the cached caller keeps the old callee (stale); with the guard: fresh
        assert _run(folder, guard) == (201.0 if guard else 21.0)


def test_the_guard_removes_cache_files_only_when_the_sources_change(tmp_path):
    src = (tmp_path / "a.py", tmp_path / "b.py")
    for p in src:
        p.write_text("x = 1\n")
    cache = tmp_path / "__pycache__"
    cache.mkdir()
    stamp = cache / "sources.sha256"
    for name in ("k.f-1.py311.nbi", "k.f-1.py311.1.nbc", "a.cpython-311.pyc"):
        (cache / name).write_text("")
    assert kernel_cache.ensure_fresh(stamp, (cache,), src)
    assert sorted(p.name for p in cache.iterdir()) == ["a.cpython-311.pyc", "sources.sha256"]
    (cache / "k.f-1.py311.nbi").write_text("")
    assert not kernel_cache.ensure_fresh(stamp, (cache,), src)  # same sources: kept
    assert (cache / "k.f-1.py311.nbi").exists()
    src[1].write_text("x = 2\n")
    assert kernel_cache.ensure_fresh(stamp, (cache,), src)
    assert not (cache / "k.f-1.py311.nbi").exists()


def test_importing_the_kernels_records_the_sources_they_are_cached_from():
    import singularity_monitor.core.kernels  # noqa: F401

    assert kernel_cache.STAMP.read_text().strip() == kernel_cache.fingerprint()
    names = {p.name for p in kernel_cache.SOURCES}
    assert {"kinematics.py", "tick.py", "element_terms.py", "exact_trig.py"} <= names
