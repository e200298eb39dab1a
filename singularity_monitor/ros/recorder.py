"""Record ROS 2 topics into a :class:`~singularity_monitor.data.bag.BagWriter`, the way
``ros2 bag record`` does it, from inside any rclpy node.

* Subscriptions are ``raw=True``: the serialised CDR bytes are written exactly as received,
  nothing is decoded or re-encoded.
* A topic is subscribed once a publisher for it is discovered (a timer polls
  ``get_topic_names_and_types()``/``get_publishers_info_by_topic()``), with the QoS adapted to
  what the publishers offer, as rosbag2 does: reliable only if every publisher is reliable (a
  reliable subscription does not match a best-effort publisher), transient_local only if every
  publisher is transient_local (so latched messages such as ``robot_description`` are
  received, and volatile publishers still match). Depth: 1000 for streams (a 1 kHz topic can
  outrun the executor for up to a second without loss), 1 for ``robot_description``. The bag
  stores the publishers' offered profiles, like rosbag2.
* A topic whose type is given in ``types`` is subscribed at once, before any publisher is
  seen, with the defaults above (``robot_description``: reliable + transient_local;
  others: reliable + volatile).
* Log time is the receive time (``time.time_ns()``, or the node clock with
  ``use_node_clock=True``); publish time is the DDS source timestamp when the middleware
  gives one.
* ``type_description_hash`` (RIHS01) is the one the publishers offer, as rosbag2 records it
  (all publishers agree: that hash; they disagree: ""); before a publisher is seen, the
  installed type description's.
* Loss is counted per topic with the monitor's rules (:mod:`singularity_monitor.data.loss`):
  gaps in the publishers' sequence numbers while one publisher is matched (messages that
  never reached the bag: the recorder's queue overflowed, or the network dropped them), and
  for JointState topics the gaps in ``header.stamp`` order with the largest step. At
  :meth:`Recorder.close` they are written to ``loss.json`` beside the bag's files (the replay
  reads it) and :attr:`Recorder.loss` holds them.
* A write that fails (a full disk) never escapes into the executor: the writer finishes the
  bag from what is on disk (:mod:`singularity_monitor.data.bag.writer`), the recorder logs
  one ERROR naming the cause, :attr:`Recorder.status` says ``failed`` with the reason, and
  later messages are counted as ``dropped``; the node (the tracer) goes on publishing.
"""
from __future__ import annotations

import struct
import threading
import time
from collections.abc import Iterable

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from singularity_monitor.data import loss
from singularity_monitor.data.bag import BagError, BagWriter
from singularity_monitor.ros.messages import message_class
from singularity_monitor.ros.qos import qos_to_dict
from singularity_monitor.ros.topics import DEFAULT_RECORDED

__all__ = ["Recorder", "DEFAULT_TOPICS"]

#: a monitored run (the record command's default): the monitor's inputs, /diagnostics, outputs
DEFAULT_TOPICS = DEFAULT_RECORDED
STREAM_DEPTH = 1000
#: types whose CDR starts with a std_msgs/Header (its stamp right after the encapsulation)
STAMPED_TYPES = ("sensor_msgs/msg/JointState",)
_STAMP = struct.Struct("<iI")
LATCHED_TOPICS = ("robot_description",)   # by last name component


def _is_latched(name: str) -> bool:
    return name.rstrip("/").rsplit("/", 1)[-1] in LATCHED_TOPICS


