"""fast_io: pre-serialised outputs round-trip through rclpy; the dedicated joint_states thread
of MonitorNode is not in the executor and stops on destroy_node and on context shutdown."""
from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from singularity_monitor import resources
from singularity_monitor.ros.fast_io import CdrFloat64Out, CdrJointStateOut
from singularity_monitor.ros.monitor import JOINT_STATES_TOPIC, MonitorNode

pytestmark = pytest.mark.ros


def test_cdr_joint_state_out_round_trip():
    names = [f"l_{i}_joint/tx" for i in range(48)]
    out = CdrJointStateOut(names)
    out.position[:] = np.linspace(-1, 1, 48)
    out.velocity[:] = np.inf
    out.set_stamp(-3, 999_999_999)
    msg = deserialize_message(out.data(), JointState)
    assert list(msg.name) == names and msg.header.frame_id == "" and len(msg.effort) == 0
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (-3, 999_999_999)
    assert list(msg.position) == list(np.linspace(-1, 1, 48))
    assert all(v == np.inf for v in msg.velocity)
    empty = deserialize_message(CdrJointStateOut([]).data(), JointState)
    assert list(empty.name) == [] and list(empty.position) == []


def test_cdr_joint_state_out_reads_in_rclpy_and_rosbags():
    """Every name-list alignment: rclpy and the strict rosbags deserialiser both read it."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    for n in range(1, 9):
        for extra in range(4):
            names = [("j" * (1 + (k + extra) % 4)) + str(k) for k in range(n)]
            out = CdrJointStateOut(names)
            out.position[:] = np.arange(n) * 0.5
            out.velocity[:] = -np.arange(n)
            out.set_stamp(7, 8)
            for msg in (deserialize_message(out.data(), JointState),
                        ts.deserialize_cdr(out.data(), "sensor_msgs/msg/JointState")):
                assert list(msg.name) == names and len(msg.effort) == 0
                assert list(msg.position) == list(np.arange(n) * 0.5)
                assert list(msg.velocity) == list(-np.arange(n, dtype=float))
                assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (7, 8)


def test_cdr_joint_state_out_with_effort_reads_in_rclpy_and_rosbags():
    """The margin topics carry the certified radii in ``effort``: every alignment reads back
    in rclpy and in the strict rosbags deserialiser."""
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    for n in range(0, 9):
        for extra in range(4):
            names = [("j" * (1 + (k + extra) % 4)) + str(k) for k in range(n)]
            out = CdrJointStateOut(names, effort=True)
            if n:
                out.position[:] = np.arange(n) * 0.5
                out.velocity[:] = -np.arange(n)
                out.effort[:] = np.where(np.arange(n) == 0, np.inf, np.arange(n))
            for msg in (deserialize_message(out.data(), JointState),
                        ts.deserialize_cdr(out.data(), "sensor_msgs/msg/JointState")):
                assert list(msg.name) == names
                assert list(msg.effort) == list(np.where(np.arange(n) == 0, np.inf, np.arange(n)))
                assert list(msg.velocity) == list(-np.arange(n, dtype=float))


def test_cdr_float64_out_round_trip():
    out = CdrFloat64Out()
    out.set(0.1 + 0.2)
    assert deserialize_message(out.data(), Float64).data == 0.1 + 0.2


def _monitor(ctx):
    return MonitorNode("fast_io_mon", context=ctx, parameter_overrides=[
        Parameter("robot_description", value=resources.pr2_urdf().read_text()),
        Parameter("base_link", value="torso_lift_link"),
        Parameter("tip_link", value="l_gripper_tool_frame")])


def _joint_states_thread() -> threading.Thread:
    """The monitor's joint_states thread, found by its name (threading's public registry)."""
    return next(t for t in threading.enumerate() if t.name == "fast_io_mon_joint_states")


def test_thread_not_in_executor_and_stops_on_destroy(ros_context):
    mon = _monitor(ros_context)
    js = _joint_states_thread()
    assert js.is_alive()
    assert all(s.topic_name != f"/{JOINT_STATES_TOPIC}" for s in mon.subscriptions)
    t0 = time.monotonic()
    mon.destroy_node()
    assert not js.is_alive() and time.monotonic() - t0 < 1.0


def test_thread_stops_on_context_shutdown(ros_context):
    import rclpy

    mon = _monitor(ros_context)
    js = _joint_states_thread()
    rclpy.shutdown(context=ros_context)
    deadline = time.monotonic() + 1.0
    while js.is_alive() and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not js.is_alive()
    mon.destroy_node()


def test_a_wake_up_takes_a_bounded_number_of_messages(ros_context):
    """Before: one wake-up took every queued message into one list (a keep-all queue, or a
    flood arriving while it took, made it as long as the sender wished). Now at most the QoS
    depth (MAX_TAKE for keep all) per wake-up; the rest is taken at the next, none lost."""
    import threading

    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy

    from singularity_monitor.ros.fast_io import MAX_TAKE, DedicatedSubscription

    keep_all = QoSProfile(history=HistoryPolicy.KEEP_ALL, depth=1,
                          reliability=ReliabilityPolicy.RELIABLE)
    node = rclpy.create_node("take_bound", context=ros_context)
    bursts: list[int] = []
    stamps: list[int] = []
    done = threading.Event()
    total = 3 * MAX_TAKE

    def on_message(taken):
        bursts.append(len(taken))
        stamps.extend(deserialize_message(raw, JointState).header.stamp.sec for raw, _ in taken)
        if len(stamps) == total:
            done.set()

    sub = DedicatedSubscription(node, JointState, "bounded", keep_all, on_message,
                                lambda exc: None, name="take_bound")
    assert sub.max_take == MAX_TAKE
    pub = node.create_publisher(JointState, "bounded", keep_all)
    try:
        deadline = time.monotonic() + 10
        while pub.get_subscription_count() == 0:
            assert time.monotonic() < deadline, "no match"
            time.sleep(0.01)
        msg = JointState()
        for k in range(total):  # all queued before the thread takes any
            msg.header.stamp.sec = k
            pub.publish(msg)
        assert pub.wait_for_all_acked(rclpy.duration.Duration(seconds=10))
        sub.start()
        assert done.wait(10), f"{len(stamps)} of {total} taken"
        assert stamps == list(range(total))
        assert max(bursts) <= MAX_TAKE
    finally:
        sub.destroy()
        node.destroy_node()
    keep_last = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=7)
    node = rclpy.create_node("take_bound_last", context=ros_context)
    sub = DedicatedSubscription(node, JointState, "bounded", keep_last, on_message,
                                lambda exc: None)
    assert sub.max_take == 7
    sub.destroy()
    node.destroy_node()
