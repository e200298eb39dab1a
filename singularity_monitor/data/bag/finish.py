"""Finishing an MCAP file whose writer failed: summary and footer rebuilt from the records.

When a write fails (a full disk) the mcap writer's bookkeeping no longer matches the file, so
its ``finish()`` cannot be used. :func:`finish_file` instead reads back the record *headers*
of the data section actually on disk (chunk headers, message index records, metadata
records; a chunk is decompressed only when its message index records are missing), and
writes what a complete file has after its data: a DataEnd record, the summary (schemas,
channels, statistics, chunk and metadata indexes, summary offsets, with its CRC), the footer
and the closing magic. The result opens in the ``mcap`` library, rosbags, Foxglove and
``ros2 bag``. :func:`scan_data` alone gives the messages per channel of such a file.
"""
from __future__ import annotations

import io
import os
import struct
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from mcap.data_stream import ReadDataStream, RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    McapRecord,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import get_chunk_data_stream

from singularity_monitor.data.bag.common import MCAP_MAGIC

__all__ = ["DataScan", "finish_file", "scan_data"]

_END_OPCODES = {Opcode.DATA_END, Opcode.FOOTER, Opcode.STATISTICS, Opcode.CHUNK_INDEX,
                Opcode.SUMMARY_OFFSET, Opcode.METADATA_INDEX, Opcode.ATTACHMENT_INDEX}


@dataclass
class DataScan:
    """What the data section of a file holds, from its record headers."""
    end: int = 8                                      # end of the last complete data record
    chunks: list = field(default_factory=list)        # ChunkIndex per chunk, in file order
    #: the last chunk's message index records are incomplete (the write failed among them)
    #: and nothing but they follow it: finish_file rewrites them (rosbags and every indexed
    #: reader find a chunk's messages only through them)
    reindex_last: bool = False
    metadata: list = field(default_factory=list)      # MetadataIndex per metadata record
    counts: dict = field(default_factory=dict)        # channel id -> messages
    start_ns: int | None = None
    end_ns: int | None = None

    @property
    def message_count(self) -> int:
        return sum(self.counts.values())

    @property
    def start_and_duration(self) -> tuple[int, int]:
        """(first log time, last - first) in ns, (0, 0) without messages: metadata.yaml's."""
        if self.start_ns is None or self.end_ns is None:
            return 0, 0
        return self.start_ns, self.end_ns - self.start_ns


def _pread(fd: int, n: int, offset: int) -> bytes:
    out = b""
    while len(out) < n:
        block = os.pread(fd, n - len(out), offset + len(out))
        if not block:
            break
        out += block
    return out


def scan_data(fd: int, limit: int) -> DataScan:
    """The data records of the file open as ``fd`` (read-only use), up to byte ``limit``; the
    scan stops at the first incomplete record or at the start of the summary section."""
    scan = DataScan()
    pos = 8
    chunk: ChunkIndex | None = None          # the chunk whose message indexes follow
    chunk_counts: dict[int, int] = {}
    indexed = False
    after_chunk = False  # a record other than a message index follows the open chunk

    def close_chunk(last: bool = False) -> None:
        nonlocal chunk, chunk_counts, indexed
        if chunk is None:
            return
        if not indexed or last:
            # the write may have failed among the message index records: count inside the
            # chunk, and if the indexes on disk do not cover it, have them rewritten
            inside, _ = _index_chunk(fd, chunk)
            counts = {cid: len(entries) for cid, entries in inside.items()}
            if counts != chunk_counts:
                if last and not after_chunk:
                    scan.reindex_last = True
                chunk_counts = counts
        for cid, n in chunk_counts.items():
            scan.counts[cid] = scan.counts.get(cid, 0) + n
        scan.chunks.append(chunk)
        chunk, chunk_counts, indexed = None, {}, False

    while pos + 9 <= limit:
        opcode, length = struct.unpack("<BQ", _pread(fd, 9, pos))
        if opcode in _END_OPCODES or pos + 9 + length > limit:
            break
        body_at = pos + 9
        if opcode == Opcode.CHUNK:
            close_chunk()
            after_chunk = False
            head = _pread(fd, min(length, 4096), body_at)
            start, end, usize, _crc, clen = struct.unpack_from("<QQQII", head, 0)
            compression = head[32:32 + clen].decode("utf-8", "replace")
            (csize,) = struct.unpack_from("<Q", head, 32 + clen)
            chunk = ChunkIndex(message_start_time=start, message_end_time=end,
                               chunk_start_offset=pos, chunk_length=9 + length,
                               message_index_offsets={}, message_index_length=0,
                               compression=compression, compressed_size=csize,
                               uncompressed_size=usize)
            scan.start_ns = start if scan.start_ns is None else min(scan.start_ns, start)
            scan.end_ns = end if scan.end_ns is None else max(scan.end_ns, end)
        elif opcode == Opcode.MESSAGE_INDEX and chunk is not None:
            cid, nbytes = struct.unpack("<HI", _pread(fd, 6, body_at))
            chunk.message_index_offsets[cid] = pos
            chunk.message_index_length += 9 + length
            chunk_counts[cid] = chunk_counts.get(cid, 0) + nbytes // 16
            indexed = True
        elif opcode == Opcode.METADATA:
            after_chunk = True
            (nlen,) = struct.unpack("<I", _pread(fd, 4, body_at))
            name = _pread(fd, nlen, body_at + 4).decode("utf-8", "replace")
            scan.metadata.append(MetadataIndex(offset=pos, length=9 + length, name=name))
        elif opcode != Opcode.MESSAGE_INDEX:
            after_chunk = True
        pos += 9 + length
        scan.end = pos
    close_chunk(last=True)
    return scan


