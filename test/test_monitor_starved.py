"""The newest pose first on a starved CPU (issue 18): the monitor command as a process, 1 kHz
joint_states, two busy processes at the same priority on the two cores.

Before the batched ticks the node worked through its 1000-deep queue one message at a time
and fell seconds behind; now the age of the pose behind the newest ``~/scalars`` (the stamped
per-tick message published with ``~/lambda_min``) stays well under a second, and every message
published is a tick, a skipped state or a lost one, each counted in the ``inputs`` status.
The bound checked here (1 s at p99) is the issue's "lag grows past 1 s" of the old node, not
the 100 ms target: that figure is the benchmark's (bench/bench_monitor.py --starve 2).
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from singularity_monitor import resources
from singularity_monitor.core.urdf import load_urdf
from singularity_monitor.ros import qos

pytestmark = [pytest.mark.ros, pytest.mark.slow]

REPO = Path(__file__).resolve().parents[1]
RATE_HZ = 1000.0
SECONDS = 20.0


def test_newest_pose_within_a_second_on_a_starved_cpu(ros_context):
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen([sys.executable, "-m", "singularity_monitor", "monitor",
                             "--ros-args", "--params-file", str(REPO / "config" / "monitor.yaml")],
                            cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    busy: list[subprocess.Popen] = []
    node = rclpy.create_node("starved_publisher", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    newest = [0]
    windows: list[dict[str, str]] = []

    def on_scalars(msg: JointState) -> None:
        newest[0] = max(newest[0], msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)

    def on_diag(arr: DiagnosticArray) -> None:
        windows.extend({"name": s.name, **{k.key: k.value for k in s.values}}
                       for s in arr.status if s.name == "singularity_monitor: inputs")

    node.create_subscription(JointState, "/singularity_monitor/scalars", on_scalars,
                             qos.TICK_QOS)
    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    urdf = node.create_publisher(String, "robot_description", qos.ROBOT_DESCRIPTION_QOS)
    urdf.publish(String(data=resources.pr2_urdf().read_text()))
    js = node.create_publisher(JointState, "joint_states", qos.TICK_QOS)
    stop = threading.Event()

    def spin() -> None:
        while not stop.is_set():
            try:
                ex.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - the context is going away
                return

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    msg = JointState()
    msg.name = list(load_urdf(resources.pr2_urdf()).chain(
        "torso_lift_link", "l_gripper_tool_frame").names)
    published = 0

    def publish(k: int) -> None:
        msg.position = (0.3 + 0.3 * np.sin(0.5e-3 * k + np.arange(7))).tolist()
        ns = time.time_ns()
        msg.header.stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
        js.publish(msg)

    try:
        end = time.monotonic() + 300  # a cold numba cache compiles for minutes
        while not any(w["model"] for w in windows):  # the node is up and has the URDF: from
            assert proc.poll() is None and time.monotonic() < end, "monitor did not come up"
            time.sleep(0.05)  # here on every message published is a tick (or counted)
        while not newest[0]:
            assert proc.poll() is None and time.monotonic() < end, "monitor did not come up"
            publish(published)
            published += 1
            time.sleep(0.05)
        busy = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(2)]
        ages = []
        k, t0 = 0, time.monotonic()
        next_age = t0 + 1.0  # the first second: the busy processes start
        while (now := time.monotonic()) - t0 < SECONDS:
            target = t0 + k / RATE_HZ
            if target > now:
                time.sleep(target - now)
            publish(published)
            published += 1
            k += 1
            if now >= next_age:
                ages.append((time.time_ns() - newest[0]) * 1e-9)
                next_age = now + 0.01
    finally:
        for p in busy:
            p.kill()
            p.wait()
    try:
        deadline = time.monotonic() + 30  # the node catches up; two windows without input
        while time.monotonic() < deadline and not (
                len(windows) >= 2 and all(w["messages"] == "0" for w in windows[-2:])):
            time.sleep(0.1)
        last = windows[-1]
        ticks = int(last["ticks_total"])
        skipped = sum(int(w.get("skipped", 0)) for w in windows)
        lost = sum(int(w["lost"]) for w in windows)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        stop.set()
        spinner.join(timeout=5)
        node.destroy_node()
    p99 = float(np.percentile(ages, 99))
    assert p99 < 1.0, f"newest ~/scalars pose {p99:.3f} s old at p99 (max {max(ages):.3f} s)"
    assert ticks + skipped + lost == published, (ticks, skipped, lost, published)
