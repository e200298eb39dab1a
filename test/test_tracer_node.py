"""Tracer node in-process (private Context): joint_offsets, the latched URDF, parameter
refusal, and the reference bag's joint_states read with rosbags (an independent reader)."""
from __future__ import annotations

import time
import xml.etree.ElementTree as ET

import numpy as np
import pace
import pytest
from paths import REPO

pytestmark = pytest.mark.ros

OFFSETS = [0.0, 0.0, 0.0, 0.1, 0.0, -0.05, 0.2]


def _spin_until(executor, cond, timeout=10.0):
    timeout = pace.timeout(timeout)  # stated for a quiet machine
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        executor.spin_once(timeout_sec=0.01)
    return cond()


def test_joint_offsets_are_carried_exactly(ros_context):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from singularity_monitor.ros.tracer import TracerNode

    plain = TracerNode(context=ros_context, namespace="/plain", start_timer=False)
    offset = TracerNode(context=ros_context, namespace="/offset", start_timer=False,
                        parameter_overrides=[Parameter("joint_offsets", value=OFFSETS)])
    probe = __import__("rclpy").create_node("probe", context=ros_context)
    got = {"/plain": [], "/offset": []}
    urdf = []
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
    for ns in got:
        probe.create_subscription(JointState, f"{ns}/joint_states",
                                  lambda m, ns=ns: got[ns].append(m), qos)
    probe.create_subscription(String, "/plain/robot_description", urdf.append,
                              QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                         durability=DurabilityPolicy.TRANSIENT_LOCAL))
    ex = SingleThreadedExecutor(context=ros_context)
    for n in (plain, offset, probe):
        ex.add_node(n)
    try:
        assert _spin_until(ex, lambda: all(
            p.get_subscription_count() >= 1 for node in (plain, offset) for p in node.publishers
            if p.topic_name.endswith("/joint_states")))
        steps = 25
        for _ in range(steps):
            plain.step()
            offset.step()
        assert _spin_until(ex, lambda: all(len(v) == steps for v in got.values()) and urdf)
        # The latched URDF (published before the probe existed) is the package's PR2 arm.
        assert ET.fromstring(urdf[0].data).get("name") == "pr2_left_arm"
        names = plain.chain.names
        for a, b in zip(got["/plain"], got["/offset"]):
            assert list(a.name) == names and list(b.name) == names
            # Bit-exact: the offset node publishes theta + offsets, the plain one theta.
            assert list(b.position) == list(np.array(a.position) + np.array(OFFSETS))
            assert list(b.velocity) == list(a.velocity)
            assert (a.header.stamp.sec, a.header.stamp.nanosec) != (0, 0)
        # Positions equal the tracer's internal state plus offsets.
        assert list(got["/offset"][-1].position) == list(offset.tracer.theta + np.array(OFFSETS))
        # Stamps advance by exactly 1/rate of simulated time.
        t = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in got["/plain"]]
        assert all(abs(d - 10**9 / plain.rate) <= 1 for d in np.diff(t))
    finally:
        for n in (plain, offset, probe):
            n.destroy_node()


def test_bad_parameters_are_refused(ros_context):
    from rclpy.parameter import Parameter

    from singularity_monitor.ros.tracer import TracerNode

    cases = [("rate", 0.0, "rate"), ("joint_offsets", [0.1, 0.2], "joint_offsets"),
             ("harmonics", [1, 2], "harmonics"), ("tip_link", "nope", "nope"),
             ("start_positions", [9.0] * 7, "joint limits"), ("amplitude", "x", "amplitude")]
    for name, value, match in cases:
        with pytest.raises(ValueError, match=match):
            TracerNode(context=ros_context, start_timer=False,
                       parameter_overrides=[Parameter(name, value=value)])
    node = TracerNode(context=ros_context, start_timer=False)
    try:
        result = node.set_parameters([Parameter("gain", value=5.0)])[0]
        assert not result.successful and "start-up" in result.reason
    finally:
        node.destroy_node()


