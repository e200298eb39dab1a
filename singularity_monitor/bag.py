"""rosbag2-compatible MCAP bags without rclpy.

The files written here are what ``ros2 bag record -s mcap`` (Jazzy) writes: a bag directory
holding ``<dirname>_0.mcap`` (profile ``ros2``, schema encoding ``ros2msg`` with the full
message definition text rosbag2 builds, message encoding ``cdr``, channel metadata
``offered_qos_profiles``) and a ``metadata.yaml`` (``rosbag2_bagfile_information`` version 9).
``ros2 bag info/play``, Foxglove and ``rosbags`` open them.

Crash safety: messages are gathered in MCAP chunks; a chunk is compressed and handed to the
operating system (one ``os.write`` per record, no user-space buffering) as soon as it holds
``chunk_size`` bytes or its oldest message is ``chunk_interval_s`` old, whichever comes first.
A writer killed with SIGKILL therefore loses at most the open chunk: by default at most ~1 s
of data (a 1 kHz ``JointState`` stream fills ~0.35 MB/s, below the 768 KiB size limit, so the
time limit decides). :class:`BagReader` reads such a file up to its last complete chunk.

This module must not import rclpy: offline tools (analysis, benchmarks, tests) use it without
a ROS graph. CDR bytes come either from ``rclpy.serialization.serialize_message`` (live nodes)
or from :func:`encode` (mcap_ros2's pure-Python CDR encoder, driven by the same definitions).
"""
from __future__ import annotations

import io
import os
import re
import shutil
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator, Optional

import numpy as np
import yaml
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import breakup_chunk, get_chunk_data_stream
from mcap.writer import CompressionType, IndexType, Writer

