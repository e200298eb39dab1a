"""rosbag2 SQLite3 bags (``.db3``, the default storage before Jazzy) read through ``rosbags``.

:class:`Db3Storage` is the :class:`~singularity_monitor.data.bag.batch.BagStorage` of a
``.db3`` bag: a bag directory (its metadata.yaml, already checked by the reader, and every
compression mode rosbags handles) through ``rosbags.rosbag2.Reader``, a lone ``.db3`` file
through rosbags' storage reader. Messages come per file in timestamp order (what rosbag2
writes), in batches like the MCAP path, so replay, validate and play read a ``.db3`` bag the
way they read an MCAP one. The counts the reader promises are ``COUNT(*)`` of the messages
table (the data, not metadata.yaml). A database error while reading (a damaged file) ends the
reading like a truncation: ``report.truncated`` and ``report.error``.
"""
from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from mcap.records import Schema

from singularity_monitor.data.bag.batch import MessageBatch, ReadReport
from singularity_monitor.data.bag.common import BagError

if TYPE_CHECKING:  # rosbags loads only when a .db3 bag is read
    from rosbags.interfaces import Connection

__all__ = ["Db3Storage"]

BATCH = 4096


class Db3Storage:
    """The ``.db3`` files of a bag, read with rosbags (module doc)."""

    counts_from = "SQLite3 messages table"

    def __init__(self, path: Path, files: list[Path]):
        self.path = Path(path)
        self.files = files
        try:
            self._open()
        except BagError:
            raise
        except Exception as exc:  # noqa: BLE001 - rosbags' ReaderError, apsw errors, ...
            raise BagError(f"{self.path}: cannot open the SQLite3 bag: "
                           f"{type(exc).__name__}: {exc}".splitlines()[0]) from None

    def _open(self) -> None:
        reader: Any
        if self.path.is_dir():
            from rosbags.rosbag2 import Reader

            reader = Reader(self.path)
        else:
            from rosbags.rosbag2.storage_sqlite3 import Sqlite3Reader

            reader = Sqlite3Reader(self.path)
        self._reader = reader
        self._reader.open()
        self._connections = list(self._reader.connections)
        self._schemas: dict[str, Schema | None] = {}
        self._counts: dict[str, int] | None = None

    def channel_metadata(self) -> dict[str, dict]:
        """MCAP channel metadata: none in a SQLite3 bag."""
        return {}

    def _schema(self, conn: Connection) -> Schema | None:
        """The connection's ros2msg definition as an MCAP Schema (the bag's own, else the
        installed .msg files'; None when neither is there)."""
        if conn.msgtype not in self._schemas:
            text = conn.msgdef.data if getattr(conn.msgdef, "data", "") and \
                conn.msgdef.format.name == "MSG" else None
            if text is None:
                try:
                    from singularity_monitor.data.bag.msgdef import message_definition

                    text = message_definition(conn.msgtype)
                except BagError:
                    text = None
            self._schemas[conn.msgtype] = None if text is None else Schema(
                id=len(self._schemas) + 1, name=conn.msgtype, encoding="ros2msg",
                data=text.encode())
        return self._schemas[conn.msgtype]

    def topics(self) -> dict[str, str]:
        return {c.topic: c.msgtype for c in self._connections}

    def expected_counts(self) -> dict[str, int] | None:
        """Messages per topic: ``COUNT(*)`` of each file's messages table, per topic. (A bag
        directory's rosbags Reader takes its connections' counts from metadata.yaml, an
        unchecked claim; the per-file storages it opened count the rows.)"""
        if self._counts is None:
            top = getattr(self._reader, "storage", self._reader)  # a Reader wraps its storage
            storages = getattr(top, "storages", None)  # a directory's: one per file
            out: dict[str, int] = {}
            for st in (storages if storages is not None else [top]):
                for c in st.connections:
                    out[c.topic] = out.get(c.topic, 0) + int(c.msgcount)
            self._counts = out
        return self._counts

    def batches(self, wanted: set | None, report: ReadReport) -> Iterator[MessageBatch]:
        conns = [c for c in self._connections if wanted is None or c.topic in wanted]
        report.bytes_total = sum(f.stat().st_size for f in self.files)
        if not conns:
            report.bytes_read_ok = report.bytes_total
            return
        entries: list = []
        topic_index: dict[str, int] = {}
        for c in conns:
            if c.topic not in topic_index:
                topic_index[c.topic] = len(entries)
                entries.append((c.topic, self._schema(c), 0))
        datas: list[bytes] = []
        logs: list[int] = []
        tops: list[int] = []

        def batch() -> MessageBatch:
            length = np.array([len(d) for d in datas], dtype=np.int64)
            offset = np.zeros(len(datas), dtype=np.int64)
            np.cumsum(length[:-1], out=offset[1:])
            buf = np.frombuffer(b"".join(datas), dtype=np.uint8)
            out = MessageBatch(buf, offset, length, np.array(logs, dtype=np.int64),
                               np.array(tops, dtype=np.int64), entries)
            datas.clear()
            logs.clear()
            tops.clear()
            return out.sorted()

        try:
            for conn, timestamp, data in self._reader.messages(connections=conns):
                datas.append(bytes(data))
                logs.append(int(timestamp))
                tops.append(topic_index[conn.topic])
                if len(datas) >= BATCH:
                    yield batch()
        except Exception as exc:  # noqa: BLE001 - a damaged database: what was read stays
            report.truncated = True
            report.error = (f"the SQLite3 database cannot be read further: "
                            f"{type(exc).__name__}: {exc}".splitlines()[0])
        if datas:
            yield batch()
        if not report.truncated:
            report.bytes_read_ok = report.bytes_total
