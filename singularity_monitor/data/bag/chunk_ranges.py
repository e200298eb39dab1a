"""A bag read in independent pieces (fleet's range tasks): the chunk index entries
(:class:`ChunkInfo`, with per-topic counts from the message index records) and where a bag
can be cut so that each side reads in the same log-time order as the whole
(:func:`clean_boundaries`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from mcap.records import ChunkIndex
    from mcap.summary import Summary

__all__ = ["ChunkInfo", "clean_boundaries", "index_counts"]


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


def index_counts(ci: ChunkIndex, summary: Summary) -> dict:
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
