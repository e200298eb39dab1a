"""A bag directory's ``metadata.yaml``, read as untrusted input.

``metadata.yaml`` is a plain file anyone can edit, so nothing in it is taken on trust:

* it is read only if it is a regular file of at most :data:`MAX_METADATA_BYTES`
  (:func:`~singularity_monitor.core.files.read_regular_file`);
* it is parsed with :func:`safe_yaml`: PyYAML's safe loader that also refuses anchors and
  aliases (an alias bomb of 10^8 leaves took 81 s to expand) and more than
  :data:`MAX_YAML_NODES` nodes;
* every path in ``relative_file_paths`` must be relative and stay inside the bag directory
  (no ``..``, no absolute path, no symlink leading out): :func:`bag_files` refuses the bag
  otherwise;
* its message counts are only a claim: readers compare them with the MCAP summaries'
  statistics (which are checked by a CRC) and with what was read (see
  :meth:`~singularity_monitor.data.bag.reader.BagReader.expected_counts`).
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from singularity_monitor.core.files import FileRefused, read_regular_file
from singularity_monitor.data.bag.common import BagError

__all__ = ["MAX_METADATA_BYTES", "MAX_YAML_NODES", "BagMetadata", "bag_files", "read_metadata",
           "safe_yaml"]

#: Largest metadata.yaml read (rosbag2's for a few hundred topics is well under 1 MiB).
MAX_METADATA_BYTES = 4 * 1024 * 1024
#: Largest number of YAML nodes (scalars, sequences, mappings) in one document.
MAX_YAML_NODES = 200_000


class _StrictSafeLoader(yaml.SafeLoader):
    """SafeLoader without anchors/aliases and with a node budget."""

    def __init__(self, stream: str | bytes, max_nodes: int) -> None:
        super().__init__(stream)
        self._nodes_left = max_nodes

    def compose_node(self, parent: yaml.Node | None, index: object) -> yaml.Node | None:
        event = self.peek_event()
        if isinstance(event, yaml.AliasEvent):
            raise yaml.YAMLError(f"aliases are refused (line {event.start_mark.line + 1})")
        anchor = getattr(event, "anchor", None)
        if anchor is not None:
            raise yaml.YAMLError(f"anchors are refused (&{anchor[:40]}, line "
                                 f"{event.start_mark.line + 1})")
        self._nodes_left -= 1
        if self._nodes_left < 0:
            raise yaml.YAMLError("more YAML nodes than the limit")
        return super().compose_node(parent, index)


def safe_yaml(text: str | bytes, what: str = "YAML", max_nodes: int = MAX_YAML_NODES) -> Any:
    """One YAML document, safely: no tags beyond the safe ones, no anchors or aliases, at
    most ``max_nodes`` nodes. Raises BagError with one line."""
    loader = _StrictSafeLoader(text, max_nodes)
    try:
        return loader.get_single_data()
    except yaml.YAMLError as exc:
        raise BagError(f"{what}: not valid YAML: {_yaml_why(exc)}") from None
    except (ValueError, TypeError, RecursionError) as exc:  # e.g. nesting beyond Python's stack
        raise BagError(f"{what}: not valid YAML: {type(exc).__name__}") from None
    finally:
        loader.dispose()


def _yaml_why(exc: yaml.YAMLError) -> str:
    """PyYAML's several-line message as one: the problem and where."""
    problem = getattr(exc, "problem", None)
    mark = getattr(exc, "problem_mark", None)
    if problem:
        where = f" (line {mark.line + 1}, column {mark.column + 1})" if mark is not None else ""
        context = getattr(exc, "context", None)
        return f"{context + ': ' if context else ''}{problem}{where}"
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


@dataclass
class BagMetadata:
    """The parts of metadata.yaml this package uses."""

    path: Path
    storage_identifier: str = ""
    relative_file_paths: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)   # topic -> message_count (a claim)
    types: dict = field(default_factory=dict)    # topic -> type


def read_metadata(directory: Path) -> BagMetadata | None:
    """The bag directory's metadata.yaml, or None if there is none. BagError if it is not a
    regular file, too large, not YAML, or not rosbag2_bagfile_information."""
    path = Path(directory) / "metadata.yaml"
    if not os.path.lexists(path):
        return None
    try:
        data = read_regular_file(path, MAX_METADATA_BYTES, "bag metadata")
    except FileRefused as exc:
        raise BagError(str(exc)) from None
    doc = safe_yaml(data, str(path))
    info = doc.get("rosbag2_bagfile_information") if isinstance(doc, dict) else None
    if not isinstance(info, dict):
        raise BagError(f"{path}: no rosbag2_bagfile_information mapping")
    meta = BagMetadata(path=path, storage_identifier=str(info.get("storage_identifier") or ""))
    paths = info.get("relative_file_paths") or []
    if not isinstance(paths, list) or not all(isinstance(p, str) for p in paths):
        raise BagError(f"{path}: relative_file_paths is not a list of file names")
    meta.relative_file_paths = paths
    for entry in info.get("topics_with_message_count") or []:
        try:
            tm = entry["topic_metadata"]
            name, count = str(tm["name"]), int(entry["message_count"])
            meta.types[name] = str(tm.get("type", ""))
        except (KeyError, TypeError, ValueError):
            continue  # a malformed entry claims nothing
        if count >= 0:
            meta.counts[name] = count
    return meta


def bag_files(directory: Path, meta: BagMetadata | None, suffix: str) -> list[Path]:
    """The ``suffix`` files of a bag directory: those metadata.yaml lists (each checked to be
    inside the directory; BagError for one that is not), else every ``*suffix`` file there."""
    directory = Path(directory)
    root = directory.resolve()
    files: list[Path] = []
    if meta is not None:
        for rel in meta.relative_file_paths:
            p = Path(rel)
            if p.is_absolute() or ".." in p.parts or not rel.strip():
                raise BagError(f"{meta.path}: relative_file_paths entry {rel[:100]!r} is not a "
                               "file inside the bag directory")
            full = directory / p
            try:
                inside = full.resolve().is_relative_to(root)
            except (OSError, RuntimeError):  # a symlink loop
                inside = False
            if not inside:
                raise BagError(f"{meta.path}: relative_file_paths entry {rel[:100]!r} leads "
                               "outside the bag directory")
            if rel.endswith(suffix) and os.path.lexists(full):
                files.append(full)
    if not files:
        files = sorted(p for p in directory.glob(f"*{suffix}")
                       if p.resolve().is_relative_to(root))
    return files
