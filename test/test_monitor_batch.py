"""Batched ticks (issue 18): one wake-up's joint_states evaluated together, each still a tick.

* The node, real rclpy: the reference bag's joint_states played through it one message at a
  time (``tick_period`` 0, every output awaited before the next message) and in bursts that
  a long ``tick_period`` gathers into batches give byte-identical per-tick messages on all
  four topics (``tick_topics: every``).
* :class:`MonitorState` without ROS: :meth:`~MonitorState.on_raw_batch` leaves the same
  window, extremes and counts as :meth:`~MonitorState.on_raw_joint_state` one by one; the
  skip rule counts what it leaves out, the newest state is always evaluated; the window's
  box scale keeps a NaN (no certificate) once seen (a later finite scale hid it before).
"""
from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from singularity_monitor import resources
from singularity_monitor.data.bag import BagReader
from singularity_monitor.live import diagnostics
from singularity_monitor.live.monitor_config import MonitorConfig
from singularity_monitor.live.monitor_state import MonitorState

REFERENCE = Path(__file__).resolve().parents[1] / "bags" / "reference"
MESSAGES = 240


def reference_joint_states(n: int = MESSAGES) -> tuple[str, list[bytes]]:
    """The reference bag's URDF and its first ``n`` joint_states (CDR bytes, log order)."""
    msgs = list(BagReader(REFERENCE).messages(topics=["/robot_description", "/joint_states"]))
    urdf = next(data for topic, _t, _log, data in msgs if topic == "/robot_description")
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import String

    return (deserialize_message(urdf, String).data,
            [data for topic, _t, _log, data in msgs if topic == "/joint_states"][:n])


def config(**changes) -> MonitorConfig:
    d = resources.pr2_defaults()
    values = dict(base_link=d["base_link"], tip_link=d["tip_link"], joint_uncertainty=0.1,
                  translation_uncertainty=0.1, rotation_uncertainty=0.1, exact_rate=0.0)
    values.update(changes)
    return MonitorConfig.from_values(values)


# -- the node -------------------------------------------------------------------------------
TOPICS = ("lambda_min", "joint_margins", "geometry_margins", "scalars")