class Recorder:
    """Records ``topics`` of ``node``'s graph into ``writer`` until :meth:`close`.

    ``topics`` are resolved through the node (namespace, remapping). ``types`` maps topic
    names (as given or resolved) to ``pkg/msg/Type`` for topics to subscribe before a
    publisher exists. The node must be spun by the caller's executor.
    """

    def __init__(self, node, writer: BagWriter, topics: Iterable[str] = DEFAULT_TOPICS, *,
                 types: dict[str, str] | None = None, discovery_period_s: float = 0.1,
                 use_node_clock: bool = False, callback_group=None):
        self.node = node
        self.writer = writer
        self._use_node_clock = use_node_clock
        self._group = callback_group
        self._lock = threading.Lock()
        self._counts: dict[str, int] = {}
        self._subs: dict[str, object] = {}
        self._types: dict[str, str] = {}
        self._closed = False
        self.dropped = 0                    # messages received after a write failure
        self._sequence: dict[str, loss.SequenceGaps] = {}
        self._stamps: dict[str, loss.StampGaps] = {}   # JointState topics
        self._publishers: dict[str, int] = {}       # matched publishers, per poll
        self.error: str | None = None    # why recording stopped early
        given = {}
        for t in topics:
            given[self._resolve(t)] = t
        overrides = {self._resolve(k): v for k, v in (types or {}).items()}
        self._pending: set[str] = set(given)
        for name in list(self._pending):
            if name in overrides:
                self._subscribe(name, overrides[name], publishers=[])
        self._discover()
        self._discovery_timer = node.create_timer(discovery_period_s, self._discover,
                                                  callback_group=callback_group)
        # Close a chunk that has been open for chunk_interval_s even if messages stopped.
        self._chunk_timer = node.create_timer(0.25, self._poll_writer,
                                              callback_group=callback_group)

    # -- API ---------------------------------------------------------------------------------
    @property
    def counts(self) -> dict[str, int]:
        """Messages recorded so far per (resolved) topic name."""
        with self._lock:
            return dict(self._counts)

    @property
    def subscribed(self) -> dict[str, str]:
        """{topic: type} of the topics being recorded."""
        with self._lock:
            return dict(self._types)

    @property
    def pending(self) -> list[str]:
        """Topics still waiting for a publisher to appear."""
        with self._lock:
            return sorted(self._pending)

    @property
    def status(self) -> dict:
        """``state`` (recording | failed | closed), ``error`` (one line or None), ``path``,
        ``recorded`` (messages in the bag), ``dropped`` (received after a failure)."""
        with self._lock:
            recorded = sum(self._counts.values())
            state = "failed" if self.error else ("closed" if self._closed else "recording")
            return {"state": state, "error": self.error, "path": str(self.writer.path),
                    "recorded": recorded, "dropped": self.dropped}

    @property
    def loss(self) -> dict[str, dict]:
        """Per topic: ``recorded``, ``lost`` (publisher sequence gaps: never reached the bag)
        and, for JointState topics, ``gaps`` and ``largest_dt_s`` in header.stamp order."""
        with self._lock:
            out = {}
            for name, count in self._counts.items():
                entry = {"recorded": count, "lost": self._sequence[name].lost
                         if name in self._sequence else 0}
                if name in self._stamps:
                    entry.update(self._stamps[name].to_dict())
                out[name] = entry
            return out

    def close(self, close_writer: bool = True) -> None:
        """Stop recording (destroys timers and subscriptions), then close the writer and write
        ``loss.json`` beside the bag."""
        with self._lock:
            if self._closed:
                return
            self._closed = True
            subs = list(self._subs.values())
            self._subs.clear()
        for timer in (self._discovery_timer, self._chunk_timer):
            self.node.destroy_timer(timer)
        for sub in subs:
            self.node.destroy_subscription(sub)
        if close_writer:
            self.writer.close()
            if self.writer.failure and self.error is None:  # failed while finishing
                self._failed(self.writer.failure)
            try:
                loss.write_sidecar(self.writer.directory, self.loss)
            except OSError as exc:  # the bag itself is complete: say it, do not fail
                self.node.get_logger().warning(f"recorder: {loss.SIDECAR} not written: {exc}")

    # -- internals ---------------------------------------------------------------------------
    def _resolve(self, name: str) -> str:
        try:
            return self.node.resolve_topic_name(name)
        except Exception:  # noqa: BLE001 - older rclpy: plain namespace join
            if name.startswith("/"):
                return name
            ns = self.node.get_namespace().rstrip("/")
            return f"{ns}/{name}"

    def _discover(self) -> None:
        if self._closed or not self._pending:
            return
        known = dict(self.node.get_topic_names_and_types())
        for name in sorted(self._pending):
            types = known.get(name)
            if not types:
                continue
            pubs = self.node.get_publishers_info_by_topic(name)
            if not pubs:
                continue  # only subscribers so far: wait, to match the publishers' QoS
            if len(types) > 1:
                self.node.get_logger().warning(
                    f"recorder: {name} has several types {types}; recording {types[0]}")
            self._subscribe(name, types[0], pubs)

    def _request_qos(self, name: str, publishers) -> QoSProfile:
        latched = _is_latched(name)
        depth = 1 if latched else STREAM_DEPTH
        if publishers:
            reliable = all(p.qos_profile.reliability == ReliabilityPolicy.RELIABLE
                           for p in publishers)
            transient = all(p.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                            for p in publishers)
        else:
            reliable, transient = True, latched
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=depth,
            reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
            durability=(DurabilityPolicy.TRANSIENT_LOCAL if transient
                        else DurabilityPolicy.VOLATILE))

    def _subscribe(self, name: str, msg_type: str, publishers) -> None:
        qos = self._request_qos(name, publishers)
        offered = [qos_to_dict(p.qos_profile) for p in publishers] or [qos_to_dict(qos)]
        try:
            self.writer.add_topic(name, msg_type, offered, _offered_hash(publishers))
        except BagError as exc:
            if not self.writer.failed:
                raise
            self._failed(str(exc))
            return
        cls = message_class(msg_type)

        def callback(data, info, _name=name):
            self._on_message(_name, data, info)

        sub = self.node.create_subscription(cls, name, callback, qos, raw=True,
                                            callback_group=self._group)
        with self._lock:
            self._subs[name] = sub
            self._types[name] = msg_type
            self._counts.setdefault(name, 0)
            self._sequence.setdefault(name, loss.SequenceGaps())
            self._publishers[name] = len(publishers)
            if msg_type in STAMPED_TYPES:
                self._stamps.setdefault(name, loss.StampGaps())
            self._pending.discard(name)
        self.node.get_logger().debug(
            f"recorder: {name} [{msg_type}] {qos.reliability.name.lower()}/"
            f"{qos.durability.name.lower()} depth {qos.depth}")

    def _on_message(self, name: str, data: bytes, info) -> None:
        now = (self.node.get_clock().now().nanoseconds if self._use_node_clock
               else time.time_ns())
        pub = seq = None
        if isinstance(info, dict):
            pub = info.get("source_timestamp") or None
            seq = info.get("publication_sequence_number")
        with self._lock:  # before the write: a message lost on the way is no write's doing
            self._sequence[name].see(seq, self._publishers.get(name, -1))
            stamps = self._stamps.get(name)
            if stamps is not None and len(data) >= 12 and data[1] == 1:  # little-endian CDR
                sec, nanosec = _STAMP.unpack_from(data, 4)
                stamps.see(sec * 1_000_000_000 + nanosec)
        try:
            self.writer.write(name, data, now, pub)
        except BagError as exc:
            if self.writer.failed:     # the disk refused: the bag is finished, count the rest
                with self._lock:
                    self.dropped += 1
                    self._counts[name] = self.writer.counts.get(name, self._counts[name])
                self._failed(str(exc))
                return
            if self._closed:   # a callback racing close(): the bag is already finished
                return
            raise
        with self._lock:
            self._counts[name] += 1

    def _poll_writer(self) -> None:
        if self._closed or self.error:
            return
        for name in list(self._subs):  # sequence gaps count while one publisher is matched
            try:
                count = self.node.count_publishers(name)
            except Exception:  # noqa: BLE001 - the context is going away
                continue
            with self._lock:
                self._publishers[name] = count
        try:
            self.writer.poll()
        except BagError as exc:
            if not self.writer.failed:
                raise
            self._failed(str(exc))

    def _failed(self, why: str) -> None:
        """Once: the ERROR log line and the failed status; the counts become what the bag
        really holds."""
        with self._lock:
            if self.error is not None:
                return
            self.error = why
            written = self.writer.counts
            for n in self._counts:
                self._counts[n] = written.get(n, 0)
        self.node.get_logger().error(f"recorder: {why}")


def _offered_hash(publishers) -> str | None:
    """The RIHS01 hash the publishers offer, as rosbag2 takes it: the one they agree on, ""
    when they disagree; None (the installed type's) when none offers one."""
    hashes = set()
    for p in publishers:
        h = getattr(p, "topic_type_hash", None)
        text = str(h) if h is not None else ""
        if text.startswith("RIHS01_"):
            hashes.add(text)
    if not hashes:
        return None
    return hashes.pop() if len(hashes) == 1 else ""