def test_timer_runs_duration_and_records(ros_context, tmp_path):
    """rate 200 Hz for 0.25 s of simulated time, recorded with the Recorder: every published
    message is in the bag (counted with rosbags)."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rosbags.rosbag2 import Reader

    from singularity_monitor.ros.tracer import TracerNode

    out = tmp_path / "bag"
    node = TracerNode(context=ros_context, parameter_overrides=[
        Parameter("rate", value=200.0), Parameter("duration", value=0.25),
        Parameter("record", value=str(out))])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        assert _spin_until(ex, lambda: node.done, 10.0)
        assert _spin_until(ex, node.recorded_all, 5.0)
    finally:
        node.close()
        node.destroy_node()
    assert node.published["joint_states"] == 50
    with Reader(out) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
    assert counts == {"/joint_states": 50, "/tracer/target": 50, "/robot_description": 1}


def test_record_topics_is_configurable_and_records_the_monitor(ros_context, tmp_path):
    """The default record_topics picks up a monitor started beside the tracer; a custom list
    records only what it names."""
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rosbags.rosbag2 import Reader

    from singularity_monitor import resources
    from singularity_monitor.ros.monitor import MonitorNode
    from singularity_monitor.ros.tracer import TracerNode

    d = resources.pr2_defaults()
    monitor = MonitorNode(context=ros_context, parameter_overrides=[
        Parameter("base_link", value=d["base_link"]), Parameter("tip_link", value=d["tip_link"])])
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(monitor)
    bags = {}
    try:
        for label, extra in (("default", []),
                             ("custom", [Parameter("record_topics", value=["joint_states"])])):
            out = tmp_path / label
            node = TracerNode(f"tracer_{label}", context=ros_context, parameter_overrides=[
                Parameter("rate", value=100.0), Parameter("duration", value=0.2),
                Parameter("record", value=str(out)), *extra])
            ex.add_node(node)
            try:
                if label == "default":  # the monitor's topics are subscribed once discovered
                    assert _spin_until(ex, lambda node=node: not node.recorder.pending, 5.0)
                assert _spin_until(ex, lambda node=node: node.done, 10.0)
                assert _spin_until(ex, node.recorded_all, 5.0)
                _spin_until(ex, lambda: False, 0.3)  # let the last per-tick messages arrive
            finally:
                node.close()
                ex.remove_node(node)
                node.destroy_node()
            with Reader(out) as reader:
                bags[label] = {c.topic: c.msgcount for c in reader.connections}
    finally:
        monitor.destroy_node()
    assert bags["custom"] == {"/joint_states": 20}
    default = bags["default"]
    assert default["/joint_states"] == 20 and default["/tracer_default/target"] == 20
    # the monitor ticked on the tracer's joint_states and its outputs are in the same bag
    for topic in ("lambda_min", "joint_margins", "geometry_margins"):
        assert default[f"/singularity_monitor/{topic}"] >= 1, topic


def test_reference_bag_respects_joint_limits():
    """Every joint_states message of the committed reference bag is within the URDF limits
    (limits parsed here from the URDF, messages decoded with rosbags)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    root = ET.parse(REPO / "urdf" / "pr2_left_arm.urdf").getroot()
    limits = {}
    for j in root.iter("joint"):
        lim = j.find("limit")
        if j.get("type") == "revolute" and lim is not None:
            limits[j.get("name")] = (float(lim.get("lower")), float(lim.get("upper")))
    assert len(limits) == 5
    count = 0
    with AnyReader([REPO / "bags" / "reference"],
                   default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        for conn, _, raw in reader.messages(connections=conns):
            msg = reader.deserialize(raw, conn.msgtype)
            for name, pos in zip(msg.name, msg.position):
                if name in limits:
                    lo, hi = limits[name]
                    assert lo <= pos <= hi, (name, pos)
            count += 1
    assert count >= 1000


def test_the_tracers_default_recording_names_the_monitors_topics():
    """The monitor's topic list lives in ros/topics.py; the tracer's default record_topics
    (core/tracer_config.py, config/tracer.yaml) repeats it and must not drift from it."""
    import yaml

    from singularity_monitor import resources
    from singularity_monitor.core.tracer_config import DEFAULT_RECORD_TOPICS
    from singularity_monitor.ros.recorder import DEFAULT_TOPICS
    from singularity_monitor.ros.topics import DEFAULT_RECORDED, monitor_topics

    ours = ("joint_states", "robot_description", "~/target")
    assert DEFAULT_RECORD_TOPICS == (*ours, "/diagnostics", *monitor_topics())
    doc = yaml.safe_load((resources.share_dir() / "config" / "tracer.yaml").read_text())
    assert tuple(doc["/**"]["ros__parameters"]["record_topics"]) == DEFAULT_RECORD_TOPICS
    assert DEFAULT_TOPICS == DEFAULT_RECORDED == ("joint_states", "robot_description",
                                                  "/diagnostics", *monitor_topics())
