"""The monitor node in-process: real rclpy, private Context, real DDS on an isolated domain.

Expected values come from MarginModel for the same configuration (the core itself is verified
against finite differences / Pinocchio elsewhere); floats travel as float64 or as repr()
strings, so comparisons are exact.
"""
from __future__ import annotations

import math
import time

import pace
import pytest
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from singularity_monitor import resources
from singularity_monitor.core.margins import MarginModel, MarginSettings
from singularity_monitor.core.urdf import parse_urdf
from singularity_monitor.ros import qos
from singularity_monitor.ros.monitor import MonitorNode

pytestmark = pytest.mark.ros

BASE, TIP = "torso_lift_link", "l_gripper_tool_frame"
Q_OK = [0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1]
Q_SING = [0.3, 0.2, 0.5, -0.05, 0.4, -0.8, 0.1]
NAME = "mon"


@pytest.fixture(scope="module")
def urdf_text() -> str:
    return resources.pr2_urdf().read_text()


def core(urdf: str, q, **settings):
    return MarginModel(parse_urdf(urdf).chain(BASE, TIP), MarginSettings(**settings)).evaluate(q)


class Harness:
    """The monitor plus a test node publishing inputs and recording outputs."""

    def __init__(self, ctx, overrides):
        params = [Parameter("base_link", value=BASE), Parameter("tip_link", value=TIP),
                  Parameter("publish_period", value=0.2), Parameter("stale_timeout", value=0.5)]
        names = {p.name for p in overrides}
        params = [p for p in params if p.name not in names] + list(overrides)
        self.mon = MonitorNode(NAME, context=ctx, parameter_overrides=params)
        self.node = node = __import__("rclpy").create_node("monitor_test", context=ctx)
        self.diag: list[DiagnosticArray] = []
        self.lam: list[float] = []
        self.joint: list[JointState] = []
        self.geom: list[JointState] = []
        node.create_subscription(DiagnosticArray, "/diagnostics", self.diag.append, 50)
        node.create_subscription(Float64, f"/{NAME}/lambda_min",
                                 lambda m: self.lam.append(m.data), 100)
        node.create_subscription(JointState, f"/{NAME}/joint_margins", self.joint.append, 100)
        node.create_subscription(JointState, f"/{NAME}/geometry_margins", self.geom.append, 100)
        self.scalars: list[JointState] = []
        node.create_subscription(JointState, f"/{NAME}/scalars", self.scalars.append, 100)
        self.js = node.create_publisher(JointState, "joint_states", 100)
        self.js_be = node.create_publisher(
            JointState, "joint_states", QoSProfile(depth=100,
                                                   reliability=ReliabilityPolicy.BEST_EFFORT))
        self.urdf = node.create_publisher(String, "robot_description", qos.ROBOT_DESCRIPTION_QOS)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.mon)
        self.ex.add_node(node)
        self.stamp = 0
        self.wait(lambda: self.js.get_subscription_count() > 0
                  and self.node.count_publishers(f"/{NAME}/geometry_margins") > 0
                  and len(self.mon.get_publishers_info_by_topic("/diagnostics")) > 0
                  and self.joint_matched(), "discovery")

    def joint_matched(self) -> bool:
        return all(self.matched(t) for t in ("lambda_min", "joint_margins", "geometry_margins"))

    def matched(self, topic: str) -> bool:
        """The monitor's publisher of ~/topic has a subscription matched (public graph API)."""
        pubs = {p.topic_name: p for p in self.mon.publishers}
        return pubs[f"/{NAME}/{topic}"].get_subscription_count() > 0

    def wait(self, cond, what, timeout=10.0):
        timeout = pace.timeout(timeout)  # stated for a quiet machine
        end = time.monotonic() + timeout
        while not cond():
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for {what}")
            self.ex.spin_once(timeout_sec=0.02)

    def publish(self, names, positions, best_effort=False) -> Time:
        self.stamp += 1
        msg = JointState()
        msg.header.stamp = Time(sec=1000 + self.stamp, nanosec=self.stamp)
        msg.name, msg.position = list(names), [float(p) for p in positions]
        (self.js_be if best_effort else self.js).publish(msg)
        return msg.header.stamp

    def tick(self, names, positions, best_effort=False) -> JointState:
        """Publish and wait for the per-tick outputs carrying this message's stamp."""
        stamp = self.publish(names, positions, best_effort)
        self.wait(lambda: any(m.header.stamp == stamp for m in self.geom)
                  and any(m.header.stamp == stamp for m in self.joint), "a tick")
        return next(m for m in self.joint if m.header.stamp == stamp)

    def next_diag(self) -> dict[str, DiagnosticStatus]:
        n = len(self.diag)
        self.wait(lambda: len(self.diag) > n, "/diagnostics")
        return {s.name.split(": ", 1)[1]: s for s in self.diag[-1].status
                if s.name.startswith(f"{NAME}: ")}

    def diag_until(self, pred, what, timeout=5.0):
        timeout = pace.timeout(timeout)  # stated for a quiet machine
        end = time.monotonic() + timeout
        while True:
            st = self.next_diag()
            if pred(st):
                return st
            if time.monotonic() > end:
                raise AssertionError(f"timed out waiting for diagnostics with {what}: "
                                     f"{ {k: (v.level, v.message) for k, v in st.items()} }")

    def close(self):
        self.ex.shutdown()
        self.mon.destroy_node()
        self.node.destroy_node()


