"""Output directories: every write stays inside the directory the user named, and only what is
ours is ever deleted (docs/reliability.md, "Output directories").

The rules, in one place for replay, validate, fleet, demo and record:

* **Confinement.** A path under an output directory is built from a relative name with
  :func:`inside`: an absolute name, a ``..`` or an empty component is refused, and every
  component that exists is checked with ``lstat`` to be a real directory or file, never a
  symbolic link, so a link planted in the output (``margins/bag=<id> -> /elsewhere``) is not
  followed. The directory the user named may itself be a link (the user chose it).
* **No write through a planted file.** A file is written to ``<name>.part`` opened with
  ``O_CREAT|O_EXCL|O_NOFOLLOW`` (:func:`open_new`; a stale ``.part`` is removed first, and
  removing a link never touches its target), then renamed over the final name (``rename``
  replaces a link, it does not follow it).
* **Ours only.** Every output directory we create holds :data:`MARKER`. A directory is deleted
  or replaced only when it is ours (:func:`is_ours`: the marker, or only the files a replay or
  validate run writes, for outputs of versions before the marker) or a bag we wrote
  (:func:`is_our_bag`); otherwise :func:`check_replaceable` refuses with one line naming the
  flag.
* **One run at a time.** :class:`OutputLock` holds ``flock`` on ``.lock`` in the directory for
  the run; a second run is refused with one line.
* **One consistent run.** :class:`StagedDir` builds a run's outputs in a hidden sibling and
  swaps it into place at the end (``renameat2(RENAME_EXCHANGE)``: atomic), so a stop at any
  moment leaves the earlier run whole.

Refusals are :class:`OutputRefused` (a ReplayError: one line, exit 2).
"""
from __future__ import annotations

import ctypes
import errno
import fcntl
import os
import re
import shutil
import stat
from pathlib import Path
from types import TracebackType

from singularity_monitor.core.files import FileRefused, read_regular_file
from singularity_monitor.errors import ReplayError

__all__ = ["MARKER", "OutputLock", "OutputRefused", "StagedDir", "check_replaceable",
           "clean_stale_siblings", "inside", "is_our_bag", "is_ours", "make_dir", "open_new",
           "remove_tree", "write_bytes", "write_marker"]

#: the marker file of an output directory we created (its content names the package)
#: a path as the commands take it (argparse gives str, the library Path)
StrPath = str | os.PathLike[str]

MARKER = ".singularity_monitor"
MARKER_TEXT = b"singularity_monitor output directory: safe to replace by its commands\n"
#: names replay and validate write (outputs written before the marker existed are ours too)
_OUTPUT_NAMES = re.compile(r"(summary\.json|report\.html|margins\.(parquet|csv)|[\w.-]+\.png"
                           r"|[\w.-]+\.part|\.write_test|\.lock)\Z")
#: the files of a bag directory BagWriter writes
_BAG_NAMES = re.compile(r"(metadata\.yaml|[^/]+\.mcap|\.[^/]+\.mcap\.reserve)\Z")
_STAGE = ".sm-stage-"


class OutputRefused(ReplayError):
    """A path that would leave the output directory, follow a link, or delete what is not
    ours; or a second run into a locked directory (one line)."""


def _err(exc: OSError) -> str:
    return exc.strerror or str(exc)


def inside(root: StrPath, name: StrPath) -> Path:
    """``root / name`` after checking ``name`` is relative, has no ``..`` and that no existing
    component below ``root`` is a symbolic link (OutputRefused otherwise)."""
    text = os.fspath(name)
    parts = text.replace("\\", "/").split("/")
    if text.startswith("/") or "\x00" in text or any(p in ("", ".", "..") for p in parts):
        raise OutputRefused(f"{text[:200]!r} is not a plain relative name inside {root}")
    path = Path(root)
    for part in parts:
        path = path / part
        try:
            mode = os.lstat(path).st_mode
        except FileNotFoundError:
            continue  # what does not exist yet cannot be a link; it is created below
        except OSError as exc:
            raise OutputRefused(f"cannot check {path}: {_err(exc)}") from None
        if stat.S_ISLNK(mode):
            raise OutputRefused(f"{path} is a symbolic link inside the output directory: not "
                                "following it (remove it)")
    return path


def make_dir(root: StrPath, name: StrPath | None = None) -> Path:
    """Create ``root/name`` (``inside``) as real directories, none of them a link."""
    path = Path(root) if name is None else inside(root, name)
    base = Path(root)
    rel = [] if name is None else list(Path(os.fspath(name)).parts)
    try:
        base.mkdir(parents=True, exist_ok=True)
        for part in rel:
            base = base / part
            try:
                os.mkdir(base)
            except FileExistsError:
                if not stat.S_ISDIR(os.lstat(base).st_mode):
                    raise OutputRefused(f"{base} is not a directory") from None
    except OSError as exc:
        what = f"output directory {base}" if name is None else base
        raise OutputRefused(f"cannot write to {what}: {_err(exc)}") from None
    return path