def _index_chunk(fd: int, ci: ChunkIndex) -> tuple[dict[int, list[tuple[int, int]]], int]:
    """The message index entries (log time, offset in the uncompressed records) per channel
    of the chunk at ``ci``, read from its content (CRC checked), and the chunk's end offset."""
    body = _pread(fd, ci.chunk_length - 9, ci.chunk_start_offset + 9)
    stream, length = get_chunk_data_stream(Chunk.read(ReadDataStream(io.BytesIO(body))),
                                           validate_crc=True)
    entries: dict[int, list[tuple[int, int]]] = {}
    while stream.count < length:
        at = stream.count
        opcode = stream.read1()
        size = stream.read8()
        if opcode == Opcode.MESSAGE:
            cid = stream.read2()
            stream.read4()  # sequence
            log_time = stream.read8()
            entries.setdefault(cid, []).append((log_time, at))
            stream.read(size - 14)
        else:
            stream.read(size)
    return entries, ci.chunk_start_offset + ci.chunk_length


def _reindex_last(fd: int, scan: DataScan) -> None:
    """Write the last chunk's message index records afresh right after it (as mcap's writer
    does: one record per channel, entries in write order), replacing the partial ones."""
    chunk = scan.chunks[-1]
    entries, end = _index_chunk(fd, chunk)
    os.ftruncate(fd, end)
    scan.end = end  # until the new records are on disk, the file ends on the chunk
    b = RecordBuilder()
    chunk.message_index_offsets = {}
    for cid in sorted(entries):
        chunk.message_index_offsets[cid] = end + b.count
        MessageIndex(channel_id=cid, records=entries[cid]).write(b)
    chunk.message_index_length = b.count
    scan.end = _write_all(fd, b.end(), end)
    scan.reindex_last = False


def _drop_last(fd: int, scan: DataScan) -> None:
    """No room even for the last chunk's message index (the reserve covers it once the first
    chunk is written): keep the chunk and list it in the summary without one, as before the
    index was rebuilt - the mcap library and this package read it, rosbags does not - rather
    than lose its messages. The partial index records are cut off."""
    chunk = scan.chunks[-1]
    scan.end = chunk.chunk_start_offset + chunk.chunk_length
    os.ftruncate(fd, scan.end)
    chunk.message_index_offsets = {}
    chunk.message_index_length = 0
    scan.reindex_last = False


def _write_all(fd: int, data: bytes, offset: int) -> int:
    view = memoryview(data)
    while view:
        n = os.pwrite(fd, view, offset)
        view = view[n:]
        offset += n
    return offset


def finish_file(fd: int, limit: int, schemas: list[Schema], channels: list[Channel],
                metadata: Callable[[DataScan], Metadata] | None = None) -> DataScan:
    """Truncate the file open as ``fd`` (read-write) after its last complete data record
    below ``limit``, then append a metadata record (``metadata(scan)``, optional), DataEnd,
    the summary and the footer. Returns the scan (counts of what the file holds). Raises
    OSError when the disk refuses (the file is then truncated back to its data, still
    readable up to its last complete chunk)."""
    scan = scan_data(fd, limit)
    os.ftruncate(fd, scan.end)
    try:
        if scan.reindex_last:
            try:
                _reindex_last(fd, scan)
            except OSError:
                _drop_last(fd, scan)
        pos = scan.end
        b = RecordBuilder()
        if metadata is not None:
            record = metadata(scan)
            meta_at = pos
            record.write(b)
            scan.metadata.append(MetadataIndex(offset=meta_at, length=b.count, name=record.name))
        DataEnd(data_section_crc=0).write(b)
        pos = _write_all(fd, b.end(), pos)
        summary_start = pos
        s = RecordBuilder()
        offsets = []

        def group(opcode: int, records: Sequence[McapRecord]) -> None:
            if not records:
                return
            start = s.count
            for r in records:
                r.write(s)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=s.count - start))

        group(Opcode.SCHEMA, schemas)
        group(Opcode.CHANNEL, channels)
        group(Opcode.STATISTICS, [Statistics(
            message_count=scan.message_count, schema_count=len(schemas),
            channel_count=len(channels), attachment_count=0, metadata_count=len(scan.metadata),
            chunk_count=len(scan.chunks), message_start_time=scan.start_ns or 0,
            message_end_time=scan.end_ns or 0, channel_message_counts=dict(scan.counts))])
        group(Opcode.CHUNK_INDEX, scan.chunks)
        group(Opcode.METADATA_INDEX, scan.metadata)
        summary_offset_start = summary_start + s.count
        for o in offsets:
            o.write(s)
        summary = s.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start,
                                     summary_offset_start), crc)
        f = RecordBuilder()
        Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
               summary_crc=crc).write(f)
        _write_all(fd, summary + f.end() + MCAP_MAGIC, pos)
    except OSError:
        os.ftruncate(fd, scan.end)  # back to a file that ends on a complete record
        raise
    return scan
