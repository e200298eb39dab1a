"""An MCAP file's chunks read by the mcap library's own reader, independent of the package's
(a plain module: tests import it by name)."""
from __future__ import annotations

import io
from pathlib import Path

from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk


def chunk_table(path: Path) -> list[tuple[int, int, list[tuple[str, int, bytes]]]]:
    """[(start, end, [(topic, log_time, data)])] per chunk of an intact file, by offset."""
    data = Path(path).read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    topic = {c.id: c.topic for c in summary.channels.values()}
    out = []
    for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        rec = next(StreamReader(io.BytesIO(
            data[ci.chunk_start_offset:ci.chunk_start_offset + ci.chunk_length]),
            skip_magic=True, emit_chunks=True).records)
        assert isinstance(rec, Chunk)
        msgs = [(topic[m.channel_id], m.log_time, m.data) for m in breakup_chunk(rec)
                if isinstance(m, Message)]
        out.append((ci.chunk_start_offset, ci.chunk_start_offset + ci.chunk_length, msgs))
    return out
