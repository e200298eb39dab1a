"""Republish a recorded bag with its recorded QoS and timing (``ros2 bag play`` without rosbag2).

:class:`Player` is an rclpy node: one publisher per played topic, with the QoS the bag stores
as the recording publishers' offered profile (``offered_qos_profiles`` channel metadata:
history, depth, reliability, durability; so ``robot_description`` is transient_local and a
monitor started later still gets it). Messages are published as the recorded CDR bytes
(``Publisher.publish(bytes)``, rclpy's raw path: nothing is decoded) from a background thread,
at their recorded log-time spacing divided by ``rate``. Reading streams through
:class:`~singularity_monitor.data.bag.BagReader`.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from pathlib import Path

from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from singularity_monitor.data.bag import BagError, BagReader
from singularity_monitor.ros.messages import message_class

__all__ = ["DEFAULT_MAX_GAP_S", "Player", "recorded_qos"]

#: A jump of more than this many seconds between consecutive log times is skipped (logged),
#: not waited for: a bag whose clock jumps 30 years must not stall playback.
DEFAULT_MAX_GAP_S = 10.0

_HISTORY = {"keep_last": HistoryPolicy.KEEP_LAST, "keep_all": HistoryPolicy.KEEP_ALL}
_RELIABILITY = {"reliable": ReliabilityPolicy.RELIABLE,
                "best_effort": ReliabilityPolicy.BEST_EFFORT}
_DURABILITY = {"volatile": DurabilityPolicy.VOLATILE,
               "transient_local": DurabilityPolicy.TRANSIENT_LOCAL}


def _default_qos(topic: str) -> QoSProfile:
    if topic.rsplit("/", 1)[-1] == "robot_description":
        return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.TRANSIENT_LOCAL)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)


def _profile(d: dict, topic: str) -> QoSProfile:
    base = _default_qos(topic)
    depth = int(d.get("depth") or base.depth)
    return QoSProfile(
        history=_HISTORY.get(str(d.get("history")), base.history),
        depth=max(depth, 1),
        reliability=_RELIABILITY.get(str(d.get("reliability")), base.reliability),
        durability=_DURABILITY.get(str(d.get("durability")), base.durability))


def recorded_qos(reader: BagReader) -> dict[str, QoSProfile]:
    """{topic: QoSProfile} from the channels' offered_qos_profiles (first publisher's profile;
    transient_local if any recorded publisher was). Needs an intact MCAP summary; topics
    without one (a truncated file, a .db3 bag) get the defaults in :func:`_default_qos`."""
    from singularity_monitor.data.bag.metadata import safe_yaml

    out: dict[str, QoSProfile] = {}
    for topic, meta in reader.channel_metadata().items():
        try:
            profiles = safe_yaml(meta.get("offered_qos_profiles", ""), "offered_qos_profiles")
        except BagError:
            profiles = None
        if not isinstance(profiles, list):
            continue
        profiles = [q for q in profiles if isinstance(q, dict)]
        if profiles:
            p = dict(profiles[0])
            if any(q.get("durability") == "transient_local" for q in profiles):
                p["durability"] = "transient_local"
            try:
                out.setdefault(topic, _profile(p, topic))
            except (TypeError, ValueError):  # a nonsensical depth: the defaults
                continue
    return out


class Player(Node):
    """Plays ``bag`` once (or forever with ``loop``); ``done`` is set when playback ends."""

    def __init__(self, bag, rate: float = 1.0, loop: bool = False,
                 topics: Sequence[str] | None = None, node_name: str = "bag_player",
                 wait_for_subscribers: float = 0.0, max_gap: float = DEFAULT_MAX_GAP_S,
                 **node_kwargs):
        super().__init__(node_name, **node_kwargs)
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate!r}")
        self.bag = Path(bag)
        if not max_gap > 0:
            raise ValueError(f"max_gap must be > 0, got {max_gap!r}")
        self.rate, self.loop = float(rate), bool(loop)
        self.max_gap = float(max_gap)
        self.gaps_skipped = 0
        self.wait_for_subscribers = float(wait_for_subscribers)
        try:
            reader = BagReader(self.bag)
            all_topics = reader.topics()
        except BagError as exc:
            raise ValueError(str(exc)) from None
        if topics:
            wanted = [t if t.startswith("/") else "/" + t for t in topics]
            missing = [t for t in wanted if t not in all_topics]
            if missing:
                raise ValueError(f"{self.bag}: no topic {', '.join(missing)} in the bag "
                                 f"(topics: {', '.join(sorted(all_topics))})")
        else:
            wanted = sorted(all_topics)
        if not wanted:
            raise ValueError(f"{self.bag}: the bag has no topics")
        qos = recorded_qos(reader)
        self.publishers_by_topic = {}
        for t in wanted:
            try:
                cls = message_class(all_topics[t])
            except (ImportError, AttributeError, ValueError):
                raise ValueError(f"{t}: message type {all_topics[t]!r} is not installed") from None
            self.publishers_by_topic[t] = self.create_publisher(cls, t, qos.get(t) or
                                                                _default_qos(t))
        self.topics = wanted
        self.published = 0
        self.loops = 0
        self.error: str | None = None
        self.done = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="bag_player", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=5.0)

    def _wait_subscribers(self) -> None:
        deadline = time.monotonic() + self.wait_for_subscribers
        while time.monotonic() < deadline and not self._stop.is_set():
            if all(p.get_subscription_count() > 0 for p in self.publishers_by_topic.values()):
                return
            time.sleep(0.02)

    def _run(self) -> None:
        try:
            if self.wait_for_subscribers > 0:
                self._wait_subscribers()
            while not self._stop.is_set():
                if self._play_once():
                    self.loops += 1  # full passes only: a stop part-way is not one
                if not self.loop:
                    break
        except BagError as exc:
            self.error = str(exc)
        except Exception as exc:  # noqa: BLE001 - reported by the command, one line
            self.error = f"{type(exc).__name__}: {exc}".splitlines()[0]
        finally:
            self.done.set()

    def _play_once(self) -> bool:
        """One pass over the bag; False when a stop request ended it part-way."""
        first_log: int | None = None
        prev_log = 0
        skipped_ns = 0  # bag time of the gaps skipped so far
        start = 0.0
        pubs = self.publishers_by_topic
        reader = BagReader(self.bag)
        max_gap_ns = self.max_gap * 1e9
        for topic, _ty, log_ns, data in reader.messages(topics=self.topics):
            if self._stop.is_set():
                return False
            if first_log is None:
                first_log, prev_log, start = log_ns, log_ns, time.monotonic()
            gap = log_ns - prev_log
            if gap > max_gap_ns:
                skipped_ns += gap
                self.gaps_skipped += 1
                self.get_logger().warning(
                    f"{self.bag}: the log times jump {gap * 1e-9:.6g} s before message "
                    f"{self.published + 1} ({topic}): gap skipped, playback goes on "
                    f"(longer than --max-gap {self.max_gap:g} s)")
            prev_log = log_ns
            due = start + (log_ns - first_log - skipped_ns) * 1e-9 / self.rate
            delay = due - time.monotonic()
            if delay > 0 and self._stop.wait(delay):
                return False
            pubs[topic].publish(bytes(data))
            self.published += 1
        if reader.report.truncated:
            self.get_logger().warning(f"{self.bag}: truncated, played up to the last complete "
                                      f"chunk ({reader.report.error})")
        for d in reader.report.damaged:
            self.get_logger().warning(f"{self.bag}: damaged chunk not played ({d['error']})")
        return True