@pytest.fixture
def harness(ros_context, urdf_text, request):
    overrides = getattr(request, "param", None)
    h = Harness(ros_context, [Parameter("robot_description", value=urdf_text)]
                if overrides is None else overrides)
    yield h
    h.close()


def values(status: DiagnosticStatus) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def joint_names(urdf: str) -> list[str]:
    return parse_urdf(urdf).chain(BASE, TIP).names


def test_ticks_full_reordered_partial_best_effort(harness, urdf_text):
    n = joint_names(urdf_text)
    ref = core(urdf_text, Q_OK)
    order = [3, 0, 6, 1, 5, 2, 4]
    out = harness.tick([n[k] for k in order] + ["head_pan_joint"],
                       [Q_OK[k] for k in order] + [0.7])
    assert list(out.name) == n
    assert list(out.position) == list(ref.joint_margin)
    assert list(out.velocity) == list(ref.joint_dlambda)
    geom = next(m for m in harness.geom if m.header.stamp == out.header.stamp)
    assert list(geom.name) == [f"{a}/{x}" for a, x in ref.virtual_names]
    assert list(geom.position) == list(ref.virtual_margin)
    assert list(geom.velocity) == list(ref.virtual_dlambda)
    harness.wait(lambda: ref.lambda_min in harness.lam, "lambda_min")
    # a partial message from a best-effort publisher merges with the last positions
    q2 = list(Q_OK)
    q2[3] = -0.9
    out = harness.tick([n[3]], [q2[3]], best_effort=True)
    assert list(out.position) == list(core(urdf_text, q2).joint_margin)
    lam2 = core(urdf_text, q2).lambda_min
    st = harness.diag_until(lambda s: values(s["lambda_min"])["lambda_min"] == repr(lam2),
                            "the partial tick")
    v = values(st["lambda_min"])
    assert float(v["lambda_min"]) == core(urdf_text, q2).lambda_min
    assert st["lambda_min"].hardware_id == "pr2_left_arm"
    jm = values(st["joint margins"])
    ref2 = core(urdf_text, q2)
    assert [float(jm[j]) for j in n] == list(ref2.joint_margin)
    assert [float(jm[f"dlambda/{j}"]) for j in n] == list(ref2.joint_dlambda)


def test_dip_between_publishes_shows_in_window(harness, urdf_text):
    n = joint_names(urdf_text)
    sing = core(urdf_text, Q_SING).lambda_min
    harness.next_diag()  # a window boundary
    for q in (Q_OK, Q_SING, Q_OK):
        harness.tick(n, q)
    st = harness.diag_until(lambda s: values(s["lambda_min"])["window_min"] != ""
                            and float(values(s["lambda_min"])["window_min"]) == sing,
                            "the dip")
    assert st["lambda_min"].level == DiagnosticStatus.ERROR
    assert float(values(st["lambda_min"])["lambda_min"]) == core(urdf_text, Q_OK).lambda_min
    # the next windows have no singular tick
    harness.tick(n, Q_OK)
    st = harness.diag_until(lambda s: values(s["lambda_min"])["ticks"] != "0", "a tick")
    assert st["lambda_min"].level == DiagnosticStatus.OK


