"""Several chains in one monitor (issue 20 §2): both PR2 arms on one joint_states.

Real rclpy nodes in a private Context; the expected lambda_min is Pinocchio's (test/robots.py),
not the package's. The package's PR2 URDF is the left arm alone: the full PR2 (both arms) is
example-robot-data's."""
from __future__ import annotations

import time

import numpy as np
import pace
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from robots import PR2_FULL, PinArm, pin_lambda_min
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from singularity_monitor.core.urdf import parse_urdf
from singularity_monitor.errors import ConfigError
from singularity_monitor.ros.monitor import MonitorNode

pytestmark = pytest.mark.ros

NAME = "mon2"
BASE = "torso_lift_link"
TIPS = {"left": "l_gripper_tool_frame", "right": "r_gripper_tool_frame"}
Q = {"left": [0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1],
     "right": [-0.4, 0.1, -0.6, -0.9, -0.3, -1.1, 0.2]}
TASKS = ("lambda_min", "joint margins", "geometry margins", "uncertainty box", "inputs")


@pytest.fixture(scope="module")
def urdf_text() -> str:
    return PR2_FULL.text()


def chain_params(urdf: str, **extra) -> list[Parameter]:
    params = [Parameter("robot_description", value=urdf),
              Parameter("chains", value=["left", "right"]),
              Parameter("base_link", value=BASE), Parameter("publish_period", value=0.2),
              Parameter("exact_rate", value=0.0), Parameter("joint_uncertainty", value=0.1)]
    params += [Parameter(f"{c}.tip_link", value=tip) for c, tip in TIPS.items()]
    return params + [Parameter(k.replace("__", "."), value=v) for k, v in extra.items()]


class Outputs:
    def __init__(self, ctx, mon):
        self.mon = mon
        self.node = node = __import__("rclpy").create_node("chains_test", context=ctx)
        self.lam = {c: [] for c in TIPS}
        self.joint = {c: [] for c in TIPS}
        self.diag: list[DiagnosticArray] = []
        for c in TIPS:
            node.create_subscription(Float64, f"/{NAME}/{c}/lambda_min",
                                     lambda m, c=c: self.lam[c].append(m.data), 100)
            node.create_subscription(JointState, f"/{NAME}/{c}/joint_margins",
                                     self.joint[c].append, 100)
        node.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, 50)
        self.js = node.create_publisher(JointState, "joint_states", 100)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(mon)
        self.ex.add_node(node)
        self.wait(lambda: self.js.get_subscription_count() > 0 and all(
            self.node.count_publishers(f"/{NAME}/{c}/joint_margins") > 0 for c in TIPS) and all(
            p.get_subscription_count() > 0 for p in mon.publishers
            if p.topic_name.endswith(("/joint_margins", "/lambda_min"))),
            "discovery")

    def wait(self, cond, what, timeout=10.0):
        end = time.monotonic() + pace.timeout(timeout)
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for {what}")
            self.ex.spin_once(timeout_sec=0.02)

    def close(self):
        self.ex.shutdown()
        self.mon.destroy_node()
        self.node.destroy_node()


def test_both_pr2_arms_at_once_match_pinocchio(ros_context, urdf_text):
    robot = parse_urdf(urdf_text)
    names = {c: list(robot.chain(BASE, tip).names) for c, tip in TIPS.items()}
    mon = MonitorNode(NAME, context=ros_context,
                      parameter_overrides=chain_params(urdf_text, lambda_0=0.02,
                                                       right__lambda_0=0.005))
    out = Outputs(ros_context, mon)
    try:
        assert [io.name for io in mon.chains] == ["left", "right"]
        msg = JointState()
        msg.header.stamp = Time(sec=7, nanosec=1)
        msg.name = names["left"] + names["right"] + ["torso_lift_joint"]  # one message, both
        msg.position = [float(x) for x in Q["left"] + Q["right"]] + [0.1]
        out.js.publish(msg)
        out.wait(lambda: all(out.lam[c] and out.joint[c] for c in TIPS), "both chains' ticks")
        for c, tip in TIPS.items():
            arm = PinArm(urdf_text, BASE, tip, names[c])
            want = pin_lambda_min(arm, np.array(Q[c]), "spatial", [0, 1, 2, 3, 4, 5])
            assert out.lam[c][-1] == pytest.approx(want, rel=1e-9, abs=1e-13), c
            assert list(out.joint[c][-1].name) == names[c]
            assert out.joint[c][-1].header.stamp == msg.header.stamp
        assert out.lam["left"][-1] != out.lam["right"][-1]  # two arms, two numbers

        def statuses():
            if not out.diag:
                return {}
            return {s.name: s for s in out.diag[-1].status}

        out.wait(lambda: all(f"{NAME}: {c} lambda_min" in statuses() and
                             dict((kv.key, kv.value) for kv in statuses()[
                                 f"{NAME}: {c} lambda_min"].values).get("ticks") == "1"
                             for c in TIPS), "per-chain statuses of the tick")
        st = statuses()
        assert set(st) == {f"{NAME}: {c} {t}" for c in TIPS for t in TASKS}
        for c in TIPS:
            lam = {kv.key: kv.value for kv in st[f"{NAME}: {c} lambda_min"].values}
            assert float(lam["lambda_min"]) == out.lam[c][-1]
            assert st[f"{NAME}: {c} inputs"].level == b"\x00", st[f"{NAME}: {c} inputs"].message
            joints = {kv.key for kv in st[f"{NAME}: {c} joint margins"].values}
            assert set(names[c]) <= joints
        # the chain's own lambda_0, else the top-level one
        assert {kv.key: kv.value for kv in st[f"{NAME}: left lambda_min"].values}[
            "lambda_0"] == "0.02"
        assert {kv.key: kv.value for kv in st[f"{NAME}: right lambda_min"].values}[
            "lambda_0"] == "0.005"
    finally:
        out.close()


