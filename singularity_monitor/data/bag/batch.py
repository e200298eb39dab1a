"""What every bag storage yields and reports: :class:`MessageBatch` (messages as byte ranges of
one buffer, in log-time order), :class:`ReadReport` (what an iteration saw), and the
:class:`BagStorage` protocol that the MCAP (:mod:`.mcap_storage`) and SQLite3 (:mod:`.sqlite`)
storages implement behind :class:`~singularity_monitor.data.bag.reader.BagReader`.
"""
from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np

if TYPE_CHECKING:
    from mcap.records import Schema

__all__ = ["BagStorage", "MessageBatch", "ReadReport", "emit_batch"]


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

    def channel_metadata(self) -> dict[str, dict]: ...

    def batches(self, wanted: set | None, report: ReadReport, /) -> Iterator[MessageBatch]:
        ...

    def expected_counts(self) -> dict[str, int] | None: ...



class MessageBatch:
    """Messages in log-time order (see :meth:`BagReader.batches`): message ``i`` is on topic
    ``entries[topic[i]]`` (topic name, schema, file index), logged at ``log_time[i]``, its CDR
    bytes are ``buf[offset[i]:offset[i] + length[i]]``."""

    __slots__ = ("buf", "offset", "length", "log_time", "topic", "entries")

    def __init__(self, buf: np.ndarray, offset: np.ndarray, length: np.ndarray,
                 log_time: np.ndarray, topic: np.ndarray,
                 entries: list[tuple[str, Schema | None, int]]) -> None:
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
        from singularity_monitor.data.bag import scan as record_scan  # numba: readers only

        out = np.empty(int(self.length.sum()), dtype=np.uint8)
        offset = record_scan.gather(self.buf, self.offset, self.length, out)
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


def emit_batch(report: ReadReport, batch: MessageBatch) -> MessageBatch:
    """Count ``batch`` into ``report`` (messages, per topic) and pass it on."""
    report.messages += len(batch)
    counts = np.bincount(batch.topic, minlength=len(batch.entries))
    for t in np.flatnonzero(counts).tolist():
        topic = batch.entries[t][0]
        report.counts[topic] = report.counts.get(topic, 0) + int(counts[t])
    return batch
