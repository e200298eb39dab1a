"""Executor-free rclpy I/O for a high-rate topic: a dedicated subscription thread and
pre-serialised output messages.

Why: rclpy's SingleThreadedExecutor rebuilds its wait set (every subscription, timer and the
six parameter services of a node) on every wake-up, which at 1 kHz costs several times the
work of a monitor tick. :class:`DedicatedSubscription` waits on a wait set holding only one
subscription and a stop guard condition, takes the queued messages (serialised bytes, at most
the QoS depth per wake-up) and hands them to a callback on its own thread. The subscription is
created with the low-level ``_rclpy.Subscription`` (what ``Node.create_subscription`` wraps)
and is *not* registered with the node, so no executor also waits on it (two consumers would race).

:class:`CdrJointStateOut` / :class:`CdrFloat64Out` keep one serialised message each whose
stamp and float64 arrays are written in place (numpy views on the CDR buffer), so publishing
is ``publish(bytes)`` with no Python -> C message conversion and no name-string copies.
"""
from __future__ import annotations

import struct
import threading
from collections.abc import Callable, Sequence

import numpy as np
from rclpy.event_handler import QoSSubscriptionEventType
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.qos import HistoryPolicy
from rclpy.serialization import serialize_message
from rclpy.type_support import check_is_valid_msg_type

#: wait timeout of the dedicated thread: the longest it takes to notice a context shutdown
#: that did not trigger the stop guard condition
POLL_NS = 200_000_000
#: messages taken per wake-up when the QoS gives no depth (keep all): the rest stay queued in
#: the middleware and the wait set wakes again at once, so memory stays bounded in a flood
MAX_TAKE = 1000

_STAMP = struct.Struct("<iI")  # builtin_interfaces/Time right after the encapsulation header
#: bytes of an empty JointState in minimal CDR: encapsulation 4, stamp 8, frame_id 4 + 4, and
#: the counts of name, position, velocity and effort 4 x 4
_EMPTY_JOINT_STATE = 36


class DedicatedSubscription:
    """``on_batch([(raw_bytes, info), ...])`` with the messages of ``topic`` queued at one
    wake-up (oldest first), called on a thread of its own.

    Start with :meth:`start`; :meth:`destroy` stops the thread (guard condition + join with a
    timeout) and destroys the subscription. The thread also ends by itself when the context
    shuts down (an on-shutdown callback triggers the guard condition). A wake-up takes at
    most ``qos.depth`` messages (keep last; :data:`MAX_TAKE` for keep all). With ``period``
    > 0 (s, settable while running) the thread sleeps that long after each wake-up's batch,
    so messages gather in the middleware's queue and one wake-up serves many (a stop request
    still ends the sleep at once); 0 waits for every message. An exception from ``on_batch``
    goes to ``on_error(exc)`` while running and is swallowed silently once stopping (no
    traceback on shutdown).
    """

    def __init__(self, node, msg_type, topic: str, qos,
                 on_batch: Callable[[list[tuple[bytes, dict]]], None],
                 on_error: Callable[[BaseException], None], name: str = "dedicated_sub",
                 on_lost: Callable[[int], None] | None = None, period: float = 0.0):
        self._context = node.context
        self._msg_type = msg_type
        self._on_batch = on_batch
        self.period = float(period)
        self._stop = threading.Event()
        self._on_error = on_error
        self._on_lost = on_lost
        check_is_valid_msg_type(msg_type)  # loads the type support, as create_subscription does
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic,
                                              qos.get_c_qos_profile())
        self._lost_event = None
        if on_lost is not None:
            try:  # the middleware's message-lost event, where the rmw reports it
                with self.handle:
                    self._lost_event = _rclpy.EventHandle(
                        self.handle, QoSSubscriptionEventType.RCL_SUBSCRIPTION_MESSAGE_LOST)
            except Exception:  # noqa: BLE001 - UnsupportedEventTypeError: sequence gaps remain
                self._lost_event = None
        with self._context.handle:
            self._stop_gc = _rclpy.GuardCondition(self._context.handle)
        keep_last = qos.history != HistoryPolicy.KEEP_ALL and qos.depth > 0
        self.max_take = int(qos.depth) if keep_last else MAX_TAKE
        self._stopping = False
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._context.on_shutdown(self._wake)  # weak method: no cycle keeps us alive

    @property
    def topic_name(self) -> str:
        with self.handle:
            return self.handle.get_topic_name()

    def get_publisher_count(self) -> int:
        with self.handle:
            return self.handle.get_publisher_count()

    @property
    def alive(self) -> bool:
        return self._thread.is_alive()

    def start(self) -> None:
        self._thread.start()

    def _wake(self) -> None:
        self._stopping = True
        self._stop.set()
        try:
            self._stop_gc.trigger_guard_condition()
        except Exception:  # noqa: BLE001 - already destroyed
            pass

    def destroy(self, timeout: float = 2.0) -> bool:
        """Stop the thread and destroy the subscription; False when the thread did not end
        within ``timeout`` (the handles are then freed when it lets go of them)."""
        self._wake()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        stopped = not self._thread.is_alive()
        destroyers = [self.handle.destroy_when_not_in_use, self._stop_gc.destroy_when_not_in_use]
        if self._lost_event is not None:
            destroyers.insert(0, self._lost_event.destroy_when_not_in_use)
        for destroy in destroyers:
            try:
                destroy()
            except Exception:  # noqa: BLE001 - context already gone / already destroyed
                pass
        return stopped

    def _run(self) -> None:
        sub, stop_gc, max_take = self.handle, self._stop_gc, self.max_take
        msg_type, on_batch, context = self._msg_type, self._on_batch, self._context
        event, on_lost = self._lost_event, self._on_lost  # an event only where on_lost is given
        wait_set = None
        try:
            with sub, stop_gc, (event if event is not None else _NoLock()):
                wait_set = _rclpy.WaitSet(1, 1, 0, 0, 0, 1 if event is not None else 0,
                                          context.handle)
                while not self._stopping:
                    wait_set.clear_entities()
                    wait_set.add_subscription(sub)
                    wait_set.add_guard_condition(stop_gc)
                    ev_index = wait_set.add_event(event) if event is not None else -1
                    wait_set.wait(POLL_NS)
                    if self._stopping or not context.ok():
                        break
                    if (event is not None and on_lost is not None and ev_index >= 0
                            and wait_set.is_ready("event", ev_index)):
                        status = event.take_event()
                        if status is not None and status.total_count_change:
                            on_lost(int(status.total_count_change))
                    taken: list[tuple[bytes, dict]] = []
                    # what is queued, bounded: the rest wakes the wait set again at once
                    while len(taken) < max_take and not self._stopping:
                        t = sub.take_message(msg_type, True)
                        if t is None:
                            break
                        taken.append(t)
                    if taken and not self._stopping:
                        try:
                            on_batch(taken)
                        except Exception as exc:  # noqa: BLE001 - keep serving
                            if self._stopping or not context.ok():
                                return
                            self._on_error(exc)
                    # a full take means more is queued: take it at once, not after a sleep
                    if self.period > 0 and len(taken) < max_take:
                        self._stop.wait(self.period)
        except Exception as exc:  # noqa: BLE001 - handles invalidated by a shutdown
            if not (self._stopping or not _ok(context)):
                self._on_error(exc)
        finally:
            if wait_set is not None:
                try:
                    wait_set.destroy_when_not_in_use()
                except Exception:  # noqa: BLE001
                    pass


