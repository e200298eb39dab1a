"""The monitor as a user runs it: a separate process with a params file, talked to over DDS.

The child gets this test's environment (its private ROS_DOMAIN_ID, localhost discovery), the
URDF comes from the latched robot_description topic published here, and SIGINT stops it with
exit code 0 and no traceback.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pace
import pytest
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from paths import REPO
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from singularity_monitor import resources
from singularity_monitor.core.margins import MarginModel
from singularity_monitor.core.urdf import parse_urdf
from singularity_monitor.ros import qos

pytestmark = pytest.mark.ros

Q = [0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1]


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    return env


def _start(*ros_args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "singularity_monitor", "monitor", "--ros-args",
                             *ros_args], cwd=REPO, env=_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)


def test_params_file_process_over_dds_and_sigint(ros_context):
    urdf = resources.pr2_urdf().read_text()
    proc = _start("--params-file", str(REPO / "config" / "monitor.yaml"),
                  "-p", "publish_period:=0.2")
    node = rclpy.create_node("process_test", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    try:
        diags: list[DiagnosticArray] = []
        node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 50)
        latched = node.create_publisher(String, "robot_description", qos.ROBOT_DESCRIPTION_QOS)
        latched.publish(String(data=urdf))
        js = node.create_publisher(JointState, "joint_states", 10)
        margins: list[JointState] = []
        node.create_subscription(JointState, "/singularity_monitor/joint_margins",
                                 margins.append, 10)

        def spin_until(cond, what, timeout=30.0):
            timeout = pace.timeout(timeout)  # stated for a quiet machine
            end = time.monotonic() + timeout
            while not cond():
                assert proc.poll() is None, f"monitor exited: {proc.communicate()[1]}"
                assert time.monotonic() < end, f"timed out waiting for {what}"
                ex.spin_once(timeout_sec=0.05)

        spin_until(lambda: js.get_subscription_count() > 0 and latched.get_subscription_count()
                   > 0 and node.count_publishers("/singularity_monitor/joint_margins") > 0,
                   "the monitor process to be discovered")
        chain = parse_urdf(urdf).chain("torso_lift_link", "l_gripper_tool_frame")
        ref = MarginModel(chain).evaluate(Q)  # lambda_0 0.01, spatial, full, all: the yaml's

        def send():
            msg = JointState()
            msg.header.stamp = Time(sec=42, nanosec=7)
            msg.name, msg.position = chain.names, Q
            js.publish(msg)

        def got_tick():
            if not margins:
                send()
            return bool(margins)

        spin_until(got_tick, "a tick")
        assert margins[0].header.stamp == Time(sec=42, nanosec=7)
        assert list(margins[0].position) == list(ref.joint_margin)

        def status():
            for arr in diags[::-1]:
                st = {s.name: s for s in arr.status}
                lam = st.get("singularity_monitor: lambda_min")
                if lam is not None and {k.key: k.value for k in lam.values}["ticks"] != "0":
                    return st
            return None

        spin_until(lambda: status() is not None, "diagnostics with a tick")
        st = status()
        lam = {k.key: k.value for k in st["singularity_monitor: lambda_min"].values}
        assert float(lam["lambda_min"]) == ref.lambda_min
        assert st["singularity_monitor: lambda_min"].hardware_id == "pr2_left_arm"
        jm = st["singularity_monitor: joint margins"]
        # yaml: joint_uncertainty 0.1 rad; WARN exactly when a first-order margin or a
        # certified radius (the core's, verified by Monte Carlo in test_certified) is below it
        below = any(m < 0.1 for m in ref.joint_margin) or \
            any(c < 0.1 for c in ref["certified"][:chain.n])
        assert jm.level == (DiagnosticStatus.WARN if below else DiagnosticStatus.OK)
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            out, err = proc.communicate(timeout=pace.timeout(20))
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        ex.shutdown()
        node.destroy_node()
    assert proc.returncode == 0, err
    assert "Traceback" not in err and "Traceback" not in out


@pytest.mark.parametrize("args, why", [
    (["-p", "lambda_0:=-1.0"], "lambda_0"),
    (["-p", "publish_period:=fast"], "publish_period"),
])
def test_bad_parameter_exits_2_with_one_line(args, why):
    proc = _start(*args)
    out, err = proc.communicate(timeout=pace.timeout(60))
    assert proc.returncode == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and why in lines[0] and "Traceback" not in err, err
