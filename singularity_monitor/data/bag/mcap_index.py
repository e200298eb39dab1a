"""The summary section of one MCAP file, trusted only when intact: its CRC checks and its chunk
index is consistent with the file (:func:`read_index`); what a linear scan needs from it to
emit in exact log-time order (:func:`watermarks`), and whether the file holds messages only in
the chunks it lists (:func:`chunked_only`, the condition for reading it in chunk ranges).
"""
from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from mcap.opcode import Opcode

from singularity_monitor.data.bag.common import MCAP_MAGIC

__all__ = ["FOOTER_BYTES", "McapIndex", "chunked_only", "read_index", "watermarks"]

FOOTER_BYTES = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, crc


@dataclass
class McapIndex:
    """An intact summary (CRC checked) of one MCAP file."""
    summary: Any
    chunks: list            # ChunkIndex records sorted by offset
    data_end: int           # where the summary (or DataEnd) starts: no chunk beyond


def read_index(path: Path, notes: list | None = None) -> McapIndex | None:
    """The summary of an MCAP file when it is intact and consistent, else None (never
    raises); an inconsistent or CRC-failing summary is noted in ``notes``."""
    try:
        from mcap.reader import make_reader

        size = path.stat().st_size
        with open(path, "rb") as f:
            if size < 8 + FOOTER_BYTES + 8:
                return None
            f.seek(size - 8 - FOOTER_BYTES)
            tail = f.read(FOOTER_BYTES + 8)
            if tail[-8:] != MCAP_MAGIC or tail[0] != Opcode.FOOTER:
                return None
            start, offsets, crc = struct.unpack_from("<QQI", tail, 9)
            if start == 0 or start > size - 8 - FOOTER_BYTES:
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
        return McapIndex(summary, chunks, start)
    except Exception:  # noqa: BLE001 - truncated/damaged: callers scan instead
        return None


def watermarks(idx: McapIndex | None) -> dict[int, int]:
    """For an intact file: per chunk offset, the smallest message_start_time of that chunk
    and every later one (lets a linear scan emit in exact log-time order)."""
    if idx is None or not idx.chunks:
        return {}
    out, low = {}, None
    for ci in reversed(idx.chunks):
        low = ci.message_start_time if low is None else min(low, ci.message_start_time)
        out[ci.chunk_start_offset] = low
    return out



def chunked_only(path: Path, idx: McapIndex) -> bool:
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