__all__ = [
    "BagError",
    "BagReader",
    "MessageBatch",
    "BagWriter",
    "ReadReport",
    "DEFAULT_CHUNK_SIZE",
    "DEFAULT_CHUNK_INTERVAL_S",
    "encode",
    "message_definition",
    "normalize_qos",
    "qos_profiles_yaml",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
DELIMITER = "=" * 80 + "\n"
DEFAULT_CHUNK_SIZE = 768 * 1024          # bytes of uncompressed records (rosbag2/libmcap default)
DEFAULT_CHUNK_INTERVAL_S = 1.0           # a chunk is closed when its oldest message is this old
DURATION_INFINITE_NS = 2**63 - 1         # RMW_DURATION_INFINITE = {9223372036 s, 854775807 ns}


class BagError(Exception):
    """A bag cannot be written or read; the message is one line meant for the user."""


# --------------------------------------------------------------------------------------------
# Message definitions (rosbag2_cpp LocalMessageDefinitionSource, .msg flavour)
# --------------------------------------------------------------------------------------------

# Same expressions as rosbag2: a field type at the start of a line, optional array suffix.
_MSG_FIELD_TYPE_RE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_PRIMITIVES = frozenset({
    "bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16",
    "int32", "uint32", "int64", "uint64", "string",
})
_ROS_NAME = r"[a-zA-Z][a-zA-Z0-9_]*"
_TYPE_RE = re.compile(rf"^({_ROS_NAME})/(?:({_ROS_NAME})/)?({_ROS_NAME})$")
_MAX_DEPTH = 50


def _split_type(msg_type: str) -> tuple[str, str, str]:
    m = _TYPE_RE.match(msg_type)
    if not m:
        raise BagError(f"invalid message type {msg_type!r} (expected pkg/msg/Type)")
    return m.group(1), m.group(2) or "msg", m.group(3)


def _full_type(msg_type: str) -> str:
    pkg, ns, name = _split_type(msg_type)
    return f"{pkg}/{ns}/{name}"


def _share_prefixes() -> list[Path]:
    prefixes = [p for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    prefixes.append(sys.prefix)
    return [Path(p) / "share" for p in prefixes]


def _load_msg(msg_type: str) -> tuple[str, str]:
    """(text, package) of share/<pkg>/<ns>/<Type>.msg, first hit on the prefix path."""
    pkg, ns, name = _split_type(msg_type)
    tried = []
    for share in _share_prefixes():
        path = share / pkg / ns / f"{name}.msg"
        tried.append(str(path.parent))
        if path.is_file():
            # rosbag2 reads the bytes as they are (ifstream, no newline translation).
            return path.read_bytes().decode("utf-8"), pkg
    raise BagError(
        f"no message definition for {msg_type}: {name}.msg not found in "
        f"{', '.join(tried)} (is AMENT_PREFIX_PATH set?)"
    )


def _msg_dependencies(text: str, package: str) -> list[str]:
    deps = set()
    for m in _MSG_FIELD_TYPE_RE.finditer(text):
        typ = m.group(1)
        if typ in _PRIMITIVES:
            continue
        deps.add(typ if "/" in typ else f"{package}/{typ}")
    return sorted(deps)  # rosbag2 keeps them in a std::set<std::string>


def message_definition(msg_type: str) -> str:
    """Full ``ros2msg`` definition of ``msg_type`` exactly as rosbag2 Jazzy stores it.

    The root .msg text, then every dependency once, depth first, each dependency list in
    sorted order, each preceded by ``"\\n" + "=" * 80 + "\\n" + "MSG: pkg/Type\\n"``.
    """
    _split_type(msg_type)
    seen: set[str] = set()
    cache: dict[str, tuple[str, list[str]]] = {}

    def spec(t: str) -> tuple[str, list[str]]:
        if t not in cache:
            text, pkg = _load_msg(t)
            cache[t] = (text, _msg_dependencies(text, pkg))
        return cache[t]

    def append(t: str, depth: int) -> str:
        if depth <= 0:
            raise BagError(f"max recursion depth reached resolving definition of {msg_type}")
        text, deps = spec(t)
        out = text
        for dep in deps:
            if dep not in seen:
                seen.add(dep)
                out += "\n" + DELIMITER + f"MSG: {dep}\n" + append(dep, depth - 1)
        return out

    return append(msg_type, _MAX_DEPTH)


# --------------------------------------------------------------------------------------------
# QoS description -> rosbag2 YAML
# --------------------------------------------------------------------------------------------

_HISTORY = {0: "system_default", 1: "keep_last", 2: "keep_all", 3: "unknown"}
_RELIABILITY = {0: "system_default", 1: "reliable", 2: "best_effort", 3: "unknown",
                4: "best_available"}
_DURABILITY = {0: "system_default", 1: "transient_local", 2: "volatile", 3: "unknown",
               4: "best_available"}
_LIVELINESS = {0: "system_default", 1: "automatic", 3: "manual_by_topic", 4: "unknown",
               5: "best_available"}


def _policy(value: Any, table: dict[int, str], default: str, what: str) -> str:
    if value is None:
        return default
    if hasattr(value, "value") and not isinstance(value, (str, int)):  # an enum (rclpy)
        value = value.value
    if isinstance(value, bool):
        raise BagError(f"invalid QoS {what}: {value!r}")
    if isinstance(value, int):
        if value not in table:
            raise BagError(f"invalid QoS {what}: {value!r}")
        return table[value]
    s = str(value).strip().lower().replace("-", "_").replace(" ", "_")
    s = s.rsplit(".", 1)[-1]
    if s not in table.values():
        raise BagError(f"invalid QoS {what}: {value!r} (one of {sorted(set(table.values()))})")
    return s


def _duration(value: Any, what: str) -> dict[str, int]:
    if value is None:
        ns = DURATION_INFINITE_NS
    elif isinstance(value, dict):
        return {"sec": int(value.get("sec", 0)), "nsec": int(value.get("nsec", 0))}
    elif hasattr(value, "nanoseconds"):  # rclpy Duration, without importing rclpy
        ns = int(value.nanoseconds)
    elif isinstance(value, (int, float)) and not isinstance(value, bool):
        ns = int(value)
    else:
        raise BagError(f"invalid QoS {what}: {value!r} (nanoseconds, {{sec, nsec}} or None)")
    ns = min(max(ns, 0), DURATION_INFINITE_NS)
    sec, nsec = divmod(ns, 1_000_000_000)
    return {"sec": sec, "nsec": nsec}


def normalize_qos(qos: Optional[dict] = None) -> dict:
    """One offered QoS profile, as rosbag2 Jazzy stores it, from a simple description.

    ``qos`` keys (all optional): history ('keep_last'|'keep_all'), depth (int, default 10),
    reliability ('reliable'|'best_effort'), durability ('volatile'|'transient_local'),
    deadline / lifespan / liveliness_lease_duration (nanoseconds, {sec, nsec}, or None for
    infinite), liveliness ('automatic'|'manual_by_topic'), avoid_ros_namespace_conventions.
    Policy values may also be the integers or enums rclpy uses.
    """
    q = dict(qos or {})
    unknown = set(q) - {
        "history", "depth", "reliability", "durability", "deadline", "lifespan",
        "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions",
    }
    if unknown:
        raise BagError(f"unknown QoS keys: {', '.join(sorted(unknown))}")
    return {
        "history": _policy(q.get("history"), _HISTORY, "keep_last", "history"),
        "depth": int(q.get("depth", 10)),
        "reliability": _policy(q.get("reliability"), _RELIABILITY, "reliable", "reliability"),
        "durability": _policy(q.get("durability"), _DURABILITY, "volatile", "durability"),
        "deadline": _duration(q.get("deadline"), "deadline"),
        "lifespan": _duration(q.get("lifespan"), "lifespan"),
        "liveliness": _policy(q.get("liveliness"), _LIVELINESS, "automatic", "liveliness"),
        "liveliness_lease_duration": _duration(
            q.get("liveliness_lease_duration"), "liveliness_lease_duration"),
        "avoid_ros_namespace_conventions": bool(q.get("avoid_ros_namespace_conventions", False)),
    }


def qos_profiles_yaml(profiles: list[dict]) -> str:
    """The ``offered_qos_profiles`` channel-metadata string (a YAML list, no trailing newline)."""
    if not profiles:
        return ""
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).rstrip("\n")


# --------------------------------------------------------------------------------------------
# CDR encoding without rclpy
# --------------------------------------------------------------------------------------------

_ENCODERS: dict[str, Any] = {}
_ENCODER_LOCK = threading.Lock()


def encode(msg_type: str, msg: Any) -> bytes:
    """CDR bytes (with the 4-byte encapsulation header) of ``msg`` as ``msg_type``.

    ``msg`` is a dict (nested dicts for sub-messages, lists/tuples/arrays for sequences) or any
    object with the field attributes. Uses mcap_ros2's encoder on :func:`message_definition`,
    so the bytes equal ``rclpy.serialization.serialize_message`` of the same message.
    """
    full = _full_type(msg_type)
    enc = _ENCODERS.get(full)
    if enc is None:
        from mcap_ros2._dynamic import serialize_dynamic  # the writer's own encoder factory

        with _ENCODER_LOCK:
            enc = _ENCODERS.get(full)
            if enc is None:
                enc = serialize_dynamic(full, message_definition(full))[full]
                _ENCODERS[full] = enc
    try:
        return enc(_plain(msg))
    except Exception as exc:  # noqa: BLE001 - one line for the caller
        raise BagError(f"cannot encode {full}: {type(exc).__name__}: {exc}") from exc


def _plain(value: Any, ftype: str = "") -> Any:
    """Generated ROS message objects (rclpy) -> dicts/lists/ints the encoder accepts."""
    fields = getattr(type(value), "get_fields_and_field_types", None)
    if fields is not None:
        return {name: _plain(getattr(value, name), t) for name, t in fields().items()}
    if isinstance(value, (bytes, bytearray)):
        if ftype in ("octet", "char", "byte") and len(value) == 1:
            return value[0]
        return list(value)
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if hasattr(value, "tolist"):                     # numpy arrays / scalars
        return value.tolist()
    if isinstance(value, (list, tuple)) or type(value).__name__ == "array":
        inner = ftype[ftype.find("<") + 1:ftype.rfind(">")].split(",")[0] if "<" in ftype \
            else ftype.split("[")[0]
        return [_plain(v, inner) for v in value]
    return value


# --------------------------------------------------------------------------------------------
# Writer
# --------------------------------------------------------------------------------------------

class _OSFile:
    """Unbuffered file for mcap.Writer: every record written goes straight to the kernel."""

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o644)
        self.pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        n = len(view)
        while view:
            w = os.write(self._fd, view)
            view = view[w:]
        self.pos += n
        return n

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass

    def fsync(self) -> None:
        os.fsync(self._fd)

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


