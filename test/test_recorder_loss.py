"""``record`` and ``replay`` report loss (issue 18 item 3), real rclpy and a real bag.

A publisher faster than the recorder can take: while the recorder's executor does not spin, a
burst of best-effort joint_states overflows its 1000-deep queue (the oldest are overwritten).
The publisher's stamps also jump three times (the source's own gaps). Checked against what was
published: the recorder's ``lost`` is exactly published - recorded, and the bag's ``loss.json``
says the same; replay's summary.json counts the gaps of the recorded stamps as an independent
scan of the bag (read with rosbags, the publisher's known period) finds them, with the same
largest step, and carries the recorder's count.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pace
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from singularity_monitor import resources
from singularity_monitor.core.urdf import load_urdf
from singularity_monitor.data import loss as L
from singularity_monitor.data.bag import BagWriter
from singularity_monitor.ros import qos as U
from singularity_monitor.ros.recorder import Recorder

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
PERIOD_NS = 1_000_000  # the publisher's stamps: 1 ms apart ...
JUMPS = {200: 10, 3000: 7, 3300: 25}  # ... but 10, 7 and 25 periods after these messages
BURST = 2500  # published while the recorder does not spin: > its queue's 1000


def spin_until(executor, cond, timeout=20.0) -> None:
    timeout = pace.timeout(timeout)
    end = time.monotonic() + timeout
    while not cond():
        assert time.monotonic() < end, "timed out"
        executor.spin_once(timeout_sec=0.01)


def settle(executor, count, quiet_s=1.0, timeout=60.0) -> None:
    timeout = pace.timeout(timeout)
    end = time.monotonic() + timeout
    last, since = count(), time.monotonic()
    while time.monotonic() - since < quiet_s:
        assert time.monotonic() < end, "still receiving"
        executor.spin_once(timeout_sec=0.01)
        if count() != last:
            last, since = count(), time.monotonic()


def test_record_and_replay_report_the_loss_of_a_publisher_too_fast(ros_context, tmp_path):
    names = load_urdf(resources.pr2_urdf()).chain("torso_lift_link",
                                                  "l_gripper_tool_frame").names
    pub_node = rclpy.create_node("fast_publisher", context=ros_context)
    rec_node = rclpy.create_node("recorder", context=ros_context)
    urdf = pub_node.create_publisher(String, "robot_description", U.ROBOT_DESCRIPTION_QOS)
    urdf.publish(String(data=resources.pr2_urdf().read_text()))
    js = pub_node.create_publisher(JointState, "joint_states", QoSProfile(
        depth=5000, reliability=ReliabilityPolicy.BEST_EFFORT))
    bag = tmp_path / "bag"
    recorder = Recorder(rec_node, BagWriter(bag), ["/joint_states", "/robot_description"])
    rec_ex, pub_ex = SingleThreadedExecutor(context=ros_context), \
        SingleThreadedExecutor(context=ros_context)
    rec_ex.add_node(rec_node)
    pub_ex.add_node(pub_node)
    msg = JointState()
    msg.name = list(names)
    published = [0]
    stamp = [10**9]

    def publish(n: int) -> None:
        for _ in range(n):
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp[0], 10**9)
            msg.position = list(0.1 * np.sin(np.arange(7) + published[0] * 1e-3))
            js.publish(msg)
            published[0] += 1
            stamp[0] += PERIOD_NS * JUMPS.get(published[0], 1)

    try:
        spin_until(rec_ex, lambda: "/joint_states" in recorder.subscribed
                   and "/robot_description" in recorder.subscribed and js.get_subscription_count())
        for _ in range(20):  # paced: every message is taken
            publish(25)
            settle(rec_ex, lambda: recorder.counts["/joint_states"], quiet_s=0.05)
        assert recorder.counts["/joint_states"] == published[0] == 500
        publish(BURST)  # nobody takes: the queue keeps the newest 1000
        settle(rec_ex, lambda: recorder.counts["/joint_states"])
        for _ in range(20):
            publish(25)
            settle(rec_ex, lambda: recorder.counts["/joint_states"], quiet_s=0.05)
        settle(rec_ex, lambda: recorder.counts["/joint_states"])
        loss = recorder.loss["/joint_states"]
    finally:
        recorder.close()
        rec_node.destroy_node()
        pub_node.destroy_node()
    recorded = loss["recorded"]
    assert recorded < published[0] - 1000, "the burst did not overflow the recorder's queue"
    assert loss["lost"] == published[0] - recorded
    assert L.read_sidecar(bag)["/joint_states"]["lost"] == loss["lost"]

    # an independent scan of the bag: rosbags' reader and the publisher's own period
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        stamps = []
        for conn, _t, raw in reader.messages(connections=conns):
            s = store.deserialize_cdr(raw, conn.msgtype).header.stamp
            stamps.append(s.sec * 10**9 + s.nanosec)
    steps = np.diff(np.array(stamps, dtype=np.int64))
    assert len(stamps) == recorded and (steps > 0).all()
    expected_gaps = int((steps > L.GAP_FACTOR * PERIOD_NS).sum())
    assert expected_gaps >= len(JUMPS) + 1  # the three jumps and the burst's hole
    assert loss["gaps"] == expected_gaps and loss["largest_dt_s"] == steps.max() * 1e-9

    out = tmp_path / "out"
    run = subprocess.run([sys.executable, "-m", "singularity_monitor", "replay", str(bag),
                          "--out", str(out), "--no-plots"], cwd=REPO, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0, run.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] == summary["messages"] == recorded
    assert summary["gaps"] == {"gaps": expected_gaps, "largest_dt_s": steps.max() * 1e-9,
                               "recorder_lost": published[0] - recorded}
    assert (f"{recorded} ticks from {recorded} messages, {expected_gaps} gaps (largest Δt "
            f"{steps.max() * 1e-9:.3g} s), {published[0] - recorded} lost before the bag"
            in run.stdout), run.stdout
