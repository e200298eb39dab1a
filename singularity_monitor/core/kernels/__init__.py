"""Compiled (numba) kernels of the core, one module per job.

Each module holds the kernels of one computation (docs/derivation.md §1, §2, §4; docs/certified.md),
so a command compiles only the kernels it uses. Nothing here imports above ``core``.
"""
from singularity_monitor.core.kernel_cache import ensure_fresh

# Before any kernel module loads its compiled code: numba would not notice that a kernel it
# cached calls a function (in another of these modules) that has changed since (kernel_cache).
ensure_fresh()