_NEW_FLAGS = os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_NOFOLLOW", 0) \
    | getattr(os, "O_CLOEXEC", 0)


def open_new(path: StrPath) -> int:
    """A new file at ``path`` for writing (its descriptor): ``O_CREAT|O_EXCL|O_NOFOLLOW``, so
    nothing already there (a planted link, a FIFO) is written through. A stale entry of that
    name (a run killed while writing it) is removed first: removing a link leaves its target."""
    path = os.fspath(path)
    try:
        return os.open(path, _NEW_FLAGS, 0o644)
    except FileExistsError:
        pass
    try:
        if stat.S_ISDIR(os.lstat(path).st_mode):
            raise OutputRefused(f"{path} is a directory, not a temporary file of ours")
        os.unlink(path)
        return os.open(path, _NEW_FLAGS, 0o644)
    except OSError as exc:  # re-planted between the unlink and the open: refuse
        raise OutputRefused(f"cannot create {path}: {_err(exc)}") from None


def write_bytes(path: StrPath, data: bytes) -> None:
    """``data`` into ``path`` whole or not at all: ``<path>.part`` (:func:`open_new`), then
    renamed over ``path`` (a link there is replaced, not followed)."""
    path = Path(path)
    tmp = path.with_name(path.name + ".part")
    fd = open_new(tmp)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def write_marker(directory: StrPath) -> None:
    """Mark ``directory`` as an output directory of ours."""
    try:
        write_bytes(Path(directory) / MARKER, MARKER_TEXT)
    except OSError as exc:
        raise OutputRefused(f"cannot write to output directory {directory}: {_err(exc)}"
                            ) from None


def _entries(directory: Path) -> list[os.DirEntry] | None:
    try:
        with os.scandir(directory) as it:
            return list(it)
    except OSError:
        return None


def is_ours(directory: StrPath) -> bool:
    """``directory`` (not a link) is an output directory of ours: it holds our marker (a
    regular file with our text), or only regular files of the names replay and validate
    write, summary.json among them (outputs of versions before the marker), or nothing."""
    directory = Path(directory)
    try:
        if not stat.S_ISDIR(os.lstat(directory).st_mode):
            return False
        if read_regular_file(directory / MARKER, 4096, "marker") == MARKER_TEXT \
                and not os.path.islink(directory / MARKER):
            return True
    except (OSError, FileRefused):
        pass
    entries = _entries(directory)
    if entries is None:
        return False
    if not entries:
        return True  # an empty directory: replacing it loses nothing
    return any(e.name == "summary.json" for e in entries) and all(
        e.is_file(follow_symlinks=False) and _OUTPUT_NAMES.match(e.name) for e in entries)


def _mcap_library(path: Path) -> bytes:
    """The first bytes of an MCAP file (its header record names the writing library)."""
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | os.O_NONBLOCK)
    except OSError:
        return b""
    try:
        return os.read(fd, 512)
    finally:
        os.close(fd)


def is_our_bag(directory: StrPath) -> bool:
    """``directory`` (not a link) is a bag our BagWriter wrote: only regular files of a bag's
    names inside (metadata.yaml, ``*.mcap``, the writer's reserve file), and every MCAP file
    starts with the MCAP magic and a header naming ``singularity_monitor``. An empty
    directory is replaceable too (nothing is lost)."""
    directory = Path(directory)
    try:
        if not stat.S_ISDIR(os.lstat(directory).st_mode):
            return False
    except OSError:
        return False
    entries = _entries(directory)
    if entries is None:
        return False
    mcaps = [e for e in entries if e.name.endswith(".mcap")]
    if not all(e.is_file(follow_symlinks=False) and _BAG_NAMES.match(e.name) for e in entries):
        return False
    if entries and not mcaps:
        return False
    return all(_mcap_library(Path(e.path)).startswith(b"\x89MCAP0\r\n")
               and b"singularity_monitor" in _mcap_library(Path(e.path)) for e in mcaps)


def check_replaceable(path: StrPath, flag: str, bag: bool = False) -> None:
    """Refuse (one line naming ``flag``) to delete ``path`` unless it does not exist or is
    ours: an output directory of ours, or with ``bag`` a bag we wrote."""
    path = Path(path)
    try:
        mode = os.lstat(path).st_mode
    except (FileNotFoundError, NotADirectoryError):
        return  # nothing there to delete (creating it says why it cannot be written)
    except OSError as exc:
        raise OutputRefused(f"{flag}: {path}: cannot check it: {_err(exc)}") from None
    if stat.S_ISLNK(mode):
        raise OutputRefused(f"{flag}: {path} is a symbolic link: not replacing it (name the "
                            "directory itself, or a new one)")
    ours = is_our_bag(path) if bag else is_ours(path)
    if not ours:
        what = "a bag this package wrote" if bag else "an output directory of this package"
        raise OutputRefused(f"{flag}: {path} exists and is not {what}: not deleting it (name a "
                            "new directory, or remove it yourself)")


