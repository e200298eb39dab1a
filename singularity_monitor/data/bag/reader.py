"""BagReader: streaming reading of rosbag2 bags that never trusts the file.

MCAP bags (this package's and ``ros2 bag record -s mcap``'s) are read here; rosbag2 SQLite3
bags (``.db3``) through ``rosbags`` (:mod:`.sqlite`), behind the same :class:`BagStorage`
protocol, so every offline command reads both.

What an MCAP file can do wrong, and what the reader does (details in docs/reliability.md):

* **Truncated** (a killed recorder: no summary, no footer): read up to the last complete
  record; ``report.truncated``.
* **Damaged, with an intact summary** (its CRC checks): the summary's chunk index says where
  every chunk is. A chunk whose header bytes are damaged (opcode or length) but whose body
  reads with a valid CRC is *recovered* (``report.recovered``); a chunk that cannot be read
  is skipped and *reported* (``report.damaged``: byte range, log-time span, why), and reading
  goes on at the next indexed chunk. ``report.expected`` holds the summary statistics'
  message counts, so what is missing is known exactly.
* **Damaged, without a usable summary**: a record that cannot be read is skipped by its
  length (a corrupt chunk is reported in ``report.damaged``, without a time span) and the
  scan goes on; a damaged length shows as a record running past the end of the file, which
  ends the scan (``report.truncated``). A record with an unknown opcode whose body is a chunk
  with a valid CRC (a flipped opcode byte) is recovered, any other unknown record is skipped
  and counted (MCAP readers must skip unknown records), and a message record outside the
  chunks of a chunked file is not data (rosbag2 never writes one): skipped and counted.
* A chunk claiming more than :data:`MAX_CHUNK_BYTES` uncompressed, or a record longer than
  the rest of the file, is damage: nothing is allocated for it.

Modules by job: :mod:`.batch` (the batch and report types, the storage protocol),
:mod:`.mcap_index` (an MCAP summary, trusted only when intact), :mod:`.mcap_scan` (the
damage-tolerant scan), :mod:`.mcap_storage` (the MCAP storage), :mod:`.chunk_ranges` (reading
in independent chunk ranges, for fleet), :mod:`.sqlite` (SQLite3 bags); this module is the
front that picks the storage.
"""
from __future__ import annotations

import os
from collections.abc import Collection, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

from singularity_monitor.core.files import FileRefused, check_regular_file
from singularity_monitor.data.bag.batch import BagStorage, MessageBatch, ReadReport, emit_batch
from singularity_monitor.data.bag.chunk_ranges import ChunkInfo
from singularity_monitor.data.bag.common import BagError, topic_name
from singularity_monitor.data.bag.mcap_scan import MAX_CHUNK_BYTES
from singularity_monitor.data.bag.mcap_storage import McapStorage
from singularity_monitor.data.bag.metadata import BagMetadata, bag_files, read_metadata
from singularity_monitor.data.bag.sqlite import Db3Storage

if TYPE_CHECKING:
    from mcap.records import Schema

__all__ = ["MAX_CHUNK_BYTES", "BagReader"]


