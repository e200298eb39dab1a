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
"""
from __future__ import annotations

import bisect
import io
import os
import struct
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import breakup_chunk

from singularity_monitor.core.files import FileRefused, check_regular_file
from singularity_monitor.data.bag.common import MCAP_MAGIC, BagError, topic_name
from singularity_monitor.data.bag.metadata import BagMetadata, bag_files, read_metadata

#: Largest uncompressed chunk read (rosbag2 and this package write 768 KiB chunks; a larger
#: claim is taken as damage rather than allocated).
MAX_CHUNK_BYTES = 256 * 1024 * 1024
_KNOWN_OPCODES = frozenset(int(o) for o in Opcode)
_FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc


@dataclass
class ReadReport:
    """What the last completed ``messages()``/``decoded()``/``batches()`` iteration saw."""
    truncated: bool = False          # the file ended (or broke, without a summary) early
    bytes_total: int = 0             # size of the file(s)
    bytes_read_ok: int = 0           # bytes of the records read without damage
    messages: int = 0                # messages yielded
    chunks: int = 0                  # complete chunks read
    counts: dict = field(default_factory=dict)   # messages yielded per topic
    error: str | None = None      # one line: why reading stopped early, if it did
    #: indexed chunks (or byte ranges) that could not be read: dicts with file, offset,
    #: length, start_ns, end_ns (log-time span, None if unknown), error
    damaged: list = field(default_factory=list)
    #: chunks read although their record header was damaged: dicts with file, offset, why
    recovered: list = field(default_factory=list)
    skipped_records: int = 0         # records with an unknown opcode, skipped
    #: messages per topic the MCAP summaries promise (statistics); None without summaries
    expected: dict | None = None
    notes: list = field(default_factory=list)    # one-line remarks (metadata.yaml, index)

    @property
    def missing(self) -> dict | None:
        """Messages per topic the summaries promise but the reading did not yield."""
        if self.expected is None:
            return None
        return {t: n - self.counts.get(t, 0) for t, n in self.expected.items()
                if n > self.counts.get(t, 0)}

    @property
    def complete(self) -> bool:
        """Everything the bag holds was read: not truncated, no damaged chunk."""
        return not self.truncated and not self.damaged


class BagStorage(Protocol):
    """What BagReader needs from a storage format (MCAP here, SQLite3 in :mod:`.sqlite`)."""

    files: list
    counts_from: str  # what expected_counts() counts, as a note names it

    def topics(self) -> dict[str, str]: ...

    def batches(self, topics: set | None, report: ReadReport) -> Iterator[MessageBatch]: ...

    def expected_counts(self) -> dict[str, int] | None: ...


@dataclass
class _Index:
    """An intact summary (CRC checked) of one MCAP file."""
    summary: Any
    chunks: list            # ChunkIndex records sorted by offset
    data_end: int           # where the summary (or DataEnd) starts: no chunk beyond


def _read_index(path: Path, notes: list | None = None) -> _Index | None:
    """The summary of an MCAP file when it is intact and consistent, else None (never
    raises); an inconsistent or CRC-failing summary is noted in ``notes``."""
    try:
        from mcap.reader import make_reader

        size = path.stat().st_size
        with open(path, "rb") as f:
            if size < 8 + _FOOTER_BYTES + 8:
                return None
            f.seek(size - 8 - _FOOTER_BYTES)
            tail = f.read(_FOOTER_BYTES + 8)
            if tail[-8:] != MCAP_MAGIC or tail[0] != Opcode.FOOTER:
                return None
            start, offsets, crc = struct.unpack_from("<QQI", tail, 9)
            if start == 0 or start > size - 8 - _FOOTER_BYTES:
                return None
            if crc:
                f.seek(start)
                body = f.read(size - 8 - 4 - start)
                if zlib.crc32(body) != crc:
                    if notes is not None:
                        notes.append(f"{path.name}: the summary section fails its CRC; "
                                     "the file is read without it")
                    return None
            f.seek(0)
            summary = make_reader(f).get_summary()
        if summary is None:
            return None
        chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
        end = 8
        for ci in chunks:
            if ci.chunk_start_offset < end or ci.chunk_length < 9 \
                    or ci.chunk_start_offset + ci.chunk_length > start:
                if notes is not None:
                    notes.append(f"{path.name}: the summary's chunk index is inconsistent; "
                                 "the file is read without it")
                return None
            end = ci.chunk_start_offset + ci.chunk_length
        return _Index(summary, chunks, start)
    except Exception:  # noqa: BLE001 - truncated/damaged: callers scan instead
        return None


class _Scan:
    """One MCAP file, record by record, guided by its summary's chunk index when intact."""

    def __init__(self, path: Path, report: ReadReport, index: _Index | None,
                 skip_chunks: bool = False):
        self.path = path
        self.report = report
        self.index = index
        self.skip_chunks = skip_chunks  # indexed chunks taken as read (their readers check)
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunked = bool(index is not None and index.chunks)  # a chunk seen or indexed
        self.data_ended = False
        if index is not None:
            for sch in index.summary.schemas.values():
                self.schemas.setdefault(sch.id, sch)
            for ch in index.summary.channels.values():
                self.channels.setdefault(ch.id, ch)

    def units(self) -> Iterator[tuple[int | None, _Unit]]:
        """Yields (chunk offset, or None for a loose message; messages) in file order."""
        rep, idx = self.report, self.index
        size = self.path.stat().st_size
        rep.bytes_total += size
        at = {ci.chunk_start_offset: ci for ci in idx.chunks} if idx else {}
        offsets = sorted(at)
        seen: set[int] = set()
        with open(self.path, "rb", buffering=1 << 20) as f:
            magic = f.read(8)
            if magic != MCAP_MAGIC:
                if not MCAP_MAGIC.startswith(magic):
                    raise BagError(f"{self.path}: not an MCAP file")
                rep.truncated = True
                rep.error = f"file ends at byte {len(magic)} inside the magic (truncated)"
                return
            pos = 8
            rep.bytes_read_ok += 8
            while True:
                if pos in at:                       # an indexed chunk: its extent is known
                    ci = at[pos]
                    seen.add(pos)
                    if self.skip_chunks:
                        rep.bytes_read_ok += ci.chunk_length
                        rep.chunks += 1
                        pos += ci.chunk_length
                        continue
                    unit = self._indexed_chunk(f, ci)
                    pos += ci.chunk_length
                    if unit is not None:
                        yield ci.chunk_start_offset, unit
                    continue
                k = bisect.bisect_right(offsets, pos)
                nxt = offsets[k] if k < len(offsets) else None
                f.seek(pos)
                head = f.read(9)
                if len(head) < 9:
                    if nxt is None:
                        rep.truncated = True
                        rep.error = (f"file ends at byte {pos + len(head)} before the footer "
                                     "(truncated)" + (f"; before: {rep.error}" if rep.error
                                                      else ""))
                        return
                opcode, length = struct.unpack("<BQ", head) if len(head) == 9 else (0, 1 << 62)
                limit = (nxt if nxt is not None else size) - pos - 9
                if length > limit:
                    if nxt is not None:             # resynchronise at the next indexed chunk
                        self._damage(pos, nxt - pos, f"record at byte {pos} (opcode "
                                     f"{opcode:#x}, {length} bytes) overruns the next chunk")
                        pos = nxt
                        continue
                    if idx is not None:  # past every indexed chunk: only index records left
                        rep.notes.append(f"{self.path.name}: record at byte {pos} (opcode "
                                         f"{opcode:#x}, {length} bytes) runs past the end of "
                                         "the file, after the last chunk (no message lost)")
                        break
                    rep.truncated = True
                    rep.error = (f"record at byte {pos} (opcode {opcode:#x}, {length} bytes) "
                                 f"is cut off by the end of the file (truncated)"
                                 + (f"; before: {rep.error}" if rep.error else ""))
                    return
                body = f.read(length)
                try:
                    unit = self._record(opcode, body, pos)
                except Exception as exc:  # noqa: BLE001 - any damage: report, skip the record
                    why = f"{type(exc).__name__}: {exc}".splitlines()[0]
                    # With an index, it knows every chunk: this record is not one of them.
                    # Without, a corrupt chunk is reported (no time span known); either way
                    # the scan goes on after the record's extent (a damaged length field
                    # shows as the next record running past the end of the file).
                    self._damage(pos, 9 + length, f"record at byte {pos} (opcode "
                                 f"{opcode:#x}) is corrupt: {why}",
                                 chunk=idx is None and opcode == Opcode.CHUNK)
                    if rep.error is None:
                        rep.error = f"record at byte {pos} (opcode {opcode:#x}) is corrupt: {why}"
                    pos += 9 + length
                    continue
                pos += 9 + length
                rep.bytes_read_ok += 9 + length
                if opcode == Opcode.FOOTER:
                    tail = f.read(8)
                    if tail != MCAP_MAGIC:
                        rep.truncated = True
                        rep.error = "footer is not followed by the closing magic (truncated)"
                    else:
                        rep.bytes_read_ok += 8
                    break
                if unit is not None:
                    yield (pos - 9 - length if opcode == Opcode.CHUNK or opcode not in
                           _KNOWN_OPCODES else None), unit
        for off in offsets:
            if off not in seen:  # never reached (a record before it ran past the footer)
                ci = at[off]
                self._damage(off, ci.chunk_length, "chunk never reached by the scan", ci)

    # -- records ------------------------------------------------------------------------------
    def _indexed_chunk(self, f, ci) -> _Unit | None:
        rep = self.report
        f.seek(ci.chunk_start_offset)
        raw = f.read(ci.chunk_length)
        header_ok = (len(raw) == ci.chunk_length and raw[0] == Opcode.CHUNK
                     and struct.unpack_from("<Q", raw, 1)[0] == ci.chunk_length - 9)
        try:
            if len(raw) != ci.chunk_length:
                raise EOFError("file ends inside the chunk")
            unit = self._chunk(raw[9:], ci.chunk_start_offset)
        except Exception as exc:  # noqa: BLE001
            why = f"{type(exc).__name__}: {exc}".splitlines()[0]
            self._damage(ci.chunk_start_offset, ci.chunk_length,
                         f"chunk at byte {ci.chunk_start_offset} cannot be read: {why}", ci)
            return None
        rep.bytes_read_ok += ci.chunk_length
        if not header_ok:
            rep.recovered.append({
                "file": self.path.name, "offset": ci.chunk_start_offset,
                "why": f"chunk at byte {ci.chunk_start_offset}: record header damaged (opcode "
                       f"{raw[0]:#x}, length {struct.unpack_from('<Q', raw, 1)[0]}); read by the "
                       "summary's chunk index, CRC valid"})
        return unit

    def _chunk(self, body: bytes, pos: int) -> _Unit:
        """The messages of a chunk record's body at file offset ``pos``: decompressed within
        MAX_CHUNK_BYTES whatever its header claims, CRC checked; a header field that
        disagrees with CRC-valid data (the uncompressed size) is noted as recovered."""
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        data = _decompress(chunk.compression, chunk.data)
        if chunk.uncompressed_crc:
            crc = zlib.crc32(data)
            if crc != chunk.uncompressed_crc:
                raise ValueError(f"CRC mismatch (expected {chunk.uncompressed_crc}, data "
                                 f"{crc})")
            if len(data) != chunk.uncompressed_size:
                self.report.recovered.append({
                    "file": self.path.name, "offset": pos,
                    "why": f"chunk at byte {pos}: its header says {chunk.uncompressed_size} "
                           f"bytes uncompressed, the data is {len(data)} with a valid CRC"})
        elif len(data) != chunk.uncompressed_size:
            raise ValueError(f"chunk decompresses to {len(data)} bytes, not "
                             f"{chunk.uncompressed_size} (and has no CRC)")
        unit = _Unit.scan(data)
        if unit is None:  # definitions or damage inside: mcap's record parser
            plain = Chunk(compression="", data=data, message_start_time=chunk.message_start_time,
                          message_end_time=chunk.message_end_time, uncompressed_crc=0,
                          uncompressed_size=len(data))
            msgs = []
            for rec in breakup_chunk(plain, validate_crc=False):
                if isinstance(rec, Message):
                    msgs.append(rec)
                else:
                    self._definition(rec)
            unit = _Unit.of(msgs)
        self.report.chunks += 1
        self.chunked = True
        return unit

    def _record(self, opcode: int, body: bytes, pos: int) -> _Unit | None:
        if opcode == Opcode.CHUNK:
            return self._chunk(body, pos)
        if opcode == Opcode.MESSAGE:
            if self.chunked or self.data_ended:
                # rosbag2 and this package never write a message outside a chunk in a chunked
                # file (nor after DataEnd): such a record is a damaged one (e.g. a message
                # index whose opcode byte flipped), not data: skipped, counted
                self.report.skipped_records += 1
                self.report.notes.append(f"{self.path.name}: record at byte {pos} is a message "
                                         "outside the chunks of a chunked file: skipped")
                return None
            return _Unit.of([Message.read(ReadDataStream(io.BytesIO(body)), len(body))])
        if opcode == Opcode.DATA_END:
            self.data_ended = True
        if opcode == Opcode.SCHEMA:
            self._definition(Schema.read(ReadDataStream(io.BytesIO(body))))
        elif opcode == Opcode.CHANNEL:
            self._definition(Channel.read(ReadDataStream(io.BytesIO(body))))
        elif opcode == Opcode.FOOTER:
            Footer.read(ReadDataStream(io.BytesIO(body)))
        elif opcode not in _KNOWN_OPCODES:
            # MCAP readers skip unknown records; but a flipped opcode byte of a chunk leaves a
            # body that still reads as a chunk with a valid CRC: that is a chunk.
            try:
                unit = self._chunk(body, pos)
            except Exception:  # noqa: BLE001 - not a chunk: skip it, counted
                self.report.skipped_records += 1
                return None
            self.report.recovered.append({
                "file": self.path.name, "offset": pos,
                "why": f"record at byte {pos} has the unknown opcode {opcode:#x} but its body "
                       "is a chunk with a valid CRC: read as a chunk"})
            return unit
        return None

    def _definition(self, rec) -> None:
        if isinstance(rec, Schema):
            self.schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            self.channels.setdefault(rec.id, rec)

    def _damage(self, offset: int, length: int, why: str, ci=None, chunk: bool = False) -> None:
        """A chunk (or a byte range holding one) that cannot be read goes to report.damaged;
        damage between chunks (message indexes, repeated definitions) loses no message: a
        note."""
        if ci is None and self.index is not None:  # the chunk this range covers, if any
            inside = [c for c in self.index.chunks
                      if offset <= c.chunk_start_offset < offset + length]
            ci = inside[0] if len(inside) == 1 else None
            chunk = chunk or bool(inside)
        if ci is None and not chunk:
            self.report.notes.append(f"{self.path.name}: {why} (between chunks: no message "
                                     "lost)")
            return
        self.report.damaged.append({
            "file": self.path.name, "offset": int(offset), "length": int(length),
            "start_ns": int(ci.message_start_time) if ci is not None else None,
            "end_ns": int(ci.message_end_time) if ci is not None else None,
            "error": why})