def remove_tree(path: StrPath) -> None:
    """Remove ``path``: a link or file is unlinked (its target kept), a directory removed
    without following any link inside (``shutil.rmtree``'s descriptor-based walk)."""
    path = Path(path)
    try:
        mode = os.lstat(path).st_mode
    except FileNotFoundError:
        return
    if stat.S_ISDIR(mode):
        shutil.rmtree(path)
    else:
        os.unlink(path)


class OutputLock:
    """An exclusive ``flock`` on ``directory/.lock`` while the run lasts; a second run into the
    directory is refused with one line (the lock goes with the process, even on SIGKILL)."""

    def __init__(self, directory: StrPath, flag: str = "--out") -> None:
        self.path = Path(directory) / ".lock"
        self.flag = flag
        self.fd: int | None = None

    def __enter__(self) -> OutputLock:
        flags = os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0) | getattr(os, "O_CLOEXEC", 0)
        try:
            fd = os.open(self.path, flags, 0o644)
        except OSError as exc:
            raise OutputRefused(f"{self.flag} {self.path.parent}: cannot take the lock "
                                f"{self.path.name}: {_err(exc)}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise OutputRefused(f"{self.flag} {self.path.parent}: another run is writing "
                                    "there (locked); wait for it or choose another directory"
                                    ) from None
            raise OutputRefused(f"{self.flag} {self.path.parent}: cannot lock: {_err(exc)}"
                                ) from None
        self.fd = fd
        return self

    def __exit__(self, *exc: object) -> None:
        if self.fd is not None:
            os.close(self.fd)  # releases the lock
            self.fd = None


_RENAME_EXCHANGE = 2


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` atomically (Linux ``renameat2``); False where unsupported."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd = -100
    rc = fn(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), _RENAME_EXCHANGE)
    if rc == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale_siblings(target: Path) -> None:
    """Remove the staging siblings of ``target`` that runs killed before the end left (their
    process is gone and they carry our marker)."""
    parent, prefix = target.parent, f".{target.name}{_STAGE}"
    for e in _entries(parent) or []:
        if not e.name.startswith(prefix):
            continue
        pid = e.name[len(prefix):].split("-", 1)[0]
        if pid.isdigit() and not _pid_alive(int(pid)) and is_ours(e.path):
            shutil.rmtree(e.path, ignore_errors=True)


class StagedDir:
    """A run's output directory built in a hidden sibling (``.<name>.sm-stage-<pid>-<n>``) and
    swapped into place by :meth:`commit`; :meth:`discard` (or leaving the ``with`` by an
    exception, a stop included) removes it and leaves ``target`` as it was. ``flag`` names the
    option in refusals (``--out``)."""

    def __init__(self, target: StrPath, flag: str = "--out") -> None:
        self.target = Path(target)
        self.flag = flag
        if self.target.name in ("", ".", "..") or os.path.islink(self.target):
            self.target = Path(os.path.realpath(self.target))  # the user named it: followed
        check_replaceable(self.target, flag)
        clean_stale_siblings(self.target)
        parent = self.target.parent
        try:
            parent.mkdir(parents=True, exist_ok=True)
            n = 0
            while True:
                self.path = parent / f".{self.target.name}{_STAGE}{os.getpid()}-{n}"
                try:
                    os.mkdir(self.path)
                    break
                except FileExistsError:
                    n += 1
            write_marker(self.path)
        except OSError as exc:
            raise OutputRefused(f"cannot write to output directory {self.target}: "
                                f"{_err(exc)}") from None

    def __enter__(self) -> StagedDir:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is not None:
            self.discard()

    def commit(self) -> None:
        """Put the staged outputs at ``target`` (atomically when ``target`` exists: the earlier
        run's directory is swapped out and then removed)."""
        check_replaceable(self.target, self.flag)  # still ours at the end
        try:
            try:
                os.rename(self.path, self.target)  # no target, or an empty directory
                return
            except OSError as exc:
                if exc.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                    raise
            if not _exchange(self.path, self.target):
                old = self.target.with_name(f".{self.target.name}{_STAGE}{os.getpid()}-old")
                os.rename(self.target, old)
                os.rename(self.path, self.target)
                self.path = old
        except OSError as exc:
            self.discard()
            raise OutputRefused(f"cannot put the outputs into {self.target}: {_err(exc)}"
                                ) from None
        self.discard()  # now holds the earlier run

    def discard(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)
