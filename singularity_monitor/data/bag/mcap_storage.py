"""The MCAP storage of a bag (:class:`McapStorage`, a :class:`~.batch.BagStorage`): topics,
counts and batches of its files, read by :class:`~.mcap_scan.McapScan`, and its MCAP-only chunk
index methods for reading it in independent ranges (:meth:`McapStorage.chunks`,
:meth:`McapStorage.chunk_batches`).
"""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from singularity_monitor.data.bag.batch import MessageBatch, ReadReport, emit_batch
from singularity_monitor.data.bag.chunk_ranges import ChunkInfo, index_counts
from singularity_monitor.data.bag.common import MCAP_MAGIC, BagError
from singularity_monitor.data.bag.mcap_index import McapIndex, chunked_only, read_index, watermarks
from singularity_monitor.data.bag.mcap_scan import McapScan

__all__ = ["McapStorage", "topic_indices"]


class McapStorage:
    """The MCAP files of a bag (a directory's, or one file), read by :class:`McapScan`."""

    counts_from = "MCAP summary"

    def __init__(self, files: list[Path], name: Path | None = None):
        self.files = files
        self.path = name if name is not None else files[0]  # what messages call the bag
        self.notes: list[str] = []
        self._indexes: dict[Path, McapIndex | None] = {}
        for f in files:
            with open(f, "rb") as fh:
                magic = fh.read(8)
            if not MCAP_MAGIC.startswith(magic):  # a shorter prefix is a truncated MCAP
                raise BagError(f"{f}: not an MCAP file")

    def index(self, path: Path) -> McapIndex | None:
        if path not in self._indexes:
            self._indexes[path] = read_index(path, self.notes)
        return self._indexes[path]

    def topics(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for path in self.files:
            idx = self.index(path)
            if idx is not None:
                chans, schemas = idx.summary.channels, idx.summary.schemas
            else:
                scan = McapScan(path, ReadReport(), None)
                for _ in scan.units():
                    pass
                chans, schemas = scan.channels, scan.schemas
            for ch in chans.values():
                sch = schemas.get(ch.schema_id)
                out.setdefault(ch.topic, sch.name if sch else "")
        return out

    def channel_metadata(self) -> dict[str, dict]:
        """{topic: channel metadata} from the intact summaries (first channel per topic)."""
        out: dict[str, dict] = {}
        for path in self.files:
            idx = self.index(path)
            if idx is not None:
                for ch in idx.summary.channels.values():
                    out.setdefault(ch.topic, dict(ch.metadata))
        return out

    def expected_counts(self) -> dict[str, int] | None:
        """Messages per topic by the summaries' statistics; None unless every file has an
        intact summary with statistics."""
        out: dict[str, int] = {}
        for path in self.files:
            idx = self.index(path)
            if idx is None or idx.summary.statistics is None:
                return None
            stats = idx.summary.statistics
            for cid, n in stats.channel_message_counts.items():
                ch = idx.summary.channels.get(cid)
                if ch is not None:
                    out[ch.topic] = out.get(ch.topic, 0) + int(n)
        return out

    def batches(self, wanted: set | None, report: ReadReport) -> Iterator[MessageBatch]:
        entries: list = []  # (topic, schema, file index) per topic index
        report.notes.extend(self.notes)
        for fi, path in enumerate(self.files):
            idx = self.index(path)
            scan = McapScan(path, report, idx)
            marks = watermarks(idx)
            index: dict[int, int] = {}  # channel id -> topic index (-1: not wanted)
            pool: MessageBatch | None = None
            for offset, unit in scan.units():
                if not unit.count:
                    continue
                # Everything older than the earliest message still unread can go out now.
                low = marks.get(offset) if offset is not None else None
                if low is None:
                    low = int(unit.log_time.min())
                if pool is not None:
                    k = int(np.searchsorted(pool.log_time, low, side="right"))
                    if k:
                        yield pool.take(0, k)
                        pool = pool.take(k, len(pool)) if k < len(pool) else None
                topic = topic_indices(unit.channel, scan, index, entries, wanted, fi)
                keep = topic >= 0
                if not keep.all():
                    if not keep.any():
                        continue
                    new = MessageBatch(unit.buf, unit.offset[keep], unit.length[keep],
                                       unit.log_time[keep], topic[keep], entries)
                else:
                    new = MessageBatch(unit.buf, unit.offset, unit.length, unit.log_time,
                                       topic, entries)
                pool = new.sorted() if pool is None else pool.then(new)
            if pool is not None:
                yield pool

    # -- the chunk index: reading the bag in independent ranges ----------------------------
    def chunks(self) -> list[ChunkInfo] | None:
        """The MCAP chunk index of every file of the bag, in reading order (file by file, each
        file's chunks by offset), or None when a file has no intact summary with a chunk
        index, or holds messages outside the chunks it lists (or the bag is not MCAP): such a
        bag is only read whole."""
        out: list[ChunkInfo] = []
        for fi, path in enumerate(self.files):
            idx = self.index(path)
            if idx is None or not idx.chunks or not chunked_only(path, idx):
                return None
            for ci in idx.chunks:
                out.append(ChunkInfo(fi, ci.chunk_start_offset, ci.chunk_length,
                                     ci.message_start_time, ci.message_end_time,
                                     ci.uncompressed_size, index_counts(ci, idx.summary)))
        return out

    def between_chunks(self) -> ReadReport:
        """What a whole read (:meth:`batches`) would report of everything but the indexed
        chunks' contents: every other record (message indexes, definitions, the summary) is
        walked as the whole read walks it, each indexed chunk is skipped by its index entry
        and counted as read. An intact file gives a report with nothing to say (no note, no
        damage, every byte read); damage between chunks shows as it would in the whole read.
        (Chunk contents are checked by :meth:`chunk_batches`.)"""
        report = ReadReport()
        for path in self.files:
            for _ in McapScan(path, report, self.index(path), skip_chunks=True).units():
                pass
        return report

    def chunk_batches(self, first: int, stop: int, wanted: set | None
                      ) -> Iterator[MessageBatch]:
        """Like :meth:`batches` for chunks ``first`` to ``stop - 1`` of :meth:`chunks` only,
        in log-time order within that range. Where every chunk before ``first`` ends no later
        than every chunk from ``first`` on starts (a clean boundary, :func:`clean_boundaries`),
        the batches of consecutive ranges are, back to back, exactly what :meth:`batches`
        yields for an undamaged bag. Raises BagError on a chunk that is damaged or was only
        recovered (the caller then reads the bag whole, where the damage is reported)."""
        index_all = self.chunks()
        if index_all is None:
            raise BagError(f"{self.path}: no chunk index; the bag can only be read whole")
        if not 0 <= first <= stop <= len(index_all):
            raise BagError(f"{self.path}: chunk range {first}:{stop} outside 0:{len(index_all)}")
        report = ReadReport()
        entries: list = []
        chosen = index_all[first:stop]
        for fi in sorted({c.file for c in chosen}):
            path = self.files[fi]
            idx = self.index(path)
            assert idx is not None  # chunks() found an intact index in every file
            scan = McapScan(path, report, idx)
            by_offset = {ci.chunk_start_offset: ci for ci in idx.chunks}
            mine = [c for c in chosen if c.file == fi]
            marks = [0] * len(mine)
            low = None
            for i in range(len(mine) - 1, -1, -1):
                low = mine[i].start_ns if low is None else min(low, mine[i].start_ns)
                marks[i] = low
            index: dict[int, int] = {}
            pool: MessageBatch | None = None
            with open(path, "rb") as f:
                for i, c in enumerate(mine):
                    unit = scan.indexed_chunk(f, by_offset[c.offset])
                    if report.damaged or report.recovered:
                        bad = (report.damaged or report.recovered)[-1]
                        raise BagError(f"{path}: {bad.get('error') or bad.get('why')}")
                    if unit is None or not unit.count:
                        continue
                    if pool is not None:
                        k = int(np.searchsorted(pool.log_time, marks[i], side="right"))
                        if k:
                            yield emit_batch(report, pool.take(0, k))
                            pool = pool.take(k, len(pool)) if k < len(pool) else None
                    topic = topic_indices(unit.channel, scan, index, entries, wanted, fi)
                    keep = topic >= 0
                    if not keep.any():
                        continue
                    new = MessageBatch(unit.buf, unit.offset[keep], unit.length[keep],
                                       unit.log_time[keep], topic[keep], entries)
                    pool = new.sorted() if pool is None else pool.then(new)
            if pool is not None:
                yield emit_batch(report, pool)


def topic_indices(channel: np.ndarray, scan: McapScan, index: dict, entries: list,
                  wanted: set | None, fi: int) -> np.ndarray:
    """The entry (topic, schema, file) index of every message of a chunk from its channel
    ids, -1 for a channel not wanted or unknown; new channels are added to ``index`` and
    ``entries`` on first sight (both readers' rule)."""
    ids = np.unique(channel)
    for cid in ids.tolist():
        if cid not in index:
            ch = scan.channels.get(cid)
            if ch is None or (wanted is not None and ch.topic not in wanted):
                index[cid] = -1
                continue
            entries.append((ch.topic, scan.schemas.get(ch.schema_id), fi))
            index[cid] = len(entries) - 1
    if len(ids) == 1:
        return np.full(channel.shape[0], index[int(ids[0])], dtype=np.int64)
    lut = np.array([index[c] for c in ids.tolist()], dtype=np.int64)
    return lut[np.searchsorted(ids, channel)]
