"""numba's on-disk cache, kept honest across source changes.

numba's ``cache=True`` checks only the source file of the function it compiled: a kernel
whose *callee* in another module changed (``core/kernels/tick.py`` calling
``core/kernels/element_terms.py`` or ``core/kinematics.py``) is loaded from the cache as it
was, and runs the old code silently (seen while the exact-margin kernels were written: a fixed
bug kept its effect until the cache files were deleted). The core's kernels call each other
across modules, so after any change to one of those files every cached core kernel may be
stale. :func:`ensure_fresh` keeps a fingerprint (SHA-256 of those sources) beside the cache and,
when it differs, removes the core's cache files before anything loads them; numba then compiles
once and caches again. It runs on the first import of :mod:`singularity_monitor.core.kernels`
(a few ms). A package directory that is not writable has no in-tree cache to clean (numba then
caches per user, where this guard does not reach; docs/design.md).
"""
from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["SOURCES", "ensure_fresh", "fingerprint"]

CORE = Path(__file__).resolve().parent
#: the modules whose compiled functions call each other (the kernels and the POE kinematics)
SOURCES = (CORE / "kinematics.py", *sorted((CORE / "kernels").glob("*.py")))
#: where the fingerprint of the sources that filled the cache is kept
STAMP = CORE / "kernels" / "__pycache__" / "sources.sha256"
_CACHE_DIRS = (CORE / "__pycache__", CORE / "kernels" / "__pycache__")
_CACHE_SUFFIXES = (".nbi", ".nbc")


def fingerprint(sources: tuple[Path, ...] = SOURCES) -> str:
    """SHA-256 over the names and bytes of ``sources``."""
    digest = hashlib.sha256()
    for path in sources:
        digest.update(path.name.encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()


def ensure_fresh(stamp: Path = STAMP, cache_dirs: tuple[Path, ...] = _CACHE_DIRS,
                 sources: tuple[Path, ...] = SOURCES) -> bool:
    """Remove the core's numba cache files if they were made from other sources than these;
    True when it removed anything. Never raises: a cache it cannot clean is left to numba."""
    try:
        now = fingerprint(sources)
        if stamp.is_file() and stamp.read_text().strip() == now:
            return False
        removed = False
        for folder in cache_dirs:
            if not folder.is_dir():
                continue
            for entry in folder.iterdir():
                if entry.suffix in _CACHE_SUFFIXES:
                    entry.unlink(missing_ok=True)
                    removed = True
        stamp.parent.mkdir(parents=True, exist_ok=True)
        tmp = stamp.with_name(f"{stamp.name}.{os.getpid()}")
        tmp.write_text(now + "\n")
        tmp.replace(stamp)  # several processes may start at once: each writes whole
        return removed
    except OSError:
        return False
