"""One MCAP file read record by record, never trusted (module doc of :mod:`.reader`): the
damage-tolerant scan (:class:`McapScan`), guided by the summary's chunk index when it is
intact, and the messages of one chunk as arrays (:class:`ChunkMessages`), decompressed within
:data:`MAX_CHUNK_BYTES` (:func:`decompress_chunk`).
"""
from __future__ import annotations

import bisect
import io
import struct
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, ChunkIndex, Footer, McapRecord, Message, Schema
from mcap.stream_reader import breakup_chunk

from singularity_monitor.data.bag.batch import ReadReport
from singularity_monitor.data.bag.common import MCAP_MAGIC, BagError
from singularity_monitor.data.bag.mcap_index import McapIndex

__all__ = ["KNOWN_OPCODES", "MAX_CHUNK_BYTES", "ChunkMessages", "McapScan", "decompress_chunk"]

#: Largest uncompressed chunk read (rosbag2 and this package write 768 KiB chunks; a larger
#: claim is taken as damage rather than allocated).
MAX_CHUNK_BYTES = 256 * 1024 * 1024
KNOWN_OPCODES = frozenset(int(o) for o in Opcode)


class McapScan:
    """One MCAP file, record by record, guided by its summary's chunk index when intact."""

    def __init__(self, path: Path, report: ReadReport, index: McapIndex | None,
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

    def units(self) -> Iterator[tuple[int | None, ChunkMessages]]:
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
                    unit = self.indexed_chunk(f, ci)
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
                           KNOWN_OPCODES else None), unit
        for off in offsets:
            if off not in seen:  # never reached (a record before it ran past the footer)
                ci = at[off]
                self._damage(off, ci.chunk_length, "chunk never reached by the scan", ci)

    # -- records ------------------------------------------------------------------------------
    def indexed_chunk(self, f: BinaryIO, ci: ChunkIndex) -> ChunkMessages | None:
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

    def _chunk(self, body: bytes, pos: int) -> ChunkMessages:
        """The messages of a chunk record's body at file offset ``pos``: decompressed within
        MAX_CHUNK_BYTES whatever its header claims, CRC checked; a header field that
        disagrees with CRC-valid data (the uncompressed size) is noted as recovered."""
        chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
        data = decompress_chunk(chunk.compression, chunk.data)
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
        unit = ChunkMessages.scan(data)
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
            unit = ChunkMessages.of(msgs)
        self.report.chunks += 1
        self.chunked = True
        return unit

    def _record(self, opcode: int, body: bytes, pos: int) -> ChunkMessages | None:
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
            return ChunkMessages.of([Message.read(ReadDataStream(io.BytesIO(body)), len(body))])
        if opcode == Opcode.DATA_END:
            self.data_ended = True
        if opcode == Opcode.SCHEMA:
            self._definition(Schema.read(ReadDataStream(io.BytesIO(body))))
        elif opcode == Opcode.CHANNEL:
            self._definition(Channel.read(ReadDataStream(io.BytesIO(body))))
        elif opcode == Opcode.FOOTER:
            Footer.read(ReadDataStream(io.BytesIO(body)))
        elif opcode not in KNOWN_OPCODES:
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

    def _definition(self, rec: McapRecord) -> None:
        if isinstance(rec, Schema):
            self.schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            self.channels.setdefault(rec.id, rec)

    def _damage(self, offset: int, length: int, why: str, ci: ChunkIndex | None = None,
                chunk: bool = False) -> None:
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


class ChunkMessages:
    """Messages of one chunk (or one loose message): their data are byte ranges of ``buf``."""

    __slots__ = ("buf", "offset", "length", "log_time", "channel")

    def __init__(self, buf: np.ndarray, offset: np.ndarray, length: np.ndarray,
                 log_time: np.ndarray, channel: np.ndarray) -> None:
        self.buf, self.offset, self.length = buf, offset, length
        self.log_time, self.channel = log_time, channel

    @property
    def count(self) -> int:
        return self.offset.shape[0]

    @staticmethod
    def scan(data: bytes) -> ChunkMessages | None:
        """The messages of a chunk's uncompressed records in one compiled pass; None when the
        chunk holds schema/channel records or anything odd (the general path handles it)."""
        # imported here, not at the top: numba is paid for by readers only, not by writers
        from singularity_monitor.data.bag import scan as record_scan

        buf = np.frombuffer(data, dtype=np.uint8)
        for cap in (len(data) // 31 + 16, len(data) // 9 + 1):
            arrays = [np.empty(cap, dtype=np.int64) for _ in range(5)]
            n = record_scan.scan_records(buf, *arrays)
            if n >= 0 or cap > len(data) // 9:
                break
        if n < 0:
            return None
        op, start, length, channel, log_time = (a[:n] for a in arrays)
        if np.any((op == record_scan.SCHEMA) | (op == record_scan.CHANNEL)):
            return None
        m = op == record_scan.MESSAGE
        return ChunkMessages(buf, start[m] + 22, length[m] - 22, log_time[m], channel[m])

    @staticmethod
    def of(msgs: list) -> ChunkMessages:
        length = np.array([len(m.data) for m in msgs], dtype=np.int64)
        offset = np.zeros(len(msgs), dtype=np.int64)
        np.cumsum(length[:-1], out=offset[1:])
        return ChunkMessages(np.frombuffer(b"".join(m.data for m in msgs), dtype=np.uint8), offset,
                     length, np.array([m.log_time for m in msgs], dtype=np.int64),
                     np.array([m.channel_id for m in msgs], dtype=np.int64))


def decompress_chunk(compression: str, data: bytes) -> bytes:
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