def _topic_name(name: str) -> str:
    if not name:
        raise BagError("empty topic name")
    return name if name.startswith("/") else "/" + name


class BagWriter:
    """Writes one rosbag2 (Jazzy) MCAP bag directory; ``write`` is thread-safe.

    Topic names are stored fully qualified (a missing leading ``/`` is added), types as
    ``pkg/msg/Type``. ``chunk_size`` (bytes) and ``chunk_interval_s`` bound what a crash can
    lose (see module doc).
    """

    def __init__(self, directory, compression: str = "zstd",
                 chunk_size: int = DEFAULT_CHUNK_SIZE,
                 chunk_interval_s: float = DEFAULT_CHUNK_INTERVAL_S,
                 overwrite: bool = False):
        comp = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4,
                "none": CompressionType.NONE, "": CompressionType.NONE, None: CompressionType.NONE}
        if compression not in comp:
            raise BagError(f"unknown compression {compression!r} (zstd, lz4 or none)")
        if chunk_size <= 0 or chunk_interval_s <= 0:
            raise BagError("chunk_size and chunk_interval_s must be positive")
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
        self._file = _OSFile(self.path)
        self._writer = Writer(
            self._file, chunk_size=chunk_size, compression=comp[compression],
            index_types=IndexType.ALL, use_chunking=True,
        )
        self._writer.start(profile="ros2", library="singularity_monitor bag.py (mcap-python)")
        self._chunk_interval_ns = int(chunk_interval_s * 1e9)
        self._open_since: Optional[int] = None   # monotonic ns of the open chunk's first message
        self._open_first_log: Optional[int] = None
        self._topics: dict[str, _Topic] = {}
        self._schemas: dict[str, int] = {}
        self._start: Optional[int] = None
        self._end: Optional[int] = None
        self._closed = False

    # -- API ---------------------------------------------------------------------------------
    def add_topic(self, name: str, msg_type: str, qos: "dict | list[dict] | None" = None) -> None:
        """Declare a topic before writing to it. ``qos``: one description dict (see
        :func:`normalize_qos`), a list of them (one per publisher), or None (rosbag2 default)."""
        name = _topic_name(name)
        full = _full_type(msg_type)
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
            cid = self._writer.register_channel(
                topic=name, message_encoding="cdr", schema_id=schema_id,
                metadata={"offered_qos_profiles": qos_profiles_yaml(profiles)})
            self._topics[name] = _Topic(name, full, cid, profiles)

    def write(self, topic: str, data: bytes, log_time_ns: int,
              publish_time_ns: Optional[int] = None) -> None:
        """Append one serialised (CDR) message; the topic must have been added."""
        name = topic if topic in self._topics else _topic_name(topic)
        log_time_ns = int(log_time_ns)
        pub = log_time_ns if publish_time_ns is None else int(publish_time_ns)
        with self._lock:
            self._check_open()
            t = self._topics.get(name)
            if t is None:
                raise BagError(f"topic {name} was not added to the bag")
            before = self._file.pos
            self._writer.add_message(channel_id=t.channel_id, log_time=log_time_ns,
                                     data=bytes(data), publish_time=pub, sequence=t.count)
            t.count += 1
            self._start = log_time_ns if self._start is None else min(self._start, log_time_ns)
            self._end = log_time_ns if self._end is None else max(self._end, log_time_ns)
            if self._file.pos != before:          # the size limit closed a chunk
                self._open_since = self._open_first_log = None
            elif self._open_since is None:
                self._open_since = time.monotonic_ns()
                self._open_first_log = log_time_ns
            elif (log_time_ns - self._open_first_log >= self._chunk_interval_ns
                  or time.monotonic_ns() - self._open_since >= self._chunk_interval_ns):
                self._flush_locked()

    def poll(self) -> None:
        """Close the open chunk if its oldest message is older than ``chunk_interval_s``.
        Call it from a timer when messages may stop arriving (the recorder does)."""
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
        """Finish the MCAP summary and write metadata.yaml. Idempotent."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            try:
                self._writer.flush()
                info = self._metadata()
                self._writer.add_metadata("rosbag2", {
                    "serialized_metadata": yaml.safe_dump(info, sort_keys=False).rstrip("\n")})
                self._writer.finish()
            finally:
                self._file.close()
            text = yaml.safe_dump({"rosbag2_bagfile_information": info}, sort_keys=False,
                                  default_flow_style=False)
            tmp = self.directory / "metadata.yaml.tmp"
            tmp.write_text(text, encoding="utf-8")
            tmp.replace(self.directory / "metadata.yaml")

    def __enter__(self) -> "BagWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # a writer dropped without close() still releases its descriptor
        f = getattr(self, "_file", None)
        if f is not None and not getattr(self, "_closed", True):
            f.close()

    # -- internals ---------------------------------------------------------------------------
    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f"{self.path}: writer is closed")

    def _flush_locked(self) -> None:
        self._writer.flush()
        self._open_since = self._open_first_log = None

    def _metadata(self) -> dict:
        start = self._start or 0
        duration = (self._end - self._start) if self._start is not None else 0
        total = sum(t.count for t in self._topics.values())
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
                        "type_description_hash": "",
                    },
                    "message_count": t.count,
                }
                for t in self._topics.values()
            ],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.file_name],
            "files": [{
                "path": self.file_name,
                "starting_time": {"nanoseconds_since_epoch": start},
                "duration": {"nanoseconds": duration},
                "message_count": total,
            }],
            "custom_data": {},
            "ros_distro": "jazzy",
        }


# --------------------------------------------------------------------------------------------
# Reader
# --------------------------------------------------------------------------------------------

@dataclass
class ReadReport:
    """What the last completed ``messages()``/``decoded()`` iteration saw."""
    truncated: bool = False          # the file ended (or broke) before its footer
    bytes_total: int = 0             # size of the file(s)
    bytes_read_ok: int = 0           # bytes up to the end of the last complete record
    messages: int = 0                # messages yielded
    chunks: int = 0                  # complete chunks read
    counts: dict = field(default_factory=dict)   # messages yielded per topic
    error: Optional[str] = None      # one line: why reading stopped early, if it did


class _Scan:
    """Linear scan of one MCAP file, record by record, stopping cleanly at damage."""

    def __init__(self, path: Path, report: ReadReport):
        self.path = path
        self.report = report
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}

    def units(self) -> Iterator[tuple[bool, "_Unit"]]:
        """Yields (is_chunk, messages) per complete chunk (or loose message), in file order."""
        rep = self.report
        size = self.path.stat().st_size
        rep.bytes_total += size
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
                head = f.read(9)
                if len(head) < 9:
                    rep.truncated = True
                    rep.error = (f"file ends at byte {pos + len(head)} before the footer "
                                 f"(truncated)")
                    return
                opcode, length = struct.unpack("<BQ", head)
                if length > size - pos - 9:
                    rep.truncated = True
                    rep.error = (f"record at byte {pos} (opcode {opcode:#x}, {length} bytes) "
                                 f"is cut off by the end of the file (truncated)")
                    return
                body = f.read(length)
                try:
                    unit = self._record(opcode, body)
                except Exception as exc:  # noqa: BLE001 - any damage ends the scan cleanly
                    rep.truncated = True
                    rep.error = (f"record at byte {pos} (opcode {opcode:#x}) is corrupt: "
                                 f"{type(exc).__name__}: {exc}".splitlines()[0])
                    return
                pos += 9 + length
                rep.bytes_read_ok += 9 + length
                if opcode == Opcode.FOOTER:
                    tail = f.read(8)
                    if tail != MCAP_MAGIC:
                        rep.truncated = True
                        rep.error = "footer is not followed by the closing magic (truncated)"
                    else:
                        rep.bytes_read_ok += 8
                    return
                if unit is not None:
                    yield opcode == Opcode.CHUNK, unit

    def _record(self, opcode: int, body: bytes) -> Optional["_Unit"]:
        if opcode == Opcode.CHUNK:
            chunk = Chunk.read(ReadDataStream(io.BytesIO(body)))
            stream, size = get_chunk_data_stream(chunk, validate_crc=True)
            unit = _Unit.scan(stream.read(size) if size else b"")
            if unit is None:  # definitions or damage inside: mcap's record parser
                msgs = []
                for rec in breakup_chunk(chunk, validate_crc=True):
                    if isinstance(rec, Message):
                        msgs.append(rec)
                    else:
                        self._definition(rec)
                unit = _Unit.of(msgs)
            self.report.chunks += 1
            return unit
        if opcode == Opcode.MESSAGE:
            return _Unit.of([Message.read(ReadDataStream(io.BytesIO(body)), len(body))])
        if opcode == Opcode.SCHEMA:
            self._definition(Schema.read(ReadDataStream(io.BytesIO(body))))
        elif opcode == Opcode.CHANNEL:
            self._definition(Channel.read(ReadDataStream(io.BytesIO(body))))
        elif opcode == Opcode.FOOTER:
            Footer.read(ReadDataStream(io.BytesIO(body)))
        return None

    def _definition(self, rec) -> None:
        if isinstance(rec, Schema):
            self.schemas.setdefault(rec.id, rec)
        elif isinstance(rec, Channel):
            self.channels.setdefault(rec.id, rec)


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
    def scan(data: bytes) -> Optional["_Unit"]:
        """The messages of a chunk's uncompressed records in one compiled pass; None when the
        chunk holds schema/channel records or anything odd (the general path handles it)."""
        from singularity_monitor import mcapscan as K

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
    def of(msgs: list) -> "_Unit":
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

    def take(self, a: int, b: int) -> "MessageBatch":
        return MessageBatch(self.buf, self.offset[a:b], self.length[a:b], self.log_time[a:b],
                            self.topic[a:b], self.entries)

    def data(self, i: int) -> bytes:
        o = int(self.offset[i])
        return self.buf[o:o + int(self.length[i])].tobytes()

    def compact(self) -> "MessageBatch":
        """The same messages with a buffer holding only their bytes."""
        from singularity_monitor import mcapscan as K

        out = np.empty(int(self.length.sum()), dtype=np.uint8)
        offset = K.gather(self.buf, self.offset, self.length, out)
        return MessageBatch(out, offset, self.length, self.log_time, self.topic, self.entries)

    def then(self, other: "MessageBatch") -> "MessageBatch":
        """These messages, then ``other``'s, stably sorted by log time (the order a heap keyed
        by (log time, arrival) gives)."""
        a = self.compact()
        buf = np.concatenate([a.buf, other.buf])
        out = MessageBatch(buf, np.concatenate([a.offset, other.offset + a.buf.shape[0]]),
                           np.concatenate([a.length, other.length]),
                           np.concatenate([a.log_time, other.log_time]),
                           np.concatenate([a.topic, other.topic]), self.entries)
        return out.sorted()

    def sorted(self) -> "MessageBatch":
        lt = self.log_time
        if lt.shape[0] < 2 or bool(np.all(lt[1:] >= lt[:-1])):
            return self
        k = np.argsort(lt, kind="stable")
        return MessageBatch(self.buf, self.offset[k], self.length[k], lt[k], self.topic[k],
                            self.entries)


def _summary(path: Path):
    """The summary section of an intact file, else None (never raises)."""
    try:
        from mcap.reader import make_reader

        with open(path, "rb") as f:
            return make_reader(f).get_summary()
    except Exception:  # noqa: BLE001 - truncated/damaged: callers scan instead
        return None


def _summary_watermarks(path: Path) -> Optional[list[int]]:
    """For an intact file: per chunk in file order, the smallest message_start_time of that
    chunk and every later one (lets a linear scan emit in exact log-time order)."""
    try:
        summary = _summary(path)
        if summary is None or not summary.chunk_indexes:
            return None
        starts = [ci.message_start_time
                  for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)]
    except Exception:  # noqa: BLE001 - no usable summary: fall back to next-chunk order
        return None
    out, low = [0] * len(starts), None
    for i in range(len(starts) - 1, -1, -1):
        low = starts[i] if low is None else min(low, starts[i])
        out[i] = low
    return out


class BagReader:
    """Reads a rosbag2 MCAP bag (directory or single ``.mcap``) as a stream.

    Messages come in log-time order, chunk by chunk, never the whole file in memory. A
    truncated or damaged file is read up to its last complete chunk; ``report`` then says
    ``truncated=True`` and why. Opening raises :class:`BagError` for a missing path, a
    directory without ``.mcap`` files, a file that is not MCAP, or an empty (0-byte) file.
    """

    def __init__(self, path):
        self.path = Path(path)
        if not self.path.exists():
            raise BagError(f"{self.path}: no such bag (file or directory)")
        if self.path.is_dir():
            self.files = self._dir_files(self.path)
        else:
            self.files = [self.path]
        for f in self.files:
            size = f.stat().st_size
            if size == 0:
                raise BagError(f"{f}: empty bag (0 bytes)")
            with open(f, "rb") as fh:
                magic = fh.read(8)
            if not MCAP_MAGIC.startswith(magic):  # a shorter prefix is a truncated MCAP
                raise BagError(f"{f}: not an MCAP file")
        self.report = ReadReport()
        self._topics: Optional[dict[str, str]] = None

    @staticmethod
    def _dir_files(d: Path) -> list[Path]:
        meta = d / "metadata.yaml"
        files: list[Path] = []
        if meta.is_file():
            try:
                info = yaml.safe_load(meta.read_text())["rosbag2_bagfile_information"]
                files = [d / p for p in info.get("relative_file_paths", [])
                         if str(p).endswith(".mcap") and (d / p).is_file()]
            except Exception:  # noqa: BLE001 - a broken metadata.yaml: look at the files
                files = []
        if not files:
            files = sorted(d.glob("*.mcap"))
        if not files:
            raise BagError(f"{d}: bag directory contains no .mcap file")
        return files

    # -- API ---------------------------------------------------------------------------------
    def topics(self) -> dict[str, str]:
        """{topic name: message type} of every channel in the bag (readable part)."""
        if self._topics is None:
            out: dict[str, str] = {}
            for path in self.files:
                summary = _summary(path)
                if summary is not None:
                    for ch in summary.channels.values():
                        sch = summary.schemas.get(ch.schema_id)
                        out.setdefault(ch.topic, sch.name if sch else "")
                    continue
                scan = _Scan(path, ReadReport())
                for _ in scan.units():
                    pass
                for ch in scan.channels.values():
                    sch = scan.schemas.get(ch.schema_id)
                    out.setdefault(ch.topic, sch.name if sch else "")
            self._topics = out
        return dict(self._topics)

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
            except Exception as exc:  # noqa: BLE001
                raise BagError(f"{topic}: cannot decode {schema.name}: "
                               f"{type(exc).__name__}: {exc}".splitlines()[0]) from exc
            yield topic, schema.name, log_time, obj

    def __enter__(self) -> "BagReader":
        return self

    def __exit__(self, *exc) -> None:
        pass

    # -- internals ---------------------------------------------------------------------------
    def batches(self, topics=None) -> Iterator[MessageBatch]:
        """Like :meth:`messages`, a few thousand messages at a time (about one chunk per batch):
        the same messages in the same order, without a Python object per message."""
        wanted = None if topics is None else {_topic_name(t) for t in topics} | set(topics)
        report = ReadReport()
        self.report = report
        entries: list = []  # (topic, schema, file index) per topic index
        for fi, path in enumerate(self.files):
            scan = _Scan(path, report)
            marks = _summary_watermarks(path)
            index: dict[int, int] = {}  # channel id -> topic index (-1: not wanted)
            pool: Optional[MessageBatch] = None
            ci = -1
            for is_chunk, unit in scan.units():
                ci += is_chunk
                if not unit.count:
                    continue
                # Everything older than the earliest message still unread can go out now.
                low = marks[ci] if is_chunk and marks is not None and ci < len(marks) \
                    else int(unit.log_time.min())
                if pool is not None:
                    k = int(np.searchsorted(pool.log_time, low, side="right"))
                    if k:
                        yield self._emit_batch(report, pool.take(0, k))
                        pool = pool.take(k, len(pool)) if k < len(pool) else None
                ids = np.unique(unit.channel)
                for cid in ids.tolist():
                    if cid not in index:
                        ch = scan.channels.get(cid)
                        if ch is None or (wanted is not None and ch.topic not in wanted):
                            index[cid] = -1
                            continue
                        entries.append((ch.topic, scan.schemas.get(ch.schema_id), fi))
                        index[cid] = len(entries) - 1
                if len(ids) == 1:
                    topic = np.full(unit.count, index[int(ids[0])], dtype=np.int64)
                else:
                    lut = np.array([index[c] for c in ids.tolist()], dtype=np.int64)
                    topic = lut[np.searchsorted(ids, unit.channel)]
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
                yield self._emit_batch(report, pool)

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
