"""Finishing a bag that has no summary: what a user runs after a recorder was killed or hit a
file-size limit (``ulimit -f``).

Such a file ends after its last complete chunk: this package and the mcap library's stream
reader read it, but rosbags, the mcap library's indexed reader and ``ros2 bag`` need the summary
(chunk indexes, statistics) and a footer. :func:`repair_bag` appends them in place, as the
writer does after a full disk (:func:`~singularity_monitor.data.bag.finish.finish_file`: the
last chunk's message index rebuilt if it was cut, a partial record cut off), and writes
``metadata.yaml`` with the counts the file really holds. The schemas and channels come from
the file itself (the writer puts them in the chunks). A file that already has a summary is
left as it is.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import yaml
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.records import Channel, Metadata, Schema
from mcap.stream_reader import StreamReader

from singularity_monitor.data.bag.common import BagError
from singularity_monitor.data.bag.finish import DataScan, finish_file
from singularity_monitor.data.bag.metadata import bag_files, read_metadata, safe_yaml
from singularity_monitor.data.bag.writer import (
    BagTopic,
    bagfile_information,
    write_metadata_yaml,
)

__all__ = ["RepairResult", "repair_bag"]


@dataclass(frozen=True)
class RepairResult:
    """What :func:`repair_bag` found and did."""
    path: Path            # the MCAP file
    repaired: bool        # False: it already had a summary, nothing was written
    messages: int
    chunks: int


def _has_summary(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return make_reader(f).get_summary() is not None
    except (McapError, OSError, ValueError, EOFError, KeyError):
        return False


def _records(path: Path) -> tuple[list[Schema], list[Channel]]:
    """The schema and channel records of the file's complete part, in file order."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    schemas.setdefault(rec.id, rec)
                elif isinstance(rec, Channel):
                    channels.setdefault(rec.id, rec)
        except (McapError, OSError, ValueError, EOFError, KeyError, AssertionError):
            pass  # the end of the complete part: what was read so far is all there is
    return list(schemas.values()), list(channels.values())


def _topics(schemas: list[Schema], channels: list[Channel]) -> list[BagTopic]:
    by_id = {s.id: s for s in schemas}
    topics = []
    for c in channels:
        schema = by_id.get(c.schema_id)
        try:
            qos = safe_yaml(c.metadata.get("offered_qos_profiles", ""), "offered_qos_profiles")
        except BagError:
            qos = None
        topics.append(BagTopic(c.topic, schema.name if schema else "",
                               qos if isinstance(qos, list) else [],
                               c.metadata.get("topic_type_hash", "")))
    return topics


def repair_bag(directory: str | os.PathLike) -> RepairResult:
    """Finish the MCAP file of the bag directory ``directory`` in place (module doc).

    BagError (one line) when it is not a bag directory with one MCAP file, or when the disk
    (or the file-size limit) refuses the summary: the file is then as it was."""
    directory = Path(directory)
    if not directory.is_dir():
        raise BagError(f"{directory}: not a bag directory")
    files = bag_files(directory, read_metadata(directory), ".mcap")
    if len(files) != 1 or not files[0].is_file() or files[0].is_symlink():
        raise BagError(f"{directory}: expected one regular .mcap file, found {len(files)}")
    path = files[0]
    if _has_summary(path):
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
        stats = summary.statistics if summary is not None else None
        return RepairResult(path, False, stats.message_count if stats else 0,
                            len(summary.chunk_indexes) if summary is not None else 0)
    schemas, channels = _records(path)
    if not channels:
        raise BagError(f"{path}: no complete chunk with a channel: nothing to repair")
    topics = _topics(schemas, channels)
    names = {c.id: c.topic for c in channels}

    def info(scan: DataScan) -> dict:
        counts = {names[cid]: n for cid, n in scan.counts.items() if cid in names}
        return bagfile_information(path.name, topics, counts, *scan.start_and_duration)

    def rosbag2_record(scan: DataScan) -> Metadata:  # as the writer's close() adds it
        return Metadata(name="rosbag2", metadata={"serialized_metadata": yaml.safe_dump(
            info(scan), sort_keys=False).rstrip("\n")})

    try:
        fd = os.open(path, os.O_RDWR | os.O_NOFOLLOW)
    except OSError as exc:
        raise BagError(f"{path}: cannot open for writing: {exc.strerror or exc}") from None
    try:
        scan = finish_file(fd, os.fstat(fd).st_size, schemas, channels, rosbag2_record)
        os.fsync(fd)
    except OSError as exc:
        raise BagError(f"{path}: cannot write the summary ({exc.strerror or exc}): free some "
                       "space or raise the file-size limit, then run repair again") from None
    finally:
        os.close(fd)
    try:
        write_metadata_yaml(directory, info(scan), fsync=True)
    except OSError as exc:
        raise BagError(f"{directory}: the MCAP file is finished but metadata.yaml could not be "
                       f"written ({exc.strerror or exc})") from None
    return RepairResult(path, True, scan.message_count, len(scan.chunks))