class _Unit:
    """Messages of one chunk (or one loose message): their data are byte ranges of ``buf``."""

    __slots__ = ("buf", "offset", "length", "log_time", "channel")

    def __init__(self, buf, offset, length, log_time, channel):
        self.buf, self.offset, self.length = buf, offset, length
        self.log_time, self.channel = log_time, channel

    @property
    def count(self) -> int:
        return self.offset.shape[0]

    @staticmethod
    def scan(data: bytes) -> _Unit | None:
        """The messages of a chunk's uncompressed records in one compiled pass; None when the
        chunk holds schema/channel records or anything odd (the general path handles it)."""
        from singularity_monitor.data.bag import scan as K

        buf = np.frombuffer(data, dtype=np.uint8)
        for cap in (len(data) // 31 + 16, len(data) // 9 + 1):
            arrays = [np.empty(cap, dtype=np.int64) for _ in range(5)]
            n = K.scan_records(buf, *arrays)
            if n >= 0 or cap > len(data) // 9:
                break
        if n < 0:
            return None
        op, start, length, channel, log_time = (a[:n] for a in arrays)
        if np.any((op == K.SCHEMA) | (op == K.CHANNEL)):
            return None
        m = op == K.MESSAGE
        return _Unit(buf, start[m] + 22, length[m] - 22, log_time[m], channel[m])

    @staticmethod
    def of(msgs: list) -> _Unit:
        length = np.array([len(m.data) for m in msgs], dtype=np.int64)
        offset = np.zeros(len(msgs), dtype=np.int64)
        np.cumsum(length[:-1], out=offset[1:])
        return _Unit(np.frombuffer(b"".join(m.data for m in msgs), dtype=np.uint8), offset,
                     length, np.array([m.log_time for m in msgs], dtype=np.int64),
                     np.array([m.channel_id for m in msgs], dtype=np.int64))


class MessageBatch:
    """Messages in log-time order (see :meth:`BagReader.batches`): message ``i`` is on topic
    ``entries[topic[i]]`` (topic name, schema, file index), logged at ``log_time[i]``, its CDR
    bytes are ``buf[offset[i]:offset[i] + length[i]]``."""

    __slots__ = ("buf", "offset", "length", "log_time", "topic", "entries")

    def __init__(self, buf, offset, length, log_time, topic, entries):
        self.buf, self.offset, self.length = buf, offset, length
        self.log_time, self.topic, self.entries = log_time, topic, entries

    def __len__(self) -> int:
        return self.offset.shape[0]

    def take(self, a: int, b: int) -> MessageBatch:
        return MessageBatch(self.buf, self.offset[a:b], self.length[a:b], self.log_time[a:b],
                            self.topic[a:b], self.entries)

    def data(self, i: int) -> bytes:
        o = int(self.offset[i])
        return self.buf[o:o + int(self.length[i])].tobytes()

    def compact(self) -> MessageBatch:
        """The same messages with a buffer holding only their bytes."""
        from singularity_monitor.data.bag import scan as K

        out = np.empty(int(self.length.sum()), dtype=np.uint8)
        offset = K.gather(self.buf, self.offset, self.length, out)
        return MessageBatch(out, offset, self.length, self.log_time, self.topic, self.entries)

    def then(self, other: MessageBatch) -> MessageBatch:
        """These messages, then ``other``'s, stably sorted by log time (the order a heap keyed
        by (log time, arrival) gives)."""
        a = self.compact()
        buf = np.concatenate([a.buf, other.buf])
        out = MessageBatch(buf, np.concatenate([a.offset, other.offset + a.buf.shape[0]]),
                           np.concatenate([a.length, other.length]),
                           np.concatenate([a.log_time, other.log_time]),
                           np.concatenate([a.topic, other.topic]), self.entries)
        return out.sorted()

    def sorted(self) -> MessageBatch:
        lt = self.log_time
        if lt.shape[0] < 2 or bool(np.all(lt[1:] >= lt[:-1])):
            return self
        k = np.argsort(lt, kind="stable")
        return MessageBatch(self.buf, self.offset[k], self.length[k], lt[k], self.topic[k],
                            self.entries)


class McapStorage:
    """The MCAP files of a bag (a directory's, or one file), read by :class:`_Scan`."""

    counts_from = "MCAP summary"

    def __init__(self, files: list[Path]):
        self.files = files
        self.notes: list[str] = []
        self._indexes: dict[Path, _Index | None] = {}
        for f in files:
            with open(f, "rb") as fh:
                magic = fh.read(8)
            if not MCAP_MAGIC.startswith(magic):  # a shorter prefix is a truncated MCAP
                raise BagError(f"{f}: not an MCAP file")

    def index(self, path: Path) -> _Index | None:
        if path not in self._indexes:
            self._indexes[path] = _read_index(path, self.notes)
        return self._indexes[path]

    def topics(self) -> dict[str, str]:
        out: dict[str, str] = {}
        for path in self.files:
            idx = self.index(path)
            if idx is not None:
                chans, schemas = idx.summary.channels, idx.summary.schemas
            else:
                scan = _Scan(path, ReadReport(), None)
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
            stats = idx.summary.statistics if idx is not None else None
            if stats is None:
                return None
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
            scan = _Scan(path, report, idx)
            marks = _watermarks(idx)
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
                topic = _topic_indices(unit.channel, scan, index, entries, wanted, fi)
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


def _decompress(compression: str, data: bytes) -> bytes:
    """A chunk's records, never more than MAX_CHUNK_BYTES whatever its headers claim."""
    if compression == "":
        out = bytes(data)
    elif compression == "zstd":
        import zstandard

        parts, total = [], 0
        with zstandard.ZstdDecompressor().stream_reader(data, read_across_frames=True) as r:
            while total <= MAX_CHUNK_BYTES:
                block = r.read(min(1 << 22, MAX_CHUNK_BYTES + 1 - total))
                if not block:
                    break
                parts.append(block)
                total += len(block)
        out = b"".join(parts)
    elif compression == "lz4":
        import lz4.frame

        d = lz4.frame.LZ4FrameDecompressor()
        out = d.decompress(data, max_length=MAX_CHUNK_BYTES + 1)
        if not d.eof and len(out) <= MAX_CHUNK_BYTES:
            raise ValueError("lz4 frame is incomplete")
    else:
        raise ValueError(f"unknown chunk compression {compression[:20]!r}")
    if len(out) > MAX_CHUNK_BYTES:
        raise ValueError(f"chunk decompresses to more than {MAX_CHUNK_BYTES} bytes")
    return out


def _watermarks(idx: _Index | None) -> dict[int, int]:
    """For an intact file: per chunk offset, the smallest message_start_time of that chunk
    and every later one (lets a linear scan emit in exact log-time order)."""
    if idx is None or not idx.chunks:
        return {}
    out, low = {}, None
    for ci in reversed(idx.chunks):
        low = ci.message_start_time if low is None else min(low, ci.message_start_time)
        out[ci.chunk_start_offset] = low
    return out


@dataclass(frozen=True)
class ChunkInfo:
    """One entry of a bag's MCAP chunk index (:meth:`BagReader.chunks`): the file (index in
    the bag), the chunk record's byte range, its messages' log-time span, its uncompressed
    size and its message count per topic (from its message index records' lengths; empty when
    the file has no message index)."""

    file: int
    offset: int
    length: int
    start_ns: int
    end_ns: int
    uncompressed_size: int
    messages: dict


def _index_counts(ci, summary) -> dict:
    """{topic: messages} of one chunk: each message index record (opcode, length, channel id,
    array length, 16 bytes per message) lies between its offset and the next one's."""
    offsets = sorted(ci.message_index_offsets.items(), key=lambda kv: kv[1])
    end = ci.chunk_start_offset + ci.chunk_length + ci.message_index_length
    out: dict[str, int] = {}
    for (cid, off), nxt in zip(offsets, [o for _c, o in offsets[1:]] + [end]):
        ch = summary.channels.get(cid)
        if ch is not None:
            out[ch.topic] = out.get(ch.topic, 0) + max(nxt - off - 15, 0) // 16
    return out


def clean_boundaries(chunks: list[ChunkInfo]) -> list[int]:
    """Indices i (0 < i < len) where a bag of these chunks can be cut into independent ranges
    [.., i) and [i, ..): a new file starts at i, or every earlier chunk of the file ends no
    later than every chunk of it from i on starts (log-time order is then the same whether
    the two sides are read apart or together)."""
    suffix_start = [0] * len(chunks)
    for i in range(len(chunks) - 1, -1, -1):
        later = i + 1 < len(chunks) and chunks[i + 1].file == chunks[i].file
        suffix_start[i] = min(chunks[i].start_ns, suffix_start[i + 1]) if later \
            else chunks[i].start_ns
    out = []
    latest = 0
    for i, c in enumerate(chunks):
        if i and (c.file != chunks[i - 1].file or latest <= suffix_start[i]):
            out.append(i)
        latest = c.end_ns if not i or c.file != chunks[i - 1].file else max(latest, c.end_ns)
    return out


def _chunked_only(path: Path, idx: _Index) -> bool:
    """The file's data section holds no message outside the chunks its index lists (other
    records - metadata, schemas - may sit between them)."""
    try:
        chunks = idx.chunks
        stats = idx.summary.statistics
        if stats is not None and stats.chunk_count != len(chunks):
            return False
        with open(path, "rb") as f:
            f.seek(8)
            opcode, length = struct.unpack("<BQ", f.read(9))
            if opcode != Opcode.HEADER:
                return False
            pos = 17 + length
            starts = {c.chunk_start_offset: c for c in chunks}
            seen = 0
            while pos < idx.data_end:
                c = starts.get(pos)
                if c is not None:  # a listed chunk and its message indexes
                    pos += c.chunk_length + c.message_index_length
                    seen += 1
                    continue
                f.seek(pos)
                opcode, length = struct.unpack("<BQ", f.read(9))
                if opcode == Opcode.DATA_END:
                    return seen == len(chunks)
                if opcode in (Opcode.MESSAGE, Opcode.CHUNK):
                    return False  # a message or a chunk the index does not list
                pos += 9 + length
            return False
    except Exception:  # noqa: BLE001 - anything odd: read the file whole
        return False


class BagReader:
    """Reads a rosbag2 bag (directory, single ``.mcap`` or ``.db3``) as a stream.

    Messages come in log-time order, chunk by chunk, never the whole file in memory. What
    could not be read is in ``report`` after an iteration (module doc). Opening raises
    :class:`BagError` (one line) for a missing path, anything that is not a regular file, a
    directory without bag files, a file that is not MCAP, an empty (0-byte) file, or a
    metadata.yaml that is malformed, too large or points outside the directory.
    """

    def __init__(self, path):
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
        if self.files[0].suffix == ".db3":
            from singularity_monitor.data.bag.sqlite import Db3Storage

            self.storage: BagStorage = Db3Storage(self.path, self.files)
        else:
            self.storage = McapStorage(self.files)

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
        get = getattr(self.storage, "channel_metadata", None)
        return get() if get is not None else {}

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

    def messages(self, topics=None) -> Iterator[tuple[str, str, int, bytes]]:
        """Yields ``(topic, msg_type, log_time_ns, cdr_bytes)`` in log-time order."""
        for topic, schema, _fi, log_time, data in self._iter(topics):
            yield topic, (schema.name if schema else ""), log_time, data

    def decoded(self, topics=None) -> Iterator[tuple[str, str, int, Any]]:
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

    def __exit__(self, *exc) -> None:
        pass

    def batches(self, topics=None) -> Iterator[MessageBatch]:
        """Like :meth:`messages`, a few thousand messages at a time (about one chunk per batch):
        the same messages in the same order, without a Python object per message."""
        wanted = None if topics is None else {topic_name(t) for t in topics} | set(topics)
        report = ReadReport()
        self.report = report
        for batch in self.storage.batches(wanted, report):
            yield self._emit_batch(report, batch)
        expected = self.storage.expected_counts()
        if expected is not None:
            report.expected = {t: n for t, n in expected.items() if wanted is None or t in wanted}
        report.notes.extend(self.metadata_notes())

    # -- chunk index: reading a bag in independent pieces -----------------------------------
    def chunks(self) -> list[ChunkInfo] | None:
        """The MCAP chunk index of every file of the bag, in reading order (file by file, each
        file's chunks by offset), or None when a file has no intact summary with a chunk
        index, or holds messages outside the chunks it lists (or the bag is not MCAP): such a
        bag is only read whole."""
        if not isinstance(self.storage, McapStorage):
            return None
        out: list[ChunkInfo] = []
        for fi, path in enumerate(self.files):
            idx = self.storage.index(path)
            if idx is None or not idx.chunks or not _chunked_only(path, idx):
                return None
            for ci in idx.chunks:
                out.append(ChunkInfo(fi, ci.chunk_start_offset, ci.chunk_length,
                                     ci.message_start_time, ci.message_end_time,
                                     ci.uncompressed_size, _index_counts(ci, idx.summary)))
        return out

    def between_chunks(self) -> ReadReport:
        """What a whole read (:meth:`batches`) would report of everything but the indexed
        chunks' contents: every other record (message indexes, definitions, the summary) is
        walked as the whole read walks it, each indexed chunk is skipped by its index entry
        and counted as read. An intact file gives a report with nothing to say (no note, no
        damage, every byte read); damage between chunks shows as it would in the whole read.
        (Chunk contents are checked by :meth:`chunk_batches`.)"""
        report = ReadReport()
        if isinstance(self.storage, McapStorage):
            for path in self.files:
                for _ in _Scan(path, report, self.storage.index(path), skip_chunks=True).units():
                    pass
        return report

    def chunk_batches(self, first: int, stop: int, topics=None) -> Iterator[MessageBatch]:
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
        wanted = None if topics is None else {topic_name(t) for t in topics} | set(topics)
        report = ReadReport()
        entries: list = []
        chosen = index_all[first:stop]
        for fi in sorted({c.file for c in chosen}):
            path = self.files[fi]
            idx = self.storage.index(path)
            scan = _Scan(path, report, idx)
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
                    unit = scan._indexed_chunk(f, by_offset[c.offset])
                    if report.damaged or report.recovered:
                        bad = (report.damaged or report.recovered)[-1]
                        raise BagError(f"{path}: {bad.get('error') or bad.get('why')}")
                    if unit is None or not unit.count:
                        continue
                    if pool is not None:
                        k = int(np.searchsorted(pool.log_time, marks[i], side="right"))
                        if k:
                            yield self._emit_batch(report, pool.take(0, k))
                            pool = pool.take(k, len(pool)) if k < len(pool) else None
                    topic = _topic_indices(unit.channel, scan, index, entries, wanted, fi)
                    keep = topic >= 0
                    if not keep.any():
                        continue
                    new = MessageBatch(unit.buf, unit.offset[keep], unit.length[keep],
                                       unit.log_time[keep], topic[keep], entries)
                    pool = new.sorted() if pool is None else pool.then(new)
            if pool is not None:
                yield self._emit_batch(report, pool)

    # -- internals ---------------------------------------------------------------------------
    def _iter(self, topics):
        for batch in self.batches(topics):
            buf, entries = batch.buf, batch.entries
            for t, o, n, lt in zip(batch.topic.tolist(), batch.offset.tolist(),
                                   batch.length.tolist(), batch.log_time.tolist()):
                topic, schema, fi = entries[t]
                yield topic, schema, fi, lt, buf[o:o + n].tobytes()

    @staticmethod
    def _emit_batch(report: ReadReport, batch: MessageBatch) -> MessageBatch:
        report.messages += len(batch)
        counts = np.bincount(batch.topic, minlength=len(batch.entries))
        for t in np.flatnonzero(counts).tolist():
            topic = batch.entries[t][0]
            report.counts[topic] = report.counts.get(topic, 0) + int(counts[t])
        return batch


def _topic_indices(channel: np.ndarray, scan, index: dict, entries: list, wanted, fi: int
                   ) -> np.ndarray:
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
