"""The bags of a fleet run: which they are, their ids and fingerprints, a local copy to read.

A bag is a local path or an fsspec URL (``file://``, ``memory://``, ``s3://``, ``gs://`` ...) of a
rosbag2 bag directory or a single ``.mcap`` file. Patterns with ``*``, ``?`` or ``[`` are
expanded (on the bag's filesystem). A bag on a filesystem other than the local one is copied
to a temporary directory on the worker that reads it (:func:`local_bag`), since the MCAP reader
works on local files.

The **fingerprint** says whether a bag's bytes changed since its output was written: for every
file of the bag, its name, size and modification time (or the store's ETag), and a hash of the
file's last MiB, which holds an MCAP file's summary (the chunk index, with each chunk's offset
and time span): a bag rewritten or appended to gets another fingerprint, without reading it all.
A local bag directory is walked as replay reads it: a link to a file counts as that file, a
link to a directory (``loop -> .``) is not descended into, so a bag replay reads is never a
fleet error for its links.

A remote bag's members are copied only to names inside the local copy
(:func:`~singularity_monitor.data.outdir.inside`): a member named ``bag/../../x`` makes the bag
an error row, never a file outside.
"""
from __future__ import annotations

import contextlib
import glob
import hashlib
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from singularity_monitor.data.outdir import OutputRefused, inside
from singularity_monitor.errors import ReplayError

__all__ = ["bag_id", "find_bags", "fingerprint", "is_local", "local_bag"]

TAIL_BYTES = 1 << 20
_GLOB = re.compile(r"[*?\[]")


def is_local(url: str) -> bool:
    """A plain path or a ``file://`` URL."""
    return "://" not in url or url.startswith("file://")


def _local_path(url: str) -> str:
    return url[len("file://"):] if url.startswith("file://") else url


def find_bags(patterns: Sequence[str]) -> list[str]:
    """The bags named by ``patterns`` (paths, URLs, globs), in order, each once. A pattern
    without wildcards is taken as one bag even if it does not exist (that bag's row then says
    so); a glob that matches nothing is an error."""
    out: list[str] = []
    for pat in patterns:
        if is_local(pat):
            path = _local_path(pat)
            prefix = "file://" if pat.startswith("file://") else ""
            matches = [prefix + m for m in sorted(glob.glob(path))] if _GLOB.search(path) \
                else [pat]
        else:
            import fsspec

            try:
                fs, path = fsspec.core.url_to_fs(pat)
                matches = [fs.unstrip_protocol(m) for m in sorted(fs.glob(path))] \
                    if _GLOB.search(path) else [pat]
            except (ImportError, ValueError, OSError) as exc:
                raise ReplayError(f"{pat}: {str(exc).splitlines()[0] if str(exc) else exc}") \
                    from None
        if not matches:
            raise ReplayError(f"no bag matches {pat}")
        out += [m for m in matches if m not in out]
    return out


def bag_id(url: str) -> str:
    """A name for the bag's outputs: its file or directory name (``[A-Za-z0-9._-]`` only) and 8
    hex digits of a hash of its absolute location, so same-named bags never collide."""
    where = os.path.abspath(_local_path(url)) if is_local(url) else url
    name = re.sub(r"\.mcap$", "", where.rstrip("/").rsplit("/", 1)[-1]) or "bag"
    name = re.sub(r"[^A-Za-z0-9._-]+", "_", name)[:64]
    return f"{name}-{hashlib.sha1(where.encode()).hexdigest()[:8]}"


def _fs(url: str):
    import fsspec

    if is_local(url):
        return fsspec.filesystem("file"), os.path.abspath(_local_path(url))
    return fsspec.core.url_to_fs(url)


def fingerprint(url: str) -> str:
    """The bag's fingerprint (module doc); ReplayError when it cannot be read."""
    try:
        fs, path = _fs(url)
        if not fs.exists(path):
            raise ReplayError(f"{url}: no such bag (file or directory)")
        if is_local(url) and os.path.isdir(path):
            return _local_fingerprint(path)
        files = sorted(fs.find(path)) if fs.isdir(path) else [path]
        h = hashlib.sha256()
        for f in files:
            info = fs.info(f)
            size = int(info.get("size") or 0)
            stamp = next((str(info[k]) for k in ("ETag", "etag", "mtime", "LastModified",
                                                 "last_modified", "created") if k in info), "")
            h.update(f"{os.path.relpath(f, path) if f != path else ''}\0{size}\0{stamp}\0"
                     .encode())
            if size:
                h.update(fs.cat_file(f, start=max(0, size - TAIL_BYTES)))
        return h.hexdigest()
    except ReplayError:
        raise
    except Exception as exc:  # noqa: BLE001 - any filesystem's error: one line
        raise ReplayError(f"{url}: cannot read: {str(exc).splitlines()[0] if str(exc) else exc}"
                          ) from None


def _local_fingerprint(path: str) -> str:
    """The fingerprint of a local bag directory, walked without following links to
    directories (a link to a file counts as the file; a broken link by its name)."""
    h = hashlib.sha256()
    entries = []
    for top, dirs, names in os.walk(path, followlinks=False):
        dirs.sort()
        entries += [os.path.join(top, n) for n in names]
        entries += [os.path.join(top, d) for d in dirs if os.path.islink(os.path.join(top, d))]
    for f in sorted(entries):
        rel = os.path.relpath(f, path)
        try:
            st = os.stat(f)
        except OSError:  # a broken or looping link: replay does not read it either
            h.update(f"{rel}\0link\0".encode())
            continue
        if not stat.S_ISREG(st.st_mode):  # a link to a directory: not descended into
            h.update(f"{rel}\0not-a-file\0".encode())
            continue
        h.update(f"{rel}\0{st.st_size}\0{st.st_mtime}\0".encode())
        if st.st_size:
            with open(f, "rb") as fh:
                fh.seek(max(0, st.st_size - TAIL_BYTES))
                h.update(fh.read(TAIL_BYTES))
    return h.hexdigest()


def _member(url: str, root: str, member: str, local: Path) -> Path:
    """Where the remote bag's file ``member`` is copied: inside ``local`` (ReplayError for a
    member whose name would leave it)."""
    prefix = root.rstrip("/") + "/"
    if not member.startswith(prefix):
        raise ReplayError(f"{url}: member {member[:200]!r} is not under the bag")
    try:
        return inside(local, member[len(prefix):])
    except OutputRefused:
        raise ReplayError(f"{url}: member {member[:200]!r} would be copied outside the bag's "
                          "local copy: refused") from None


@contextlib.contextmanager
def local_bag(url: str) -> Iterator[Path]:
    """A local path of the bag: itself when local, else a temporary copy (removed after)."""
    if is_local(url):
        yield Path(_local_path(url))
        return
    tmp = tempfile.mkdtemp(prefix="sm_fleet_")
    try:
        fs, path = _fs(url)
        if not fs.exists(path):
            raise ReplayError(f"{url}: no such bag (file or directory)")
        local = Path(tmp) / (path.rstrip("/").rsplit("/", 1)[-1] or "bag")
        try:
            if fs.isdir(path):
                local.mkdir()
                for f in fs.find(path):
                    dest = _member(url, path, f, local)
                    dest.parent.mkdir(parents=True, exist_ok=True)
                    fs.get_file(f, str(dest))
            else:
                fs.get_file(path, str(local))
        except ReplayError:
            raise
        except Exception as exc:  # noqa: BLE001 - any filesystem's error: one line
            raise ReplayError(f"{url}: cannot copy: "
                              f"{str(exc).splitlines()[0] if str(exc) else exc}") from None
        yield local
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
