"""Recorder with real rclpy (private context, isolated domain, localhost discovery), read back
with rosbags. No mocks. (ROS isolation: conftest.py.)"""
import time

import pace
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from singularity_monitor.data.bag import BagReader, BagWriter, encode
from singularity_monitor.ros.recorder import Recorder

pytestmark = pytest.mark.ros

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINTS = [f"joint_{i}" for i in range(1, 8)]


def assert_same_cdr(received: bytes, sent_msg, msg_type: str):
    """Byte equality up to alignment padding, which Fast CDR leaves uninitialised (two
    serialisations of one message may differ there): same length, and every differing byte is
    a padding byte (zero in the zero-padded canonical encoding)."""
    ref = serialize_message(sent_msg)
    canon = encode(msg_type, sent_msg)
    assert len(received) == len(ref)
    for i, (a, b) in enumerate(zip(received, ref)):
        if a != b:
            assert i < len(canon) and canon[i] == 0 or i >= len(canon), i


def spin_until(executor, cond, timeout=10.0):
    timeout = pace.timeout(timeout)  # stated for a quiet machine
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            return False
        executor.spin_once(timeout_sec=0.01)
    return True


def js(i):
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = i, 17
    m.header.frame_id = "base"
    m.name = JOINTS
    m.position = [i * 0.01 + k for k in range(7)]
    m.velocity = [1.0] * 7
    m.effort = [2.0] * 7
    return m


def test_records_joint_states_and_latched_description(ros_context, tmp_path):
    ex = SingleThreadedExecutor(context=ros_context)
    pub_node = rclpy.create_node("pub", context=ros_context)
    rec_node = rclpy.create_node("recorder", context=ros_context)
    ex.add_node(pub_node)
    ex.add_node(rec_node)
    try:
        latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        desc_pub = pub_node.create_publisher(String, "robot_description", latched)
        urdf = "<robot name='arm'><link name='base'/></robot>"
        desc_pub.publish(String(data=urdf))  # before the recorder exists
        js_pub = pub_node.create_publisher(JointState, "joint_states", 1000)
        be_pub = pub_node.create_publisher(
            Float64, "tracer/target", QoSProfile(depth=10,
                                                 reliability=ReliabilityPolicy.BEST_EFFORT))

        writer = BagWriter(tmp_path / "rec")
        rec = Recorder(rec_node, writer, ["joint_states", "robot_description", "tracer/target",
                                          "/diagnostics"])
        assert spin_until(ex, lambda: js_pub.get_subscription_count() > 0
                          and be_pub.get_subscription_count() > 0
                          and rec.counts.get("/robot_description") == 1)
        assert rec.pending == ["/diagnostics"]  # nobody publishes it
        sent = [js(i) for i in range(200)]
        for i, m in enumerate(sent):
            js_pub.publish(m)
            be_pub.publish(Float64(data=float(i)))
            if i % 20 == 0:
                ex.spin_once(timeout_sec=0)
        assert spin_until(ex, lambda: rec.counts["/joint_states"] == len(sent)), rec.counts
        spin_until(ex, lambda: rec.counts["/tracer/target"] == len(sent), timeout=2.0)
        assert rec.subscribed == {"/joint_states": "sensor_msgs/msg/JointState",
                                  "/robot_description": "std_msgs/msg/String",
                                  "/tracer/target": "std_msgs/msg/Float64"}
        counts = rec.counts
        rec.close()
        assert writer.closed
    finally:
        ex.shutdown()
        pub_node.destroy_node()
        rec_node.destroy_node()

    with Reader(tmp_path / "rec") as r:
        by_topic = {c.topic: c for c in r.connections}
        assert set(by_topic) == {"/joint_states", "/robot_description", "/tracer/target"}
        qos = by_topic["/robot_description"].ext.offered_qos_profiles[0]
        assert qos.durability.name == "TRANSIENT_LOCAL"
        assert by_topic["/tracer/target"].ext.offered_qos_profiles[0].reliability.name == \
            "BEST_EFFORT"
        got = {"/joint_states": [], "/robot_description": [], "/tracer/target": []}
        for conn, ts, raw in r.messages():
            got[conn.topic].append((ts, raw, TYPESTORE.deserialize_cdr(raw, conn.msgtype)))
    assert len(got["/joint_states"]) == len(sent) == counts["/joint_states"]
    assert len(got["/tracer/target"]) == counts["/tracer/target"] > 0
    assert [m.data for _, _, m in got["/robot_description"]] == [urdf]
    for (_ts, raw, m), s in zip(got["/joint_states"], sent):
        assert m.header.stamp.sec == s.header.stamp.sec and list(m.name) == JOINTS
        assert list(m.position) == list(s.position) and list(m.effort) == list(s.effort)
        assert_same_cdr(raw, s, "sensor_msgs/msg/JointState")  # the bytes as sent
    times = [ts for ts, _, _ in got["/joint_states"]]
    assert times == sorted(times) and abs(times[0] - time.time_ns()) < 60e9
    assert BagReader(tmp_path / "rec").report.truncated is False


def test_known_type_subscribes_before_publisher(ros_context, tmp_path):
    ex = SingleThreadedExecutor(context=ros_context)
    node = rclpy.create_node("rec2", context=ros_context)
    ex.add_node(node)
    try:
        with BagWriter(tmp_path / "b") as writer:
            rec = Recorder(node, writer, ["joint_states"],
                           types={"joint_states": "sensor_msgs/msg/JointState"})
            assert rec.subscribed == {"/joint_states": "sensor_msgs/msg/JointState"}
            pub = node.create_publisher(JointState, "joint_states", 10)
            assert spin_until(ex, lambda: pub.get_subscription_count() > 0)
            for i in range(5):
                pub.publish(js(i))
            assert spin_until(ex, lambda: rec.counts["/joint_states"] == 5)
            rec.close(close_writer=False)
            assert not writer.closed
    finally:
        ex.shutdown()
        node.destroy_node()
    assert [m[3].header.stamp.sec for m in BagReader(tmp_path / "b").decoded()] == \
        [0, 1, 2, 3, 4]
