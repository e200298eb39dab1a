"""Reading an input file the user names: regular files only, never more than a size limit.

A path given on the command line (``--urdf``, a bag, its ``metadata.yaml``, a params file) may
name something that is not a file: ``/dev/zero`` (endless), ``/dev/stdin``, a FIFO with no
writer (``open`` blocks forever), a socket, a directory. :func:`read_regular_file` opens
without blocking (``O_NONBLOCK``: a FIFO opens at once), checks with ``fstat`` on the open
descriptor (no window between the check and the read) that it is a regular file, and reads at
most ``limit`` bytes (one more to tell "too large"). :func:`check_regular_file` is the same
check for a file another library will open (the MCAP reader, rcl's params-file parser).

Every refusal is a :class:`FileRefused` (a ``ValueError``, not an ``OSError``) whose message
is one line naming the path and what it is; callers wrap it in their own error kind
(UrdfError, BagError, UsageError).
"""
from __future__ import annotations

import os
import stat

__all__ = ["FileRefused", "check_regular_file", "describe_mode", "read_regular_file"]


class FileRefused(ValueError):
    """The path is not a regular file, is too large, or cannot be read (one line)."""


def _show(path: str | os.PathLike[str]) -> str:
    """A path for a one-line message: as it is when printable and short, else quoted."""
    text = str(path)
    return text if text.isprintable() and len(text) <= 300 else repr(text[:300])


def describe_mode(mode: int) -> str:
    """What a non-regular file is, in words."""
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISCHR(mode):
        return "a character device"
    if stat.S_ISBLK(mode):
        return "a block device"
    if stat.S_ISSOCK(mode):
        return "a socket"
    return "not a regular file"


def check_regular_file(path: str | os.PathLike[str], limit: int | None = None,
                       what: str = "file") -> int:
    """Size of ``path`` after checking it is a regular file (symlinks followed) no larger than
    ``limit`` bytes; raises :class:`FileRefused`."""
    path = os.fspath(path)
    if "\x00" in str(path):
        raise FileRefused(f"{what} name {str(path)[:80]!r} holds a NUL byte")
    try:
        st = os.stat(path)
    except OSError as exc:
        raise FileRefused(f"cannot read {what} {_show(path)}: {exc.strerror or exc}") from None
    if not stat.S_ISREG(st.st_mode):
        raise FileRefused(f"{what} {_show(path)} is {describe_mode(st.st_mode)}, not a "
                          "regular file")
    if limit is not None and st.st_size > limit:
        raise FileRefused(f"{what} {_show(path)} is {st.st_size} bytes, over the "
                          f"{limit}-byte limit")
    return st.st_size


def read_regular_file(path: str | os.PathLike[str], limit: int, what: str = "file") -> bytes:
    """The bytes of the regular file ``path`` (at most ``limit``); raises :class:`FileRefused`
    for anything else, without blocking on a FIFO and without reading a device."""
    path = os.fspath(path)
    if "\x00" in str(path):
        raise FileRefused(f"{what} name {str(path)[:80]!r} holds a NUL byte")
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) \
        | getattr(os, "O_CLOEXEC", 0)
    try:
        fd = os.open(path, flags)
    except OSError as exc:
        raise FileRefused(f"cannot read {what} {_show(path)}: {exc.strerror or exc}") from None
    try:
        st = os.fstat(fd)
        if not stat.S_ISREG(st.st_mode):
            raise FileRefused(f"{what} {_show(path)} is {describe_mode(st.st_mode)}, "
                              "not a regular file")
        if st.st_size > limit:
            raise FileRefused(f"{what} {_show(path)} is {st.st_size} bytes, over the "
                              f"{limit}-byte limit")
        chunks, total = [], 0
        while total <= limit:  # the size may change while reading: the limit still holds
            block = os.read(fd, min(1 << 20, limit + 1 - total))
            if not block:
                break
            chunks.append(block)
            total += len(block)
        if total > limit:
            raise FileRefused(f"{what} {_show(path)} grew past the {limit}-byte limit "
                              "while being read")
        return b"".join(chunks)
    except OSError as exc:
        raise FileRefused(f"cannot read {what} {_show(path)}: {exc.strerror or exc}") from None
    finally:
        os.close(fd)