def test_bad_joint_states_stale_and_recovery(harness, urdf_text):
    n = joint_names(urdf_text)
    harness.diag_until(lambda s: s["inputs"].level == DiagnosticStatus.STALE, "STALE (never)")
    for names, pos, why in (([], [], "empty"),
                            (n, Q_OK[:3], "7 names but 3 positions"),
                            (n + [n[0]], Q_OK + [0.0], "duplicate"),
                            (n, [math.nan] + Q_OK[1:], "non-finite")):
        harness.publish(names, pos)
        st = harness.diag_until(lambda s, why=why: why in s["inputs"].message, why)
        assert not harness.joint  # never a number from a bad message
    harness.tick(n, Q_OK)
    st = harness.diag_until(lambda s: s["inputs"].level == DiagnosticStatus.OK, "recovery")
    assert st["lambda_min"].level in (DiagnosticStatus.OK, DiagnosticStatus.STALE)
    st = harness.diag_until(lambda s: s["inputs"].level == DiagnosticStatus.STALE, "STALE")
    assert "no complete joint_states for" in st["inputs"].message


@pytest.mark.parametrize("harness", [[Parameter("joint_uncertainty", value=10.0)]],
                         indirect=True)
def test_urdf_from_topic_swap_and_bad_urdf(harness, urdf_text):
    """robot_description parameter empty: the URDF comes from the latched topic."""
    n = joint_names(urdf_text)
    assert harness.mon.state.model is None
    harness.urdf.publish(String(data=urdf_text))
    harness.wait(lambda: harness.mon.state.model is not None, "model from topic")
    out = harness.tick(n, Q_OK)
    assert list(out.position) == list(core(urdf_text, Q_OK).joint_margin)
    st = harness.diag_until(lambda s: values(s["joint margins"]).get(n[0]), "margins")
    assert st["joint margins"].level == DiagnosticStatus.WARN  # 10 rad > every margin
    # a broken URDF: ERROR with the reason, the last valid model keeps serving
    harness.urdf.publish(String(data="<robot name='x'><link name='a'/>"))
    st = harness.diag_until(lambda s: s["inputs"].level == DiagnosticStatus.ERROR, "ERROR")
    assert "robot_description rejected" in st["inputs"].message
    out = harness.tick(n, Q_OK)
    assert list(out.position) == list(core(urdf_text, Q_OK).joint_margin)
    # a URDF without the chain's tip link
    harness.urdf.publish(String(data=urdf_text.replace(f'"{TIP}"', '"other_tip"')))
    st = harness.diag_until(lambda s: "other_tip" not in s["inputs"].message
                            and TIP in s["inputs"].message, "chain error")
    assert st["inputs"].level == DiagnosticStatus.ERROR
    # a swapped valid URDF (longer upper arm): the model is rebuilt, positions kept
    swapped = urdf_text.replace('<origin xyz="0.4 0 0"', '<origin xyz="0.45 0 0"', 1)
    assert swapped != urdf_text
    harness.urdf.publish(String(data=swapped))
    ref = core(swapped, Q_OK)
    assert ref.lambda_min != core(urdf_text, Q_OK).lambda_min
    harness.wait(lambda: harness.mon.state.model_error is None, "swap")
    out = harness.tick(n, Q_OK)
    assert list(out.position) == list(ref.joint_margin)
    st = harness.diag_until(lambda s: s["inputs"].level != DiagnosticStatus.ERROR, "recovery")


def test_parameters_validated_and_applied_live(harness, urdf_text):
    n = joint_names(urdf_text)
    mon = harness.mon
    for param, why in ((Parameter("tip_link", value="nope"), "nope"),
                       (Parameter("lambda_0", value=-1.0), "lambda_0"),
                       (Parameter("rows", value="xyz"), "rows"),
                       (Parameter("locations", value=["l_bogus_joint"]), "l_bogus_joint"),
                       (Parameter("joint_uncertainties", value=[0.1, 0.1]), "7"),
                       (Parameter("joint_uncertainties", value=[0.1] * 6 + [-1.0]), "0"),
                       (Parameter("exact_rate", value=-1.0), "exact_rate"),
                       (Parameter("robot_description", value="<robot"), "")):
        result = mon.set_parameters([param])[0]
        assert not result.successful and why in result.reason and result.reason
    assert mon.get_parameter("rows").value == "full"
    assert mon.set_parameters_atomically([
        Parameter("rows", value="translation"), Parameter("reference", value="end_effector"),
        Parameter("locations", value=["base", n[2]])]).successful
    ref = core(urdf_text, Q_OK, rows="translation", reference="end_effector",
               locations=("base", n[2]))
    out = harness.tick(n, Q_OK)
    assert list(out.position) == list(ref.joint_margin)
    harness.wait(lambda: len(harness.geom[-1].name) == 12, "new geometry names")
    geom = harness.geom[-1]
    assert list(geom.name) == [f"{a}/{x}" for a, x in ref.virtual_names]
    assert list(geom.position) == list(ref.virtual_margin)
    harness.wait(lambda: ref.lambda_min in harness.lam, "lambda_min")
    assert mon.set_parameters([Parameter("lambda_0", value=0.5)])[0].successful
    st = harness.diag_until(lambda s: values(s["lambda_min"])["lambda_0"] == "0.5",
                            "lambda_0 0.5")
    harness.tick(n, Q_OK)
    st = harness.diag_until(lambda s: values(s["lambda_min"])["ticks"] != "0", "a tick")
    assert st["lambda_min"].level == DiagnosticStatus.ERROR  # 0.025 < 0.5
    # one stated error per joint (a list, from `ros2 param set` or a params file)
    assert mon.set_parameters([Parameter("joint_uncertainties",
                                         value=[0.0, 0.0, 0.0, 0.02, 0.0, 0.0, 0.0])])[0].successful
    harness.wait(lambda: mon.state.model.certifier.weights[3] == 0.02, "the new weights")
    assert list(mon.state.model.certifier.weights[:7]) == [0, 0, 0, 0.02, 0, 0, 0]


