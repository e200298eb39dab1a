"""BagWriter: rosbag2-compatible MCAP bag directories, chunked, compressed and crash-safe.

What a failure of the file system leaves (details and tests: docs/reliability.md):

* **A full disk** (ENOSPC, EDQUOT, EFBIG, EIO on a write): the writer stops for good. The
  partial record is cut off, the reserve file is released, and the file is finished from what
  is on disk (:func:`~singularity_monitor.data.bag.finish.finish_file`: summary and footer
  rebuilt from the record headers), then metadata.yaml is written with the counts of what the
  file really holds. Every message of every chunk written before the failure stays readable,
  by this package, the ``mcap`` library and rosbags. :attr:`BagWriter.failure` says why; every
  later :meth:`BagWriter.write` raises :class:`BagError` with that reason (the recorder counts
  them as dropped).
* **The reserve**: a hidden preallocated file ``.<bag>_0.mcap.reserve`` (64 KiB, room for the
  open chunk's message index, and ~300 bytes per chunk written, grown as the bag grows) holds
  the space the summary, the last chunk's message index and metadata.yaml need; it is released
  just before they are written, and removed on close. If it cannot grow, the disk is as good
  as full: the writer stops then, while the reserve still fits everything.
* **fsync** (``fsync=``): ``"none"`` (what the OS does: a power cut may lose what it had not
  written yet), ``"chunk"`` (every chunk is fsync'd as it is written: a power cut loses at most
  the open chunk, like SIGKILL), ``"close"`` (default: the finished file, metadata.yaml and the
  directory are fsync'd on close, so a bag that was closed survives a power cut).
"""
from __future__ import annotations

import errno
import os
import shutil
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import IO, TYPE_CHECKING, cast

import yaml
from mcap.records import Channel, Metadata, Schema
from mcap.writer import CompressionType, IndexType, Writer

from singularity_monitor.data.bag.common import (
    DEFAULT_CHUNK_INTERVAL_S,
    DEFAULT_CHUNK_SIZE,
    BagError,
    topic_name,
)
from singularity_monitor.data.bag.msgdef import full_type, message_definition
from singularity_monitor.data.bag.qos import normalize_qos, qos_profiles_yaml
from singularity_monitor.data.bag.typehash import type_hash

if TYPE_CHECKING:  # finish loads only when a file is finished
    from singularity_monitor.data.bag.finish import DataScan

#: When a bag is fsync'd (module doc).
FSYNC_POLICIES = ("none", "chunk", "close")
#: Bytes kept in reserve for the summary and metadata.yaml, before the per-chunk part.
RESERVE_BASE = 64 * 1024
RESERVE_PER_CHUNK = 320
RESERVE_PER_TOPIC = 8 * 1024
#: Bytes of an MCAP message record besides its data (opcode, length, channel id, sequence, two
#: stamps) and of a message index entry: a chunk of messages of at least r bytes holds at most
#: chunk_size / r of them, and the reserve holds room for that many entries (r: the smallest
#: message written so far), so that a chunk whose index the full disk cut off gets it rewritten
#: (finish.py) and indexed readers see it.
MESSAGE_RECORD_MIN = 31
INDEX_ENTRY = 16


class _OSFile:
    """Unbuffered file for mcap.Writer: every record written goes straight to the kernel."""

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_TRUNC, 0o644)  # read: finish_file
        self.pos = 0

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        n = len(view)
        while view:
            w = os.write(self._fd, view)
            view = view[w:]
        self.pos += n
        return n

    def tell(self) -> int:  # mcap.Writer asks where each chunk and the summary start
        return self.pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

    @property
    def fd(self) -> int:
        return self._fd

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class _Topic:
    name: str
    msg_type: str
    channel_id: int
    qos: list[dict]
    count: int = 0
    type_hash: str = ""
    metadata: dict | None = None


