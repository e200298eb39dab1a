"""Compiled (numba) kernels of the core, one module per job.

Each module holds the kernels of one computation (docs/derivation.md §1, §2, §4; docs/certified.md),
so a command compiles only the kernels it uses. Nothing here imports above ``core``.
"""