class Player:
    """A monitor node and a test node that plays CDR joint_states and records the four
    per-tick topics as bytes."""

    def __init__(self, ctx, name: str, urdf: str, tick_period: float,
                 publish_period: float = 0.5):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from singularity_monitor.ros.monitor import MonitorNode

        cfg = config()
        params = [Parameter(k, value=list(v) if isinstance(v, tuple) else v)
                  for k, v in cfg.values().items() if k != "robot_description"]
        params += [Parameter("robot_description", value=urdf),
                   Parameter("tick_period", value=tick_period),
                   Parameter("tick_topics", value="every"),
                   Parameter("publish_period", value=publish_period)]
        self.mon = MonitorNode(name, context=ctx, parameter_overrides=params)
        self.node = rclpy.create_node(f"{name}_player", context=ctx)
        self.out: dict[str, list[bytes]] = {t: [] for t in TOPICS}
        depth = QoSProfile(depth=1000)
        for topic in TOPICS:
            cls = Float64 if topic == "lambda_min" else JointState
            self.node.create_subscription(cls, f"/{name}/{topic}", self.out[topic].append,
                                          depth, raw=True)
        self.js = self.node.create_publisher(JointState, "joint_states", QoSProfile(
            depth=1000, reliability=ReliabilityPolicy.RELIABLE))
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.mon)
        self.ex.add_node(self.node)
        self.wait(lambda: self.js.get_subscription_count() > 0 and all(
            self.node.count_publishers(f"/{name}/{t}") for t in TOPICS) and all(
            self.published_to(name, t).get_subscription_count() for t in TOPICS), "discovery")

    def published_to(self, name: str, topic: str):
        """The monitor's publisher of ~/topic (public: Node.publishers)."""
        return next(p for p in self.mon.publishers if p.topic_name == f"/{name}/{topic}")

    def wait(self, cond, what: str, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, f"timed out waiting for {what}"
            self.ex.spin_once(timeout_sec=0.01)

    def settle(self, count, quiet_s: float, timeout: float = 60.0) -> None:
        """Spin until ``count()`` has not changed for ``quiet_s`` s."""
        end = time.monotonic() + timeout
        last, since = count(), time.monotonic()
        while time.monotonic() - since < quiet_s:
            assert time.monotonic() < end, "outputs still arriving"
            self.ex.spin_once(timeout_sec=0.01)
            if count() != last:
                last, since = count(), time.monotonic()

    def ticks(self) -> int:
        return min(len(v) for v in self.out.values())

    def close(self) -> None:
        self.ex.shutdown()
        self.mon.destroy_node()
        self.node.destroy_node()


@pytest.mark.ros
def test_batched_and_one_by_one_ticks_publish_identical_bytes(ros_context):
    urdf, raws = reference_joint_states()
    one = Player(ros_context, "one_by_one", urdf, tick_period=0.0)
    try:
        for k, raw in enumerate(raws):  # each output awaited: one message per wake-up
            one.js.publish(raw)
            one.wait(lambda k=k: one.ticks() > k, f"tick {k}")
        assert one.mon.batches == len(raws)
    finally:
        one.close()
    # no diagnostics window ends during the run: the health counts cover all of it
    batched = Player(ros_context, "batched", urdf, tick_period=0.1, publish_period=3600.0)
    try:
        for raw in raws:  # 500 Hz: the thread sleeps 0.1 s between wake-ups
            batched.js.publish(raw)
            time.sleep(0.002)
        health = batched.mon.state.health
        # every message that reached the node is a tick (now and then the best-effort
        # reader drops a message of such a burst: no message of the node's)
        batched.settle(batched.ticks, quiet_s=1.0)
        assert batched.mon.batches < len(raws) / 5, "no batching happened"
        assert health.ticks_total == health.messages == batched.ticks() >= 0.9 * len(raws)
    finally:
        batched.close()
    for topic in TOPICS:
        assert len(one.out[topic]) == len(raws), topic
    # by stamp: each tick's four messages, bit for bit (decoded: the serialised templates of
    # two nodes may differ in their padding bytes)
    by_stamp = {stamp(s): k for k, s in enumerate(one.out["scalars"])}
    for j, scalars in enumerate(batched.out["scalars"]):
        k = by_stamp[stamp(scalars)]
        for topic in TOPICS:
            assert content(topic, batched.out[topic][j]) == content(topic, one.out[topic][k]), \
                (topic, k)


def stamp(raw: bytes) -> bytes:
    return raw[4:12]  # header.stamp, right after the CDR encapsulation header


def content(topic: str, raw: bytes) -> tuple:
    """A per-tick message's fields, floats as their bit patterns."""
    from rclpy.serialization import deserialize_message

    if topic == "lambda_min":
        return (np.float64(deserialize_message(raw, Float64).data).tobytes(),)
    m = deserialize_message(raw, JointState)
    return (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id, tuple(m.name),
            np.asarray(m.position).tobytes(), np.asarray(m.velocity).tobytes(),
            np.asarray(m.effort).tobytes())


# -- the state, without ROS -----------------------------------------------------------------
def _window(state: MonitorState) -> tuple:
    w = state.window
    return (w.ticks, w.singular_ticks, w.lambda_min, w.minimum.tobytes(),
            w.minimum_outside.tobytes(), w.certified_min.tobytes(), w.scale_min,
            w.outcome_worst, state.health.ticks_total, state.health.messages,
            state.health.lost_gaps, state.health.q_lo.tobytes(), state.health.q_hi.tobytes())


@pytest.mark.parametrize("tick_topics", ["every", "newest"])
def test_state_batch_equals_one_by_one(tick_topics):
    """The vectorised window and input-health update of a batch (issue 20: the per-tick
    Python cost a second chain adds) leave what one tick at a time leaves; the ticks handed
    out for publishing are every one, or the newest of each batch."""
    urdf, raws = reference_joint_states(120)
    one, batch = MonitorState(config()), MonitorState(config(tick_topics=tick_topics))
    for s in (one, batch):
        assert s.set_robot_description(urdf) is None
        s.health.publishers = 1  # sequence gaps count with one publisher matched
    latest = []
    for k, raw in enumerate(raws):
        m = one.on_raw_joint_state(raw, 0.0, seq=k + 1 + (k >= 60) * 3)  # a gap of 3
        latest.append(m)
    seqs = [k + 1 + (k >= 60) * 3 for k in range(len(raws))]
    for part in (slice(0, 7), slice(7, 60), slice(60, 61), slice(61, None)):
        result = batch.on_raw_batch([(r, 0.001, q) for r, q in zip(raws[part], seqs[part])],
                                    0.0)
        assert result.skipped == 0
        index = list(range(len(raws[part])))
        if tick_topics == "newest":
            index = index[-1:]
        assert [k for k, _ in result.ticks] == index
        assert batch.latest is result.ticks[-1][1]
        for (_, m), ref in zip(result.ticks, [latest[part][k] for k in index]):
            assert m.values.keys() == ref.values.keys()
            for name in m.values:
                assert np.asarray(m[name]).tobytes() == np.asarray(ref[name]).tobytes(), name
    assert _window(one) == _window(batch)
    assert batch.health.lost_gaps == 3
    assert batch.latest_lag == 0.001


def test_state_skips_late_states_but_never_the_newest():
    urdf, raws = reference_joint_states(20)
    state = MonitorState(config(skip_backlog=0.04, tick_period=0.01, tick_topics="every"))
    state.set_robot_description(urdf)
    lags = [0.5] * 15 + [0.01] * 4 + [0.9]  # the newest is late too: still evaluated
    result = state.on_raw_batch([(r, lag, None) for r, lag in zip(raws, lags)], 0.0)
    assert result.skipped == 15 and state.health.skipped == 15
    assert [k for k, _ in result.ticks] == [15, 16, 17, 18, 19]
    assert state.health.ticks_total == 5 and state.health.messages == 20
    ref = MonitorState(config())
    ref.set_robot_description(urdf)
    for raw in raws:
        m = ref.on_raw_joint_state(raw, 0.0)
    assert state.latest.lambda_min == m.lambda_min  # the newest pose, merged in order
    # the skipped states' lambda_min still enters the window minimum (a dip is never lost)
    ref_min = min(ref_state_lambdas(urdf, raws))
    assert state.window.lambda_min == pytest.approx(ref_min, rel=1e-12, abs=1e-15)
    statuses = {s.name.split(": ", 1)[1]: s for s in state.take_statuses(0.0)}
    lam, inputs = statuses[diagnostics.LAMBDA_MIN], statuses[diagnostics.INPUTS]
    assert lam.level >= diagnostics.WARN and "15 late states skipped" in lam.message
    assert lam.value("ticks") == "5" and lam.value("skipped") == "15"
    assert "data late" in lam.message and lam.value("late_s") == diagnostics.fmt(0.9)
    assert inputs.value("skipped") == "15" and "15 joint_states skipped" in inputs.message


def ref_state_lambdas(urdf: str, raws: list[bytes]) -> list[float]:
    """lambda_min of every state of ``raws``, one message at a time (independent of batching:
    the per-tick path)."""
    ref = MonitorState(config())
    ref.set_robot_description(urdf)
    return [m.lambda_min for raw in raws if (m := ref.on_raw_joint_state(raw, 0.0)) is not None]


def test_window_keeps_a_missing_certificate():
    """A NaN box scale (no certificate at that tick) is the window's worst; a later finite
    scale replaced it (``not scale >= nan`` is True), so the box status showed a scale
    larger than the truth for that window."""
    urdf, raws = reference_joint_states(3)
    state = MonitorState(config())
    state.set_robot_description(urdf)
    ticks = [state.on_raw_joint_state(raw, 0.0) for raw in raws]
    w = state.window
    w.reset()
    nan_tick = type(ticks[0])(ticks[0].model, dict(ticks[0].values, certified_scale=math.nan),
                              ticks[0].eigenvalues)
    w.add(ticks[1])
    w.add(nan_tick)
    w.add(ticks[2])
    assert math.isnan(w.scale_min)
    # the batched update keeps it too: within a batch, and from an earlier batch
    rows = [ticks[1], nan_tick, ticks[2]]
    values = {k: np.array([t.values[k] for t in rows]) for k in ("lambda_min", "margin",
              "certified", "certified_scale", "box_outcome")}
    w.reset()
    w.add_batch(values, ticks[0].lambda_0)
    assert math.isnan(w.scale_min) and w.ticks == 3
    w.add_batch({k: v[2:] for k, v in values.items()}, ticks[0].lambda_0)
    assert math.isnan(w.scale_min)
    w.reset()
    w.add_batch({k: v[:1] for k, v in values.items()}, ticks[0].lambda_0)
    assert w.scale_min == float(ticks[1]["certified_scale"])