def test_a_bad_chain_is_refused_with_one_line_naming_it(ros_context, urdf_text):
    bad = chain_params(urdf_text)
    bad[-1] = Parameter("right.tip_link", value="r_no_such_frame")
    with pytest.raises(ConfigError) as err:
        MonitorNode(NAME, context=ros_context, parameter_overrides=bad)
    text = str(err.value)
    assert "\n" not in text and text.startswith("chain 'right': ") and "r_no_such_frame" in text
    unset = [p for p in chain_params(urdf_text) if p.name != "left.tip_link"]
    with pytest.raises(ConfigError, match=r"^chain 'left': set left.base_link and "
                                          r"left.tip_link$"):
        MonitorNode(NAME, context=ros_context, parameter_overrides=unset)
    with pytest.raises(ConfigError, match="chains: 'a b' is not a chain name"):
        MonitorNode(NAME, context=ros_context,
                    parameter_overrides=[Parameter("chains", value=["a b"])])


def test_chain_parameters_change_at_run_time_and_bad_ones_are_refused(ros_context, urdf_text):
    mon = MonitorNode(NAME, context=ros_context, parameter_overrides=chain_params(urdf_text))
    try:
        r = mon.set_parameters([Parameter("right.tip_link", value="nowhere")])[0]
        assert not r.successful and r.reason.startswith("chain 'right': ") and "\n" not in r.reason
        r = mon.set_parameters([Parameter("chains", value=["left"])])[0]
        assert not r.successful and "restart" in r.reason
        right = mon.chains[1].state
        assert right.model.chain.tip_link == "r_gripper_tool_frame"
        r = mon.set_parameters([Parameter("right.tip_link", value="r_wrist_roll_link")])[0]
        assert r.successful, r.reason
        assert right.model.chain.tip_link == "r_wrist_roll_link"
        assert mon.chains[0].state.model.chain.tip_link == "l_gripper_tool_frame"
        r = mon.set_parameters([Parameter("lambda_0", value=0.03)])[0]  # top level: both
        assert r.successful and all(io.state.model.settings.lambda_0 == 0.03 for io in mon.chains)
    finally:
        mon.destroy_node()


def test_the_example_params_file_starts_both_arms(urdf_text):
    """config/pr2_both_arms.yaml through rcl's own params-file parser (nested chain keys)."""
    import rclpy
    from paths import REPO

    from singularity_monitor.live.chains import chain_configs_from_params

    path = REPO / "config" / "pr2_both_arms.yaml"
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["--ros-args", "--params-file", str(path)])
    try:
        mon = MonitorNode(NAME, context=ctx, parameter_overrides=[
            Parameter("robot_description", value=urdf_text)])
        try:
            got = {io.name: (io.state.model.chain.base_link, io.state.model.chain.tip_link,
                             io.state.model.settings.uncertainty.translation)
                   for io in mon.chains}
        finally:
            mon.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    want = {c: (BASE, tip, 0.1) for c, tip in TIPS.items()}
    assert got == want
    import yaml
    offline = chain_configs_from_params(yaml.safe_load(path.read_text())["/**"]["ros__parameters"])
    assert {c: (k.base_link, k.tip_link, k.translation_uncertainty)
            for c, k in offline.items()} == want
