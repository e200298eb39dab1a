"""The live monitor against hostile or failing input (issue 10 items 1, 3, 8-11): every case
is a reproduction of a failure seen before the fix; each test fails on the old code.

ROS-free cases drive MonitorState with serialised messages (rclpy's serializer builds them);
node cases run the real MonitorNode on an isolated domain (test_monitor_node's Harness).
"""
from __future__ import annotations

import struct

import pytest
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState

from singularity_monitor import resources
from singularity_monitor.live import diagnostics
from singularity_monitor.live.monitor_config import MonitorConfig
from singularity_monitor.live.monitor_state import MonitorState

pytestmark = [pytest.mark.ros, pytest.mark.slow]

BASE, TIP = "torso_lift_link", "l_gripper_tool_frame"
PR2 = ["l_shoulder_pan_joint", "l_shoulder_lift_joint", "l_upper_arm_roll_joint",
       "l_elbow_flex_joint", "l_forearm_roll_joint", "l_wrist_flex_joint", "l_wrist_roll_joint"]
Q_OK = [0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1]


def _msg(names, positions, sec=5, nsec=0) -> bytes:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
    m.name, m.position = list(names), [float(p) for p in positions]
    return serialize_message(m)


@pytest.fixture
def state() -> MonitorState:
    s = MonitorState(MonitorConfig(base_link=BASE, tip_link=TIP))
    assert s.set_robot_description(resources.pr2_urdf().read_text()) is None
    return s


def _decode_with_rclpy(raw: bytes):
    from rclpy.serialization import deserialize_message

    m = deserialize_message(raw, JointState)
    return m.name, m.position


def _inputs(state: MonitorState) -> diagnostics.Status:
    return {s.name: s for s in state.take_statuses(now=0.5)}["singularity_monitor: inputs"]


# -- 1: name floods ------------------------------------------------------------------------

def test_a_never_repeating_extra_name_keeps_memory_bounded(state):
    """Before: JointStateMerger.extra and the name caches grew by one entry per message."""
    for k in range(3000):
        assert state.on_raw_joint_state(_msg(PR2 + [f"extra_{k}"], Q_OK + [0.0]), 0.0) is not None
    merger = state._merger
    assert len(merger.extra) <= 256 and len(merger.cache.names) <= 64
    assert len(state._name_cache.names) <= 65
    assert merger._maps_used <= 64 * 9  # the maps of the remembered lists only


def test_a_huge_name_list_is_refused_without_reading_it(state):
    """Before: each new 10,000-name list cost 35-150 ms (parsed, then every list's map
    rebuilt); a flood stalled good messages for a minute while diagnostics said OK."""
    flood = _msg([f"x{i}" for i in range(10_000)], [0.0] * 10_000)
    for _ in range(50):
        assert state.on_raw_joint_state(flood, 0.0) is None
    assert "over the limit" in state.rejected
    assert state.on_raw_joint_state(_msg(PR2, Q_OK), 0.0) is not None  # the good one ticks
    status = _inputs(state)
    assert status.level == diagnostics.WARN and "50 joint_states rejected" in status.message
    assert "10000 joint names, over the limit of 1024" in status.message


def test_a_flood_does_not_delay_a_good_message_through_the_node(ros_context):
    """300 new 10,000-name lists, then a good message: its margins are published within a
    few seconds (before: ~1 min), and the inputs status shows the flood."""
    from rclpy.parameter import Parameter
    from test_monitor_node import Harness

    h = Harness(ros_context, [Parameter("robot_description",
                                        value=resources.pr2_urdf().read_text())])
    try:
        h.publish(PR2, Q_OK)
        flood = JointState()
        for k in range(300):
            flood.name = [f"f{k}_{i}" for i in range(10_000)]
            flood.position = [0.0] * 10_000
            h.js.publish(flood)
        h.tick(PR2, [q + 0.01 for q in Q_OK])  # raises after 10 s without its tick

        def flood_reported():
            return [s for a in h.diag for s in a.status
                    if s.name == "mon: inputs" and "over the limit" in s.message]
        h.wait(flood_reported, "the flood on the inputs status")
        assert all(s.level in (bytes([diagnostics.WARN]), bytes([diagnostics.STALE]))
                   for s in flood_reported())
    finally:
        h.close()


# -- 8: undecodable messages ---------------------------------------------------------------