class _Reserve:
    """A preallocated hidden file holding the space the end of the bag needs (module doc)."""

    def __init__(self, path: Path):
        self.path = path
        self.size = 0
        self.usable = True

    def ensure(self, size: int) -> bool:
        """Grow to ``size`` bytes; False when the file system refuses (full)."""
        if not self.usable or size <= self.size:
            return True
        try:
            fd = os.open(self.path, os.O_WRONLY | os.O_CREAT, 0o600)
            try:
                os.posix_fallocate(fd, 0, size)
            finally:
                os.close(fd)
        except OSError as exc:
            if exc.errno in (errno.EOPNOTSUPP, errno.EINVAL, errno.ENOSYS):
                self.usable = False  # a file system without fallocate: no reserve
                return True
            return False
        self.size = size
        return True

    def release(self) -> None:
        try:
            os.unlink(self.path)
        except FileNotFoundError:
            pass
        self.size = 0


class BagWriter:
    """Writes one rosbag2 (Jazzy) MCAP bag directory; ``write`` is thread-safe.

    Topic names are stored fully qualified (a missing leading ``/`` is added), types as
    ``pkg/msg/Type``. ``chunk_size`` (bytes) and ``chunk_interval_s`` bound what a crash can
    lose (see module doc).
    """

    def __init__(self, directory: str | os.PathLike[str], compression: str | None = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 chunk_interval_s: float = DEFAULT_CHUNK_INTERVAL_S,
                 overwrite: bool = False, fsync: str = "close", reserve: bool = True) -> None:
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE, None: CompressionType.NONE}
        if compression not in comp:
            raise BagError(f"unknown compression {compression!r} (zstd, lz4 or none)")
        if chunk_size <= 0 or chunk_interval_s <= 0:
            raise BagError("chunk_size and chunk_interval_s must be positive")
        if fsync not in FSYNC_POLICIES:
            raise BagError(f"unknown fsync policy {fsync!r} ({', '.join(FSYNC_POLICIES)})")
        self.fsync = fsync
        self.directory = Path(directory)
        if self.directory.exists() or self.directory.is_symlink():
            if not overwrite:
                raise BagError(f"{self.directory}: already exists (pass overwrite=True to replace)")
            if self.directory.is_dir() and not self.directory.is_symlink():
                shutil.rmtree(self.directory)
            else:
                self.directory.unlink()
        self.directory.mkdir(parents=True)
        name = self.directory.resolve().name
        self.file_name = f"{name}_0.mcap"
        self.path = self.directory / self.file_name
        self._lock = threading.Lock()
        self.failure: str | None = None     # why writing stopped early, one line
        self.dropped = 0                       # write() calls refused after a failure
        self._chunks = 0
        self._chunk_size = chunk_size
        self._smallest = 0  # bytes of the smallest message record written (0: none yet)
        self._reserve = _Reserve(self.directory / f".{self.file_name}.reserve")
        if reserve and not self._reserve.ensure(self._reserve_needed()):
            self._reserve.release()
            try:
                self.directory.rmdir()
            except OSError:
                pass
            raise BagError(f"{self.directory}: no space for the bag's reserve "
                           f"({self._reserve_needed()} bytes): the file system is full")
        self._file = _OSFile(self.path)
        self._writer = Writer(
            cast(IO[bytes], self._file),  # _OSFile has the write() and tell() mcap uses
            chunk_size=chunk_size, compression=comp[compression],
            index_types=IndexType.ALL, use_chunking=True,
        )
        self._library = "singularity_monitor bag.py (mcap-python)"
        try:
            self._writer.start(profile="ros2", library=self._library)
        except OSError as exc:
            self._file.close()
            self._reserve.release()
            raise BagError(f"{self.path}: cannot write: {exc.strerror or exc}") from None
        self._chunk_interval_ns = int(chunk_interval_s * 1e9)
        self._open_since: int | None = None   # monotonic ns of the open chunk's first message
        self._open_first_log: int | None = None
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start: int | None = None
        self._end: int | None = None
        self._closed = False

    # -- API ---------------------------------------------------------------------------------
    def add_topic(self, name: str, msg_type: str, qos: dict | list[dict] | None = None,
                  type_description_hash: str | None = None) -> None:
        """Declare a topic before writing to it. ``qos``: one description dict (see
        :func:`normalize_qos`), a list of them (one per publisher), or None (rosbag2 default).
        ``type_description_hash``: the RIHS01 hash the publishers offer; None: the installed
        type description's (:func:`~singularity_monitor.data.bag.typehash.type_hash`)."""
        name = topic_name(name)
        full = full_type(msg_type)
        profiles = [normalize_qos(q) for q in qos] if isinstance(qos, (list, tuple)) \
            else [normalize_qos(qos)]
        with self._lock:
            self._check_open()
            if name in self._topics:
                if self._topics[name].msg_type != full:
                    raise BagError(
                        f"topic {name} already added as {self._topics[name].msg_type}, not {full}")
                return
            schema_id = self._schemas.get(full)
            if schema_id is None:
                schema_id = self._writer.register_schema(
                    name=full, encoding="ros2msg", data=message_definition(full).encode())
                self._schemas[full] = schema_id
            thash = type_hash(full) if type_description_hash is None \
                else str(type_description_hash)
            meta = {"offered_qos_profiles": qos_profiles_yaml(profiles), "topic_type_hash": thash}
            try:
                cid = self._writer.register_channel(topic=name, message_encoding="cdr",
                                                    schema_id=schema_id, metadata=meta)
            except OSError as exc:
                self._fail_locked(exc, "adding a topic to")
            self._topics[name] = _Topic(name, full, cid, profiles, type_hash=thash,
                                        metadata=meta)

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one serialised (CDR) message; the topic must have been added."""
        name = topic if topic in self._topics else topic_name(topic)
        log_time_ns = int(log_time_ns)
        pub = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        with self._lock:
            if self.failure is not None:
                self.dropped += 1
                raise BagError(self.failure)
            self._check_open()
            t = self._topics.get(name)
            if t is None:
                raise BagError(f"topic {name} was not added to the bag")
            before = self._file.pos
            try:
                self._writer.add_message(channel_id=t.channel_id, log_time=log_time_ns,
                                         data=bytes(data), publish_time=pub, sequence=t.count)
            except OSError as exc:
                self._fail_locked(exc, "writing")
            t.count += 1
            size = MESSAGE_RECORD_MIN + len(data)
            if not self._smallest or size < self._smallest:
                self._smallest = size
            self._start = log_time_ns if self._start is None else min(self._start, log_time_ns)
            self._end = log_time_ns if self._end is None else max(self._end, log_time_ns)
            if self._file.pos != before:          # the size limit closed a chunk
                self._open_since = self._open_first_log = None
                self._chunk_written_locked()
            elif self._open_since is None:
                self._open_since = time.monotonic_ns()
                self._open_first_log = log_time_ns
            elif (log_time_ns - (self._open_first_log or 0) >= self._chunk_interval_ns
                  or time.monotonic_ns() - self._open_since >= self._chunk_interval_ns):
                self._flush_locked()

    def poll(self) -> None:
        """Close the open chunk if its oldest message is older than ``chunk_interval_s``.
        Call it from a timer when messages may stop arriving (the recorder does). BagError
        when that write fails (the bag is then finished; see :attr:`failure`)."""
        with self._lock:
            if (not self._closed and self._open_since is not None
                    and time.monotonic_ns() - self._open_since >= self._chunk_interval_ns):
                self._flush_locked()

    def flush(self) -> None:
        """Close the open chunk now and hand it to the OS (crash-safe from here on)."""
        with self._lock:
            if not self._closed:
                self._flush_locked()

    @property
    def counts(self) -> dict[str, int]:
        """Messages written so far per topic."""
        with self._lock:
            return {n: t.count for n, t in self._topics.items()}

    @property
    def message_count(self) -> int:
        with self._lock:
            return sum(t.count for t in self._topics.values())

    @property
    def topics(self) -> dict[str, str]:
        return {n: t.msg_type for n, t in self._topics.items()}

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Finish the MCAP summary and write metadata.yaml. Idempotent. After a write failure
        the bag is already finished (:attr:`failure`): close() only releases what is left."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            self._reserve.release()  # its space is for what follows
            try:
                self._writer.flush()
                info = self._metadata()
                self._writer.add_metadata("rosbag2", {
                    "serialized_metadata": yaml.safe_dump(info, sort_keys=False).rstrip("\n")})
                self._writer.finish()
                if self.fsync != "none":
                    self._file.fsync()
            except OSError as exc:
                self._closed = False
                self._fail_locked(exc, "finishing", raise_=False)
                return
            finally:
                self._file.close()
            try:
                self._write_metadata_yaml(info)
            except OSError as exc:
                self.failure = (f"{self.directory}/metadata.yaml not written: "
                                f"{_why(exc)}; the .mcap file is complete")

    @property
    def failed(self) -> bool:
        """Writing stopped early (:attr:`failure` says why)."""
        return self.failure is not None

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __del__(self) -> None:  # a writer dropped without close() still releases its descriptor
        f = getattr(self, "_file", None)
        if f is not None and not getattr(self, "_closed", True):
            f.close()
            self._reserve.release()

    # -- internals ---------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.path}: writer is closed")

    def _flush_locked(self) -> None:
        before = self._file.pos
        try:
            self._writer.flush()
        except OSError as exc:
            self._fail_locked(exc, "writing a chunk to")
        self._open_since = self._open_first_log = None
        if self._file.pos != before:
            self._chunk_written_locked()

    def _reserve_needed(self) -> int:
        index = INDEX_ENTRY * (self._chunk_size // self._smallest + 1) if self._smallest else 0
        return RESERVE_BASE + index \
            + RESERVE_PER_TOPIC * len(getattr(self, "_topics", {})) \
            + RESERVE_PER_CHUNK * self._chunks

    def _chunk_written_locked(self) -> None:
        """After a chunk reached the OS: fsync (policy "chunk") and grow the reserve."""
        self._chunks += 1
        try:
            if self.fsync == "chunk":
                self._file.fsync()
        except OSError as exc:
            self._fail_locked(exc, "fsyncing")
        needed = self._reserve_needed()
        if self._reserve.size and needed > self._reserve.size \
                and not self._reserve.ensure(needed * 2):
            self._fail_locked(OSError(errno.ENOSPC, os.strerror(errno.ENOSPC)),
                              "growing the reserve next to")

    def _fail_locked(self, exc: OSError, doing: str, raise_: bool = True) -> None:
        """Stop for good after a failed write: cut the partial record, finish the file from
        what is on disk, write metadata.yaml if it fits; then raise BagError (module doc)."""
        from singularity_monitor.data.bag.finish import finish_file

        held = sum(t.count for t in self._topics.values())
        self._closed = True
        self._reserve.release()
        end = self._file.pos          # every complete write() ended on a record boundary
        written = None
        note = ""
        if self._file.fd >= 0:
            # what close() adds: info for a lone .mcap
            def rosbag2_record(scan: DataScan) -> Metadata:
                return Metadata(name="rosbag2", metadata={"serialized_metadata": yaml.safe_dump(
                    self._metadata(self._counts_from(scan), scan),
                    sort_keys=False).rstrip("\n")})

            info = None
            try:
                scan = finish_file(self._file.fd, end, self._schema_records(),
                                   self._channel_records(), rosbag2_record)
                written = self._counts_from(scan)
                info = self._metadata(written, scan)
            except Exception as exc2:  # noqa: BLE001 - no room (OSError), or worse: data as is
                why2 = _why(exc2) if isinstance(exc2, OSError) else type(exc2).__name__
                note = f"; no room for the summary either ({why2}): the file is readable up " \
                       "to its last complete chunk"
                try:
                    from singularity_monitor.data.bag.finish import scan_data

                    scan = scan_data(self._file.fd, end)
                    written = self._counts_from(scan)
                    info = self._metadata(written, scan)
                except Exception:  # noqa: BLE001
                    info = None
            if self.fsync != "none":
                try:
                    self._file.fsync()
                except OSError as exc4:
                    note += f"; fsync failed ({_why(exc4)})"
            self._file.close()
            if info is not None:
                try:
                    self._write_metadata_yaml(info)
                except OSError as exc3:
                    note += f"; metadata.yaml not written ({_why(exc3)})"
        kept = sum(written.values()) if written is not None else 0
        self.failure = (f"{_why(exc)} while {doing} {self.path}: recording stopped with {kept} of "
                        f"{held} messages in the bag{note}")
        for name, t in self._topics.items():
            if written is not None:
                t.count = written.get(name, 0)
        if raise_:
            raise BagError(self.failure) from None

    def _schema_records(self) -> list:
        return [Schema(id=sid, name=name, encoding="ros2msg",
                       data=message_definition(name).encode())
                for name, sid in self._schemas.items()]

    def _channel_records(self) -> list:
        return [Channel(id=t.channel_id, topic=t.name, message_encoding="cdr",
                        schema_id=self._schemas[t.msg_type], metadata=dict(t.metadata or {}))
                for t in self._topics.values()]

    def _counts_from(self, scan: DataScan) -> dict[str, int]:
        by_id = {t.channel_id: t.name for t in self._topics.values()}
        return {by_id[c]: n for c, n in scan.counts.items() if c in by_id}

    def _write_metadata_yaml(self, info: dict) -> None:
        write_metadata_yaml(self.directory, info, self.fsync != "none")

    def _metadata(self, counts: dict | None = None, scan: DataScan | None = None) -> dict:
        """metadata.yaml's rosbag2_bagfile_information; ``counts``/``scan``: what a finished
        file really holds after a failure (else what was written)."""
        counts = counts if counts is not None else {n: t.count for n, t in self._topics.items()}
        if scan is not None:
            start, duration = scan.start_and_duration
        else:
            start = self._start or 0
            duration = (self._end - self._start) \
                if self._start is not None and self._end is not None else 0
        topics = [BagTopic(t.name, t.msg_type, t.qos, t.type_hash) for t in self._topics.values()]
        return bagfile_information(self.file_name, topics, counts, start, duration)


@dataclass(frozen=True)
class BagTopic:
    """One topic as metadata.yaml lists it."""
    name: str
    msg_type: str
    qos: list[dict]
    type_hash: str = ""


def bagfile_information(file_name: str, topics: list[BagTopic], counts: dict[str, int],
                        start: int, duration: int) -> dict:
    """metadata.yaml's ``rosbag2_bagfile_information`` (version 9) for one MCAP file."""
    total = sum(counts.get(t.name, 0) for t in topics)
    return {
        "version": 9,
        "storage_identifier": "mcap",
        "duration": {"nanoseconds": duration},
        "starting_time": {"nanoseconds_since_epoch": start},
        "message_count": total,
        "topics_with_message_count": [
            {
                "topic_metadata": {
                    "name": t.name,
                    "type": t.msg_type,
                    "serialization_format": "cdr",
                    "offered_qos_profiles": t.qos,
                    "type_description_hash": t.type_hash,
                },
                "message_count": counts.get(t.name, 0),
            }
            for t in topics
        ],
        "compression_format": "",
        "compression_mode": "",
        "relative_file_paths": [file_name],
        "files": [{
            "path": file_name,
            "starting_time": {"nanoseconds_since_epoch": start},
            "duration": {"nanoseconds": duration},
            "message_count": total,
        }],
        "custom_data": {},
        "ros_distro": "jazzy",
    }


def write_metadata_yaml(directory: Path, info: dict, fsync: bool) -> None:
    """metadata.yaml written through a temporary file and a rename (never half a file)."""
    text = yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False,
                          default_flow_style=False)
    tmp = directory / "metadata.yaml.tmp"
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        try:
            data = memoryview(text.encode("utf-8"))
            while data:
                data = data[os.write(fd, data):]
            if fsync:
                os.fsync(fd)
        finally:
            os.close(fd)
        tmp.replace(directory / "metadata.yaml")
    except OSError:
        tmp.unlink(missing_ok=True)
        raise
    if fsync:
        dfd = os.open(directory, os.O_RDONLY)
        try:
            os.fsync(dfd)
        finally:
            os.close(dfd)


def _why(exc: OSError) -> str:
    """'No space left on device (ENOSPC)'."""
    name = errno.errorcode.get(exc.errno or 0, "")
    text = exc.strerror or str(exc) or type(exc).__name__
    return f"{text} ({name})" if name else text