class BagReader:
    """Reads a rosbag2 bag (directory, single ``.mcap`` or ``.db3``) as a stream.

    Messages come in log-time order, chunk by chunk, never the whole file in memory. What
    could not be read is in ``report`` after an iteration (module doc). Opening raises
    :class:`BagError` (one line) for a missing path, anything that is not a regular file, a
    directory without bag files, a file that is not MCAP, an empty (0-byte) file, or a
    metadata.yaml that is malformed, too large or points outside the directory.
    """

    def __init__(self, path: str | os.PathLike[str]) -> None:
        self.path = Path(path)
        if not os.path.lexists(self.path):
            raise BagError(f"{self.path}: no such bag (file or directory)")
        self.metadata: BagMetadata | None = None
        self.report = ReadReport()
        self._topics: dict[str, str] | None = None
        if self.path.is_dir():
            try:
                self.metadata = read_metadata(self.path)
                storage_id = self.metadata.storage_identifier if self.metadata else ""
                mcaps = bag_files(self.path, self.metadata, ".mcap") \
                    if storage_id in ("", "mcap") else []
                db3s = bag_files(self.path, self.metadata, ".db3") if not mcaps else []
            except BagError as exc:
                raise BagError(f"{exc} (to read the data without metadata.yaml, pass the bag "
                               "file itself)") from None
            if not mcaps and not db3s:
                raise BagError(f"{self.path}: bag directory contains no .mcap or .db3 file")
            self.files = mcaps or db3s
        else:
            self.files = [self.path]
        for f in self.files:
            try:
                size = check_regular_file(f, what="bag file")
            except FileRefused as exc:
                raise BagError(str(exc)) from None
            if size == 0:
                raise BagError(f"{f}: empty bag (0 bytes)")
        self.storage: BagStorage = Db3Storage(self.path, self.files) \
            if self.files[0].suffix == ".db3" else McapStorage(self.files, self.path)

    # -- API ---------------------------------------------------------------------------------
    def topics(self) -> dict[str, str]:
        """{topic name: message type} of every channel in the bag (readable part)."""
        if self._topics is None:
            self._topics = self.storage.topics()
        return dict(self._topics)

    def expected_counts(self) -> tuple[dict[str, int] | None, str]:
        """(messages per topic the bag says it holds, where that comes from): "summary" for
        counts checked against the data (the MCAP summaries' statistics when every file has
        one, CRC-checked; a SQLite3 bag's messages rows, counted), else metadata.yaml's
        counts (an unchecked claim), else (None, "")."""
        stats = self.storage.expected_counts()
        if stats is not None:
            return stats, "summary"
        if self.metadata is not None and self.metadata.counts:
            return dict(self.metadata.counts), "metadata.yaml"
        return None, ""

    def channel_metadata(self) -> dict[str, dict]:
        """{topic: MCAP channel metadata (offered_qos_profiles, topic_type_hash)} where an
        intact summary has it; {} for other storages."""
        return self.storage.channel_metadata()

    def metadata_notes(self) -> list[str]:
        """Where metadata.yaml's message counts disagree with the storage's own (the MCAP
        summaries' statistics, the SQLite3 messages table's rows)."""
        stats = self.storage.expected_counts()
        if stats is None or self.metadata is None:
            return []
        bad = [f"{t} {n} (the data: {stats.get(t, 0)})" for t, n in self.metadata.counts.items()
               if n != stats.get(t, 0)]
        if not bad:
            return []
        return [f"metadata.yaml's message counts disagree with the {self.storage.counts_from}: "
                f"{'; '.join(bad[:4])}{'; ...' if len(bad) > 4 else ''}; metadata.yaml ignored"]

    def messages(self, topics: Collection[str] | None = None
                 ) -> Iterator[tuple[str, str, int, bytes]]:
        """Yields ``(topic, msg_type, log_time_ns, cdr_bytes)`` in log-time order."""
        for topic, schema, _fi, log_time, data in self._iter(topics):
            yield topic, (schema.name if schema else ""), log_time, data

    def decoded(self, topics: Collection[str] | None = None
                ) -> Iterator[tuple[str, str, int, Any]]:
        """Like :meth:`messages` with the CDR payload decoded into a Python object (fields as
        attributes, e.g. ``msg.position``, ``msg.header.stamp.sec``), via mcap_ros2."""
        from mcap_ros2.decoder import DecoderFactory

        factories: dict[int, DecoderFactory] = {}
        for topic, schema, fi, log_time, data in self._iter(topics):
            if schema is None:
                raise BagError(f"{topic}: no schema, cannot decode")
            fac = factories.setdefault(fi, DecoderFactory())
            try:
                dec = fac.decoder_for("cdr", schema)
                if dec is None:
                    raise BagError(f"{topic}: schema encoding {schema.encoding!r} not supported")
                obj = dec(data)
            except BagError:
                raise
            except Exception as exc:
                raise BagError(f"{topic}: cannot decode {schema.name}: "
                               f"{type(exc).__name__}: {exc}".splitlines()[0]) from exc
            yield topic, schema.name, log_time, obj

    def __enter__(self) -> BagReader:
        return self

    def __exit__(self, *exc: object) -> None:
        pass

    def batches(self, topics: Collection[str] | None = None
                ) -> Iterator[MessageBatch]:
        """Like :meth:`messages`, a few thousand messages at a time (about one chunk per batch):
        the same messages in the same order, without a Python object per message."""
        wanted = None if topics is None else {topic_name(t) for t in topics} | set(topics)
        report = ReadReport()
        self.report = report
        for batch in self.storage.batches(wanted, report):
            yield emit_batch(report, batch)
        expected = self.storage.expected_counts()
        if expected is not None:
            report.expected = {t: n for t, n in expected.items() if wanted is None or t in wanted}
        report.notes.extend(self.metadata_notes())

    # -- chunk index: reading a bag in independent pieces (MCAP only) ----------------------
    def chunks(self) -> list[ChunkInfo] | None:
        """The MCAP chunk index of every file of the bag, in reading order (file by file, each
        file's chunks by offset), or None when a file has no intact summary with a chunk
        index, or holds messages outside the chunks it lists (or the bag is not MCAP): such a
        bag is only read whole (:meth:`McapStorage.chunks`)."""
        return self.storage.chunks() if isinstance(self.storage, McapStorage) else None

    def between_chunks(self) -> ReadReport:
        """What a whole read would report of everything but the indexed chunks' contents
        (:meth:`McapStorage.between_chunks`); an empty report for other storages."""
        return self.storage.between_chunks() if isinstance(self.storage, McapStorage) \
            else ReadReport()

    def chunk_batches(self, first: int, stop: int, topics: Collection[str] | None = None
                      ) -> Iterator[MessageBatch]:
        """Like :meth:`batches` for chunks ``first`` to ``stop - 1`` of :meth:`chunks` only
        (:meth:`McapStorage.chunk_batches`); BagError for a bag without a chunk index."""
        if not isinstance(self.storage, McapStorage):
            raise BagError(f"{self.path}: no chunk index; the bag can only be read whole")
        wanted = None if topics is None else {topic_name(t) for t in topics} | set(topics)
        yield from self.storage.chunk_batches(first, stop, wanted)

    # -- internals ---------------------------------------------------------------------------
    def _iter(self, topics: Collection[str] | None
              ) -> Iterator[tuple[str, Schema | None, int, int, bytes]]:
        for batch in self.batches(topics):
            buf, entries = batch.buf, batch.entries
            for t, o, n, lt in zip(batch.topic.tolist(), batch.offset.tolist(),
                                   batch.length.tolist(), batch.log_time.tolist()):
                topic, schema, fi = entries[t]
                yield topic, schema, fi, lt, buf[o:o + n].tobytes()
