"""`python -m singularity_monitor record` (issue 11 item 4), as a user runs it: a separate
process recording what this test publishes over DDS, stopped with SIGTERM (or SIGINT); the bag
is read back with rosbags and the mcap library, independent readers, and holds every message
published while the recorder was subscribed."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pace
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from singularity_monitor import resources

pytestmark = pytest.mark.ros


def _start(*args) -> subprocess.Popen:
    repo = resources.share_dir()
    env = dict(os.environ, PYTHONPATH=str(repo), PYTHONUNBUFFERED="1")
    return subprocess.Popen([sys.executable, "-m", "singularity_monitor", "record", *args],
                            cwd=repo, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_record_until_a_signal_keeps_every_message(ros_context, tmp_path, sig):
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    from singularity_monitor.ros import qos

    out = tmp_path / "bag"
    proc = _start("-o", str(out))
    node = rclpy.create_node("record_test", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    latched = node.create_publisher(String, "robot_description", qos.ROBOT_DESCRIPTION_QOS)
    latched.publish(String(data=resources.pr2_urdf().read_text()))
    js = node.create_publisher(JointState, "joint_states", 1000)  # keeps all 300 until acked
    cfg = node.create_publisher(String, "/singularity_monitor/config", qos.ROBOT_DESCRIPTION_QOS)
    cfg.publish(String(data='{"singularity_monitor": 1}'))
    try:
        end = time.monotonic() + 60
        while not (js.get_subscription_count() and latched.get_subscription_count()
                   and cfg.get_subscription_count()):
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < end, "the recorder did not subscribe"
            ex.spin_once(timeout_sec=0.05)
        msg = JointState()
        msg.name = ["a", "b"]
        for k in range(300):  # a burst: most of it is still queued when the signal arrives
            msg.header.stamp.sec, msg.position = k, [float(k), 0.5]
            js.publish(msg)
        # at once: what is still queued or in flight at the signal must be taken (before,
        # the recorder closed the bag without it and a 1 s sleep here hid that)
        proc.send_signal(sig)
        stdout, stderr = proc.communicate(timeout=pace.timeout(30))
    finally:
        if proc.poll() is None:
            proc.kill()
        ex.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, stderr
    assert "Traceback" not in stderr and "recorded" in stdout
    from rosbags.typesys import Stores, get_typestore

    typestore = get_typestore(Stores.ROS2_JAZZY)
    counts: dict[str, int] = {}
    last_stamp = None
    with Reader(out) as reader:
        for conn, _t, raw in reader.messages():
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
            if conn.topic == "/joint_states":
                last_stamp = typestore.deserialize_cdr(raw, conn.msgtype).header.stamp.sec
    assert last_stamp == 299, "the last message published before the signal is not in the bag"
    assert counts == {"/joint_states": 300, "/robot_description": 1,
                      "/singularity_monitor/config": 1}
    with open(next(out.glob("*.mcap")), "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary.statistics.message_count == 302


def test_record_refuses_an_existing_bag_in_one_line(tmp_path):
    (tmp_path / "bag").mkdir()
    proc = _start("-o", str(tmp_path / "bag"))
    _out, err = proc.communicate(timeout=pace.timeout(60))
    assert proc.returncode == 2 and len(err.strip().splitlines()) == 1 and "exists" in err, err
