"""Resuming a fleet run: a bag's output is complete and current, or it is computed again.

Each bag's outputs are its part files under ``margins/bag=<id>/`` and ``bags/<id>/summary.json``;
``bags/<id>/manifest.json`` is written last (atomically), naming the bag's fingerprint
(:func:`~singularity_monitor.offline.fleet.bags.fingerprint`), the configuration hash
(:func:`config_hash`), the part files and the bag's summary row. A bag is skipped when its
manifest exists with the same fingerprint and configuration and every file it names is
there; anything else (no manifest: the run was interrupted before the bag finished; another
fingerprint: the bag changed; another configuration) recomputes it, after removing the earlier
output, manifest first (:func:`~.tasks.plan_bag`): a part file is only ever overwritten once no
manifest names it. Bags that could not be read have no manifest and are tried again on every
run.
"""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from singularity_monitor.offline.outputs import write_json

__all__ = ["MANIFEST", "Layout", "config_hash", "read_current"]

MANIFEST = "manifest.json"
FORMAT = 1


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
    """Where a fleet run's files go under ``out``."""

    def __init__(self, out):
        self.out = Path(out)
        self.margins = self.out / "margins"
        self.bags = self.out / "bags"

    def part_dir(self, bag_id: str) -> Path:
        return self.margins / f"bag={bag_id}"

    def part(self, bag_id: str, k: int) -> Path:
        return self.part_dir(bag_id) / f"part-{k:05d}.parquet"

    def bag_dir(self, bag_id: str) -> Path:
        return self.bags / bag_id

    def manifest(self, bag_id: str) -> Path:
        return self.bag_dir(bag_id) / MANIFEST

    def write_manifest(self, bag_id: str, data: dict[str, Any]) -> None:
        write_json(self.manifest(bag_id), dict(data, format=FORMAT))


def read_current(layout: Layout, bag_id: str, fingerprint: str, config: str
                 ) -> dict[str, Any] | None:
    """The bag's manifest when its output is complete and current (module doc), else None."""
    try:
        m = json.loads(layout.manifest(bag_id).read_text())
    except (OSError, ValueError):
        return None
    if m.get("format") != FORMAT or m.get("fingerprint") != fingerprint \
            or m.get("config") != config:
        return None
    files = [layout.part_dir(bag_id) / p for p in m.get("parts", [])]
    files.append(layout.bag_dir(bag_id) / "summary.json")
    if not all(f.is_file() for f in files):
        return None
    return m