class _NoLock:
    def __enter__(self) -> None:
        return None

    def __exit__(self, *exc) -> None:
        return None


def _ok(context) -> bool:
    try:
        return context.ok()
    except Exception:  # noqa: BLE001
        return False


def _find_once(buf: bytes, pattern: bytes) -> int:
    at = buf.find(pattern)
    if at < 0 or buf.find(pattern, at + 1) >= 0:
        raise RuntimeError("could not locate a field in the serialised template")
    return at


class CdrJointStateOut:
    """A serialised sensor_msgs/JointState with fixed names (frame_id empty): ``position``,
    ``velocity`` and, with ``effort=True``, ``effort`` are writable float64 views on the CDR
    buffer, :meth:`set_stamp` writes header.stamp, :meth:`data` gives the bytes to publish."""

    # set per slot in __init__ (setattr): views on ``_buf``
    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray

    def __init__(self, names: Sequence[str], effort: bool = False):
        from sensor_msgs.msg import JointState

        names = list(names)
        n = len(names)
        marks = {slot: sign * (base + np.arange(n) * 2.0 ** -20)  # distinct bit patterns
                 for slot, sign, base in (("position", 1.0, 1.123456789),
                                          ("velocity", -1.0, 2.987654321),
                                          ("effort", 1.0, 3.555555555))}
        msg = JointState()
        msg.name = names
        msg.position = marks["position"].tolist()
        msg.velocity = marks["velocity"].tolist()
        if effort:
            msg.effort = marks["effort"].tolist()
        raw = serialize_message(msg)
        if raw[1] != 1:
            raise RuntimeError("expected little-endian CDR")
        slots = ("position", "velocity", "effort") if effort else ("position", "velocity")
        at = {slot: _find_once(raw, marks[slot].astype("<f8").tobytes()) if n else 0
              for slot in slots}
        # The minimal form ends with the last array (an empty effort's count): Fast CDR pads
        # it to 8, which strict readers (rosbags) reject; every reader accepts this.
        if n:
            raw = raw[:at["effort"] + 8 * n] if effort else raw[:at["velocity"] + 8 * n + 4]
        else:  # header (stamp, empty frame_id padded to 4), then four empty sequences
            raw = raw[:_EMPTY_JOINT_STATE]
            if any(raw[20:_EMPTY_JOINT_STATE]):
                raise RuntimeError("unexpected serialised form of an empty JointState")
        self._buf = bytearray(raw)
        for slot in slots:
            view = np.frombuffer(self._buf, dtype="<f8", count=n, offset=at[slot])
            view[:] = 0.0
            setattr(self, slot, view)
        self.names = tuple(names)

    def set_stamp(self, sec: int, nanosec: int) -> None:
        _STAMP.pack_into(self._buf, 4, sec, nanosec)

    def data(self) -> bytes:
        return bytes(self._buf)


class CdrFloat64Out:
    """A serialised std_msgs/Float64: ``set(value)`` then publish :meth:`data`."""

    def __init__(self) -> None:
        from std_msgs.msg import Float64

        mark = 1.234567891234e-7
        raw = serialize_message(Float64(data=mark))
        self._buf = bytearray(raw)
        self._at = _find_once(raw, struct.pack("<d", mark))
        self._pack = struct.Struct("<d").pack_into
        self.set(0.0)

    def set(self, value: float) -> None:
        self._pack(self._buf, self._at, value)

    def data(self) -> bytes:
        return bytes(self._buf)


__all__ = ["CdrFloat64Out", "CdrJointStateOut", "DedicatedSubscription", "MAX_TAKE", "POLL_NS"]
