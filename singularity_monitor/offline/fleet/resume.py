"""Resuming a fleet run: a bag's output is complete and current, or it is computed again.

Each bag's outputs are its part files under ``margins/bag=<id>/`` and ``bags/<id>/summary.json``;
``bags/<id>/manifest.json`` is written last (atomically), naming the bag's fingerprint
(:func:`~singularity_monitor.offline.fleet.bags.fingerprint`), the configuration hash
(:func:`config_hash`), every part file and summary.json with its size and SHA-256, and the
bag's summary row. A bag is skipped only when its manifest is current *and verified*
(:func:`read_current`):

* the manifest is read as a bounded regular file
  (:func:`~singularity_monitor.core.files.read_regular_file`: a FIFO or a directory there is
  refused at once, never waited on);
* every entry is a plain part name (``part-NNNNN.parquet``) inside the bag's part directory,
  no link followed (:func:`~singularity_monitor.data.outdir.inside`);
* every file it names has the size and SHA-256 it lists (a truncated or rewritten part is not
  current), and the part directory holds no other file (a dataset reader would read it);
* the numbers are recomputed from the files they describe: the row from summary.json, and the
  tick count, the smallest lambda_min and the lambda_min histogram from the parts' lambda_min
  column; a manifest that disagrees (an edited row) is not current.

Anything else (no manifest: the run was interrupted before the bag finished; another
fingerprint: the bag changed; another configuration; a check that fails) recomputes the bag,
after removing the earlier output, manifest first (:func:`~.tasks.plan_bag`): a part file is
only ever overwritten once no manifest names it. Bags that could not be read have no manifest
and are tried again on every run.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
import stat
from pathlib import Path
from typing import Any

import numpy as np

from singularity_monitor.core.files import FileRefused, read_regular_file
from singularity_monitor.data.outdir import inside
from singularity_monitor.offline.fleet.merge import lambda_histogram
from singularity_monitor.offline.outputs import write_json

__all__ = ["MANIFEST", "Layout", "config_hash", "file_entry", "read_current"]

MANIFEST = "manifest.json"
SUMMARY = "summary.json"
#: 2: each part and summary.json with its size and SHA-256 (format 1 manifests recompute)
FORMAT = 2
#: a manifest names a few parts and one histogram: far below this
MAX_MANIFEST_BYTES = 16 << 20
MAX_SUMMARY_BYTES = 64 << 20
PART_NAME = re.compile(r"part-\d{5}\.parquet\Z")


def config_hash(options: dict) -> str:
    """A hash of everything that decides a bag's output besides its bytes: the replay options
    (``options``, JSON-able), the per-tick schema (every declared field's name, scope, unit and
    type, so a new field recomputes every bag) and the package version."""
    import singularity_monitor
    from singularity_monitor.core.schema import FIELDS

    schema = [[f.name, f.scope.value, f.unit, f.kind.__name__] for f in FIELDS]
    text = json.dumps({"options": options, "schema": schema, "format": FORMAT,
                       "version": singularity_monitor.__version__}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()


class Layout:
    """Where a fleet run's files go under ``out``; every path is checked to stay inside
    ``out`` with no link followed (OutputRefused, a ReplayError, otherwise)."""

    def __init__(self, out):
        self.out = Path(out)
        self.margins = self.out / "margins"
        self.bags = self.out / "bags"

    def part_dir(self, bag_id: str) -> Path:
        return inside(self.out, f"margins/bag={bag_id}")

    def part(self, bag_id: str, k: int) -> Path:
        return inside(self.out, f"margins/bag={bag_id}/part-{k:05d}.parquet")

    def bag_dir(self, bag_id: str) -> Path:
        return inside(self.out, f"bags/{bag_id}")

    def manifest(self, bag_id: str) -> Path:
        return inside(self.out, f"bags/{bag_id}/{MANIFEST}")

    def summary(self, bag_id: str) -> Path:
        return inside(self.out, f"bags/{bag_id}/{SUMMARY}")

    def write_manifest(self, bag_id: str, data: dict[str, Any]) -> None:
        write_json(self.manifest(bag_id), dict(data, format=FORMAT))


def file_entry(path: Path) -> dict[str, Any]:
    """A manifest entry of a file just written: its name, size and SHA-256."""
    size, digest = _digest(path)
    return {"name": path.name, "size": size, "sha256": digest}


def _digest(path: Path) -> tuple[int, str]:
    """(size, SHA-256) of the regular file ``path``, opened without following a link."""
    fd = os.open(path, os.O_RDONLY | getattr(os, "O_NOFOLLOW", 0) | os.O_NONBLOCK)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise OSError(f"{path} is not a regular file")
        h, size = hashlib.sha256(), 0
        while block := os.read(fd, 1 << 20):
            h.update(block)
            size += len(block)
        return size, h.hexdigest()
    finally:
        os.close(fd)


def _verified(path: Path, entry: Any) -> bool:
    """``path`` is a regular file (not a link) of the size and SHA-256 ``entry`` lists."""
    if not isinstance(entry, dict):
        return False
    try:
        if os.lstat(path).st_size != entry.get("size"):  # cheap first: no hashing
            return False
        return _digest(path) == (entry.get("size"), entry.get("sha256"))
    except OSError:
        return False


def _lambda_column(parts: list[Path]) -> np.ndarray | None:
    """Every tick's lambda_min from the parts (only that column is read), or None."""
    import pyarrow.parquet as pq

    try:
        cols = [pq.read_table(p, columns=["lambda_min"]).column("lambda_min")
                .to_numpy(zero_copy_only=False) for p in parts]
    except Exception:  # noqa: BLE001 - any unreadable part: the bag is computed again
        return None
    return np.concatenate(cols) if cols else np.zeros(0)