def test_bad_parameter_override_is_one_clear_error(ros_context):
    with pytest.raises(ValueError, match="lambda_0"):
        MonitorNode("bad", context=ros_context,
                    parameter_overrides=[Parameter("lambda_0", value=-2.0)])


def test_a_large_urdf_is_parsed_outside_the_tick_lock(harness, urdf_text):
    """Before: the URDF was parsed and its model built while holding the lock the joint_states
    thread ticks under (a 7.4 MB URDF held it 0.73 s: every tick waited), and a URDF set as a
    parameter was parsed twice, the second time under the lock. Now only the swap is locked,
    on both paths (topic callback, parameter)."""
    import threading

    pad = "".join(f'<link name="pad_{i}"/>' for i in range(200_000))
    big = urdf_text.replace("</robot>", pad + "</robot>")
    swapped = big.replace('<origin xyz="0.4 0 0"', '<origin xyz="0.45 0 0"', 1)
    mon = harness.mon

    def longest_wait_for_the_lock(change) -> tuple[float, float]:
        worker = threading.Thread(target=change)
        t0 = time.monotonic()
        worker.start()
        longest = 0.0
        while worker.is_alive():
            asked = time.monotonic()
            with mon._lock:
                pass
            longest = max(longest, time.monotonic() - asked)
            time.sleep(0.001)
        worker.join()
        return longest, time.monotonic() - t0

    for change in (lambda: mon._on_robot_description(String(data=big)),
                   lambda: mon.set_parameters([Parameter("robot_description", value=swapped)])):
        before = mon.state.model
        longest, took = longest_wait_for_the_lock(change)
        assert mon.state.model is not before and mon.state.model_error is None
        assert took > 0.2, f"the change took only {took:.3f} s: nothing to measure"
        # before: held for nearly all of it; now for the swap only (a loaded machine may
        # delay the measuring thread itself, hence the relative bound)
        assert longest < max(0.1, took / 4), \
            f"the lock was held {longest:.3f} s of a {took:.3f} s change"
    assert mon.get_parameter("robot_description").value == swapped
    harness.tick(joint_names(urdf_text), Q_OK)  # and the node still ticks


def test_scalars_are_stamped_with_the_joint_states_stamp(harness, urdf_text):
    """~/scalars had no test: one tick's message carries the source joint_states stamp and
    the same lambda_min as ~/lambda_min (and as the core), plus the other tick fields."""
    n = joint_names(urdf_text)
    harness.wait(lambda: harness.node.count_publishers(f"/{NAME}/scalars") > 0, "scalars")
    harness.wait(lambda: harness.matched("scalars"), "match")
    stamp = harness.publish(n, Q_OK)
    harness.wait(lambda: any(m.header.stamp == stamp for m in harness.scalars), "~/scalars")
    msg = next(m for m in harness.scalars if m.header.stamp == stamp)
    values = dict(zip(msg.name, msg.position))
    ref = core(urdf_text, Q_OK)
    assert msg.name[0] == "lambda_min" and values["lambda_min"] == ref.lambda_min
    harness.wait(lambda: ref.lambda_min in harness.lam, "~/lambda_min")
    assert values["lambda_min"] in harness.lam
    assert set(msg.name) == {f.name for f in harness.mon.state.model.tick_fields}