@pytest.mark.parametrize("label, raw", [
    ("half a message", _msg(PR2, Q_OK)[: len(_msg(PR2, Q_OK)) // 2]),
    ("a name count of 2^31", _msg(PR2, Q_OK)[:20] + struct.pack("<I", 2 ** 31) + bytes(40)),
    ("a wrong endianness flag", b"\x00\x00" + _msg(PR2, Q_OK)[2:]),
    ("three garbage bytes", b"\x07\x08\x09"),
])
def test_undecodable_messages_warn_with_the_reason(state, label, raw):
    """Before: no tick, a throttled log line, and the inputs status stayed OK."""
    assert state.on_raw_joint_state(raw, 0.0, fallback=_decode_with_rclpy) is None
    status = _inputs(state)
    assert status.level == diagnostics.WARN, label
    assert status.value("undecodable") == "1" or "over the limit" in status.message, label


# -- 9: bounded, escaped text --------------------------------------------------------------

def test_statuses_stay_short_whatever_the_names(state):
    """Before: 100 messages with 1,000 duplicated names made one status 567,164 characters.
    Each message has a chain joint (else it is skipped unread) and stays within MAX_NAMES
    (else it is refused before a name is read), so the duplicate-names reason is built."""
    from singularity_monitor.data.joint_state_cdr import MAX_NAMES

    for k in range(100):  # a chain joint, 500 names each twice, different in every message
        names = [PR2[0]] + [f"d{k}_{i}" for i in range(500)] * 2
        assert len(names) <= MAX_NAMES
        assert state.on_raw_joint_state(_msg(names, [0.0] * len(names)), 0.0) is None
        assert state.rejected.startswith("duplicate joint name(s)")
        assert len(state.rejected) < 400
    statuses = state.take_statuses(now=0.5)
    inputs = next(s for s in statuses if s.name.endswith(": inputs"))
    assert "joint_states rejected: duplicate joint name(s) d0_0" in inputs.message
    assert "more rejected for other reasons" in inputs.message
    assert all(len(s.message) < 4000 for s in statuses)
    assert all(sum(len(k) + len(v) for k, v in s.values) < 20000 for s in statuses)


def test_control_characters_never_reach_a_status(state):
    """A name with a newline and an ANSI escape (a publisher faking log lines)."""
    evil = "l_elbow_flex_joint\n[ERROR] [fake]: \x1b[31mpwned\x1b[0m"
    state.on_raw_joint_state(_msg(PR2 + [evil, evil], Q_OK + [0.0, 0.0]), 0.0)
    for s in state.take_statuses(now=0.5):
        text = s.message + "".join(k + v for k, v in s.values) + s.hardware_id
        assert "\n" not in text and "\x1b" not in text
    assert "\\n" in state.rejected and "\\x1b" in state.rejected


def test_a_robot_name_with_control_characters_reaches_no_status_raw():
    """Before: only the inputs status cleaned hardware_id; the other four carried the URDF's
    robot name as is (a newline faking a log line, a C1 CSI colouring a terminal)."""
    import re

    urdf = re.sub(r'<robot name="[^"]*"', '<robot name="pr2&#10;[ERROR] fake&#x9b;31m"',
                  resources.pr2_urdf().read_text(), count=1)
    s = MonitorState(MonitorConfig(base_link=BASE, tip_link=TIP, exact_rate=0.0))
    assert s.set_robot_description(urdf) is None
    assert s.on_raw_joint_state(_msg(PR2, Q_OK), 0.0) is not None
    statuses = s.take_statuses(now=0.5)
    assert len(statuses) == 5
    for st in statuses:
        assert st.hardware_id == "pr2\\n[ERROR] fake\\x9b31m", st.name
    assert "\n" not in (s.config_document() or "")  # JSON escapes it: the exact name is kept
    assert s.set_robot_description("<robot") is not None  # the kept model's name, clean
    assert "\n" not in s.model_error and "\x9b" not in s.model_error


# -- 10: loss and lag are counted ----------------------------------------------------------

def test_sequence_gaps_of_the_one_publisher_count_as_lost(state):
    state.health.publishers = 1
    for seq in (1, 2, 3, 10, 11):
        state.on_raw_joint_state(_msg(PR2, Q_OK), 0.0, seq=seq)
    status = _inputs(state)
    assert status.level == diagnostics.WARN and status.value("lost") == "6"
    assert "6 joint_states lost" in status.message


def test_messages_that_are_no_tick_are_no_gap_in_the_sequence(state):
    """Before: the sequence number and lag were tracked only for decoded messages with a
    chain joint, so one publisher alternating arm and gripper messages reported '4
    joint_states lost' of 10, and an undecodable, a refused or a gripper-only message was
    counted again as lost (and its lag never seen)."""
    state.health.publishers = 1
    for seq in range(1, 11):  # one publisher: arm, gripper, arm, gripper, ...
        raw = _msg(PR2, Q_OK) if seq % 2 else _msg(["r_gripper_joint"], [0.0])
        state.on_raw_joint_state(raw, 0.0, seq=seq)
    status = _inputs(state)
    assert status.value("lost") == "0" and status.value("no_chain_joint") == "5"
    assert status.level == diagnostics.OK, status.message
    flood = _msg([f"x{i}" for i in range(2000)], [0.0] * 2000)  # refused before decoding
    for seq, raw in ((11, _msg(PR2, Q_OK)), (12, b"\x07\x08\x09"), (13, flood),
                     (14, _msg(["r_gripper_joint"], [0.0])), (15, _msg(PR2, Q_OK))):
        state.on_raw_joint_state(raw, 0.0, seq=seq, fallback=_decode_with_rclpy,
                                 lag_s=3.0 if seq == 14 else 0.001)
    status = _inputs(state)
    assert status.value("lost") == "0", status.message
    assert status.value("undecodable") == "1" and status.value("messages") == "5"
    assert status.value("lag_max_s") == "3.0"


def test_the_rejection_reason_is_that_of_the_latest_message(state):
    """Before: a message without a chain joint (or refused before decoding) left the reason
    of an earlier rejected message in ``rejected``, and the node logged it again."""
    state.on_raw_joint_state(_msg(PR2 + [PR2[0]], Q_OK + [0.0]), 0.0)
    assert state.rejected.startswith("duplicate joint name(s)")
    assert state.on_raw_joint_state(_msg(["r_gripper_joint"], [0.0]), 0.0) is None
    assert state.rejected is None
    state.on_raw_joint_state(_msg(PR2 + [PR2[0]], Q_OK + [0.0]), 0.0)
    assert state.on_raw_joint_state(_msg(PR2, Q_OK), 0.0) is not None
    assert state.rejected is None


def test_with_several_publishers_gaps_are_not_guessed(state):
    state.health.publishers = 2
    for seq in (1, 50, 2, 51):
        state.on_raw_joint_state(_msg(PR2, Q_OK), 0.0, seq=seq)
    assert _inputs(state).value("lost") == "0"


def test_input_lag_warns(state):
    """Before: a message processed a minute after its receipt left the status OK."""
    state.on_raw_joint_state(_msg(PR2, Q_OK), 0.0, lag_s=2.5)
    status = _inputs(state)
    assert status.level == diagnostics.WARN
    assert "processed 2.5 s after it was sent" in status.message
    state.on_raw_joint_state(_msg(PR2, Q_OK), 1.0, lag_s=0.001)
    assert _inputs(state).level == diagnostics.OK


def test_input_lag_ignores_another_hosts_clock_skew():
    """Before: the lag was local time.time_ns() minus the publisher's source timestamp, so a
    publisher whose clock ran 0.5 s behind ours left inputs WARN ('input lagging') forever.
    The node's InputLag uses only local-clock differences."""
    from singularity_monitor.live.input_health import InputLag

    ms = 1_000_000
    for skew in (500 * ms, -3000 * ms):  # the publisher's clock behind, then ahead of ours
        lag = InputLag()
        t = 1_700_000_000_000_000_000
        for k in range(1000):  # 1 kHz, 0.2 ms latency, processed at once
            now = t + k * ms
            info = {"source_timestamp": now - skew - ms // 5, "received_timestamp": now}
            assert lag(info, now, True) < 0.001
            assert lag({"source_timestamp": now - skew - ms // 5}, now, True) < 0.001
        # the process stopped 2 s (the middleware too: received late, just before now)
        now = t + 3000 * ms
        info = {"source_timestamp": now - 2000 * ms - skew, "received_timestamp": now - ms}
        assert lag(info, now, True) == pytest.approx(2.0, abs=0.05)
        # several publishers (several clocks): the receipt alone
        assert lag(info, now, False) == pytest.approx(0.001)
        assert lag({"source_timestamp": now - skew}, now, False) is None
    assert InputLag()(None, 0, True) is None


# -- 11: positions far outside the limits --------------------------------------------------

def test_positions_far_beyond_the_limits_warn_and_non_physical_ones_are_refused(state):
    q = list(Q_OK)
    q[3] = 100.0  # the elbow flex joint's limits are about -2.3..0
    assert state.on_raw_joint_state(_msg(PR2, q), 0.0) is not None  # computed, but:
    status = _inputs(state)
    assert status.level == diagnostics.WARN and "l_elbow_flex_joint 100" in status.message
    q[3] = 1e300
    assert state.on_raw_joint_state(_msg(PR2, q), 0.0) is None
    assert "non-physical position" in state.rejected and "l_elbow_flex_joint" in state.rejected


# -- 3: a kernel failure is an ERROR, not silence ------------------------------------------

def test_a_kernel_failure_turns_inputs_error(state):
    """Before: an origin of 1e300 was accepted and every tick then failed silently while
    /diagnostics said OK. A chain whose twists overflow stands in for any such model."""
    import dataclasses

    from singularity_monitor.core.margins import MarginModel

    chain = state.model.chain
    twists = chain.twists.copy()
    twists[2, :2] = 1e308
    broken = MarginModel(dataclasses.replace(chain, twists=twists), state.model.settings)
    assert state.set_config(state.config, broken) is None
    assert state.on_raw_joint_state(_msg(PR2, Q_OK), 0.0) is None
    status = _inputs(state)
    assert status.level == diagnostics.ERROR and "without margins" in status.message


# -- 10, end to end: a stalled monitor process reports what it lost ------------------------

@pytest.mark.slow
def test_a_stopped_monitor_reports_loss_and_lag_when_it_resumes(ros_context):
    """SIGSTOP the monitor for 2 s under 1 kHz joint_states (best effort, depth 1000: about
    1,000 messages overflow): after SIGCONT the inputs status reports the lost messages and
    the lag. Before: 1,489 of 8,000 lost and the first status after SIGCONT said OK.

    On a busy machine the test's own loop is late too: it publishes what is due in bursts
    (the rate holds on average), counts what it sent during the stop, and waits for the
    statuses until they account for it (issue 19: under load it sent about 1,000 during the
    stop, none overflowed, and the fixed 2 s after SIGCONT saw 4 lost)."""
    import os
    import signal
    import subprocess
    import sys
    import time

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from singularity_monitor.ros import qos

    repo = resources.share_dir()
    env = dict(os.environ, PYTHONPATH=str(repo), PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "singularity_monitor", "monitor", "--ros-args",
                             "-p", f"base_link:={BASE}", "-p", f"tip_link:={TIP}",
                             "-p", "publish_period:=0.25"], cwd=repo, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    node = rclpy.create_node("stall_test", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    inputs: list = []
    node.create_subscription(DiagnosticArray, "/diagnostics", lambda a: inputs.extend(
        s for s in a.status if s.name == "singularity_monitor: inputs"), 100)
    latched = node.create_publisher(String, "robot_description", qos.ROBOT_DESCRIPTION_QOS)
    latched.publish(String(data=resources.pr2_urdf().read_text()))
    js = node.create_publisher(JointState, "joint_states",
                               QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
    msg = JointState()
    msg.name, msg.position = PR2, Q_OK

    def spin_for(seconds, rate=None, until=lambda: False) -> int:
        """Spin (and publish at rate, catching up on what is due) for seconds or until
        until() holds; returns the number of messages published."""
        end = time.monotonic() + seconds
        next_pub = time.monotonic()
        sent = 0
        while time.monotonic() < end and not until():
            while rate and time.monotonic() >= next_pub:
                js.publish(msg)
                sent += 1
                next_pub += 1.0 / rate
            ex.spin_once(timeout_sec=0.0005 if rate else 0.05)
        return sent

    def lost_in(statuses) -> int:
        return sum(int({k.key: k.value for k in s.values}["lost"]) for s in statuses)

    def lagging(statuses) -> bool:
        return any("input lagging" in s.message for s in statuses)

    try:
        deadline = time.monotonic() + 60
        while not (js.get_subscription_count() and any("ticks" not in s.message and
                                                       s.level == b"\x00" for s in inputs)):
            assert proc.poll() is None and time.monotonic() < deadline, proc.stderr.read()
            js.publish(msg)
            spin_for(0.05)
        spin_for(1.0, rate=1000)
        proc.send_signal(signal.SIGSTOP)
        stopped = spin_for(2.0, rate=1000)
        seen = len(inputs)
        proc.send_signal(signal.SIGCONT)
        # what was queued during the stop (when not all of it overflowed) is processed late
        accounted = lambda: (lost_in(inputs[seen:]) > 0
                             and (lost_in(inputs[seen:]) >= 0.95 * stopped
                                  or lagging(inputs[seen:])))
        # 2 s when quiet, as before; a loaded machine gets longer, ended by the statuses
        spin_for(2.0, rate=1000)
        spin_for(120.0, rate=1000, until=accounted)
        after = inputs[seen:]
        assert after, "no diagnostics after SIGCONT"
        lost = lost_in(after)
        assert lost > 0
        assert any("lost" in s.message and s.level != b"\x00" for s in after), \
            [s.message for s in after]
        assert accounted(), (stopped, lost, [s.message for s in after])
    finally:
        proc.send_signal(signal.SIGCONT)
        proc.send_signal(signal.SIGINT)
        try:
            proc.communicate(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        ex.shutdown()
        node.destroy_node()