def read_current(layout: Layout, bag_id: str, fingerprint: str, config: str
                 ) -> dict[str, Any] | None:
    """The bag's manifest when its output is complete, current and verified (module doc),
    with its row and histogram recomputed from the files; else None. A link planted at one of
    the bag's output paths raises OutputRefused (the bag becomes an error row)."""
    from singularity_monitor.offline.fleet.summary import summary_row

    path = layout.manifest(bag_id)
    try:
        m = json.loads(read_regular_file(path, MAX_MANIFEST_BYTES, "manifest"))
    except (FileRefused, ValueError):
        return None
    if not isinstance(m, dict) or m.get("format") != FORMAT \
            or m.get("fingerprint") != fingerprint or m.get("config") != config:
        return None
    entries = m.get("parts")
    if not isinstance(entries, list) or not all(
            isinstance(e, dict) and isinstance(e.get("name"), str)
            and PART_NAME.match(e["name"]) for e in entries):
        return None  # only our own part names: nothing outside, no "../../etc/passwd"
    parts = [inside(layout.out, f"margins/bag={bag_id}/{e['name']}") for e in entries]
    try:  # exactly the listed parts: another file there would be read as part of the dataset
        if sorted(os.listdir(layout.part_dir(bag_id))) != sorted(e["name"] for e in entries):
            return None
    except OSError:
        if entries:
            return None
    summary_path = layout.summary(bag_id)
    if not all(_verified(p, e) for p, e in zip(parts, entries)) \
            or not _verified(summary_path, m.get("summary")):
        return None
    try:
        summary = json.loads(read_regular_file(summary_path, MAX_SUMMARY_BYTES, "summary"))
        row = summary_row(summary, bag_id)
    except (FileRefused, ValueError, KeyError, TypeError, AttributeError):
        return None
    lam = _lambda_column(parts)
    if lam is None or row != m.get("row") or len(lam) != row["ticks"]:
        return None
    if len(lam) and float(np.min(lam)) != row["lambda_min"]:
        return None
    hist = lambda_histogram(lam).tolist() if len(lam) else None  # as finish_bag stores it
    if m.get("lambda_histogram") != hist:
        return None
    return dict(m, row=row, lambda_histogram=hist)
