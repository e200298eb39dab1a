"""The monitor's ROS-free part: merging, validation, window and diagnostic statuses.

Expected margins come from MarginModel directly (the core is verified against finite
differences and Pinocchio in test_margins.py); here we check that the monitor passes them
through exactly and classifies windows and inputs correctly.
"""
from __future__ import annotations

import math

import numpy as np
import pace
import pytest
from diagnostic_msgs.msg import DiagnosticStatus

from singularity_monitor import resources
from singularity_monitor.core.margins import MarginModel, MarginSettings
from singularity_monitor.live import diagnostics
from singularity_monitor.live.monitor_state import MonitorConfig, MonitorState

BASE, TIP = "torso_lift_link", "l_gripper_tool_frame"
Q_OK = [0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1]  # lambda_min ~ 0.025 > lambda_0
Q_SING = [0.3, 0.2, 0.5, -0.05, 0.4, -0.8, 0.1]  # elbow almost straight: lambda_min ~ 5e-5


@pytest.fixture(scope="module")
def urdf_text() -> str:
    return resources.pr2_urdf().read_text()


@pytest.fixture
def state(urdf_text) -> MonitorState:
    s = MonitorState(MonitorConfig(base_link=BASE, tip_link=TIP), node_name="mon")
    assert s.set_robot_description(urdf_text) is None
    return s


def names(state):
    return list(state.model.chain.names)


def by_name(statuses):
    return {s.name.split(": ", 1)[1]: s for s in statuses}


def test_levels_match_diagnostic_status_constants():
    assert bytes([diagnostics.OK]) == DiagnosticStatus.OK
    assert bytes([diagnostics.WARN]) == DiagnosticStatus.WARN
    assert bytes([diagnostics.ERROR]) == DiagnosticStatus.ERROR
    assert bytes([diagnostics.STALE]) == DiagnosticStatus.STALE


@pytest.mark.parametrize("x", [0.1, 1 / 3, 5.095651522575327e-05, 0.0, math.inf, 1e300])
def test_fmt_round_trips(x):
    assert float(diagnostics.fmt(x)) == x


def test_tick_equals_core_and_statuses_carry_it(state, pr2_chain):
    m = state.on_joint_state(names(state), Q_OK, now=0.0)
    ref = MarginModel(pr2_chain, MarginSettings()).evaluate(Q_OK)
    assert m.lambda_min == ref.lambda_min
    np.testing.assert_array_equal(m.joint_margin, ref.joint_margin)
    np.testing.assert_array_equal(m.virtual_margin, ref.virtual_margin)
    st = by_name(state.take_statuses(now=0.1))
    assert set(st) == {"lambda_min", "joint margins", "geometry margins", "uncertainty box",
                       "inputs"}
    assert all(s.hardware_id == "pr2_left_arm" for s in st.values())
    lam = st["lambda_min"]
    assert lam.level == diagnostics.OK
    assert float(lam.value("lambda_min")) == ref.lambda_min
    assert float(lam.value("window_min")) == ref.lambda_min
    assert lam.value("ticks") == "1" and float(lam.value("lambda_0")) == 0.01
    jm = st["joint margins"].as_dict()
    for k, n in enumerate(ref.joint_names):
        assert float(jm[n]) == ref.joint_margin[k]
        assert float(jm[f"dlambda/{n}"]) == ref.joint_dlambda[k]
    gm = st["geometry margins"].as_dict()
    for k, (after, axis) in enumerate(ref.virtual_names):
        assert float(gm[f"{after}/{axis}"]) == ref.virtual_margin[k]
        assert float(gm[f"dlambda/{after}/{axis}"]) == ref.virtual_dlambda[k]
    assert gm["l_wrist_roll_joint/tx"] == "inf"  # tool frame: unbounded (spatial J)
    assert st["inputs"].level == diagnostics.OK


def test_reordered_partial_and_extra_joints_merge(state, pr2_chain):
    n = names(state)
    order = [6, 2, 0, 4, 1, 5, 3]
    # first half + an extra joint: no tick yet (incomplete)
    assert state.on_joint_state([n[k] for k in order[:4]] + ["r_gripper_joint"],
                                [Q_OK[k] for k in order[:4]] + [9.0], now=0.0) is None
    assert state.rejected is None
    assert sorted(state.missing_joints) == sorted(n[k] for k in order[4:])
    st = by_name(state.take_statuses(now=0.1))
    assert st["inputs"].level == diagnostics.WARN and "lack joint" in st["inputs"].message
    assert st["lambda_min"].level == diagnostics.STALE  # no tick in the window
    m = state.on_joint_state([n[k] for k in order[4:]], [Q_OK[k] for k in order[4:]], now=0.2)
    assert m is not None
    assert m.lambda_min == MarginModel(pr2_chain).evaluate(Q_OK).lambda_min
    # a message with only other robots' joints is no tick and changes nothing
    assert state.on_joint_state(["r_gripper_joint"], [1.0], now=0.3) is None
    # a partial update merges with the last known positions
    q2 = list(Q_OK)
    q2[3] = -1.0
    m2 = state.on_joint_state([n[3]], [q2[3]], now=0.4)
    assert m2.lambda_min == MarginModel(pr2_chain).evaluate(q2).lambda_min
    np.testing.assert_array_equal(state.positions, q2)


@pytest.mark.parametrize("msg, reason", [
    (([], []), "empty"),
    ((["l_shoulder_pan_joint"], [0.1, 0.2]), "1 names but 2 positions"),
    ((["l_elbow_flex_joint", "l_elbow_flex_joint"], [0.1, 0.2]), "duplicate"),
    ((["l_elbow_flex_joint"], [math.nan]), "non-finite position for l_elbow_flex_joint"),
    ((["l_elbow_flex_joint"], [math.inf]), "non-finite"),
])
def test_bad_messages_are_rejected_whole_with_a_reason(state, msg, reason):
    n = names(state)
    assert state.on_joint_state(n, Q_OK, now=0.0) is not None
    state.take_statuses(now=0.05)
    assert state.on_joint_state(*msg, now=0.1) is None
    assert reason in state.rejected
    np.testing.assert_array_equal(state.positions, Q_OK)  # nothing merged
    st = by_name(state.take_statuses(now=0.2))
    assert st["inputs"].level == diagnostics.WARN and reason in st["inputs"].message
    # recovery: the next good message ticks, the next window is OK again
    assert state.on_joint_state(n, Q_OK, now=0.3) is not None
    assert by_name(state.take_statuses(now=0.4))["inputs"].level == diagnostics.OK


def test_dip_inside_window_is_kept(state, pr2_chain):
    n = names(state)
    ref = MarginModel(pr2_chain)
    for q in (Q_OK, Q_SING, Q_OK):
        state.on_joint_state(n, q, now=0.0)
    lam = by_name(state.take_statuses(now=0.1))["lambda_min"]
    assert lam.level == diagnostics.ERROR
    assert float(lam.value("window_min")) == ref.evaluate(Q_SING).lambda_min
    assert float(lam.value("lambda_min")) == ref.evaluate(Q_OK).lambda_min
    assert lam.value("ticks") == "3"
    state.on_joint_state(n, Q_OK, now=0.2)
    assert by_name(state.take_statuses(now=0.3))["lambda_min"].level == diagnostics.OK


def test_margin_below_uncertainty_warns(state, pr2_chain):
    ref = MarginModel(pr2_chain).evaluate(Q_OK)
    jmin = float(ref.joint_margin.min())
    vmin = float(ref.virtual_margin[:3].min())  # base/tx..tz, metres
    assert state.set_config(state.config.with_values(joint_uncertainty=jmin * 1.01,
                                                     translation_uncertainty=vmin * 0.99,
                                                     rotation_uncertainty=0.0)) is None
    state.on_joint_state(names(state), Q_OK, now=0.0)
    st = by_name(state.take_statuses(now=0.1))
    assert st["joint margins"].level == diagnostics.WARN
    assert "first-order margin(s) fell below" in st["joint margins"].message
    assert ref.bottleneck_joint().key in st["joint margins"].message
    translation_min = min(v for (a, x), v in zip(ref.virtual_names, ref.virtual_margin)
                          if x.startswith("t"))
    if translation_min < vmin * 0.99:
        assert st["geometry margins"].level == diagnostics.WARN


def test_first_order_above_but_not_certified_warns(state):
    """A first-order margin above the stated error is no guarantee (docs/derivation.md §1): the
    status is OK only when the certified radius covers it (certified radii: test_certified)."""
    m = state.on_joint_state(names(state), Q_OK, now=0.0)
    nj = state.model.n_joints
    first, cert = m["margin"][:nj], m["certified"][:nj]
    finite = np.isfinite(first)
    gap = np.full(nj, -np.inf)
    gap[finite] = first[finite] - cert[finite]
    k = int(np.argmax(gap))
    assert gap[k] > 0  # a gap to fall into
    between = (first[k] + cert[k]) / 2
    assert state.set_config(state.config.with_values(
        joint_uncertainties=[between if i == k else 0.0 for i in range(nj)])) is None
    state.on_joint_state(names(state), Q_OK, now=0.1)
    st = by_name(state.take_statuses(now=0.2))["joint margins"]
    assert st.level == diagnostics.WARN and "not certified" in st.message
    assert state.model.elements[k].key in st.message
    covered = 0.99 * float(cert.min())
    assert covered > 0
    assert state.set_config(state.config.with_values(joint_uncertainties=[],
                                                     joint_uncertainty=covered)) is None
    state.on_joint_state(names(state), Q_OK, now=0.3)
    st = by_name(state.take_statuses(now=0.4))["joint margins"]
    assert st.level == diagnostics.OK and st.message.startswith("certified for the stated")
    assert float(st.value(f"certified/{state.model.elements[k].key}")) == cert[k]


def _wait_slow(state, count=1, timeout=30.0):
    timeout = pace.timeout(timeout)  # stated for a quiet machine
    import time
    end = time.monotonic() + timeout
    while state.slow.computed < count:
        assert time.monotonic() < end, "the slow thread computed nothing"
        time.sleep(0.01)
    return state.slow.result()


def test_box_certified_for_small_errors(urdf_text):
    """1e-5 of every error at Q_OK: certified (the scale's own soundness: test_certified)."""
    s = MonitorState(MonitorConfig(base_link=BASE, tip_link=TIP, joint_uncertainty=1e-5,
                                   translation_uncertainty=1e-5, rotation_uncertainty=1e-5,
                                   exact_rate=0.0), node_name="mon")
    assert s.set_robot_description(urdf_text) is None
    m = s.on_joint_state(names(s), Q_OK, now=0.0)
    box = by_name(s.take_statuses(now=0.1))["uncertainty box"]
    assert box.level == diagnostics.OK and box.message.startswith("certified")
    assert box.value("outcome") == "certified"
    assert float(box.value("certified_scale")) == float(m["certified_scale"]) >= 1.0
    s.close()


def test_box_unsafe_with_witness_rechecked(urdf_text):
    """0.6 rad on every joint at Q_OK is far too much: the slow thread's witness must be a
    point of the box where the independent kinematics (test/independent.py) give
    lambda_min < lambda_0, and the status ERROR with the witness's lambda_min."""
    from independent import IndependentArm

    s = MonitorState(MonitorConfig(base_link=BASE, tip_link=TIP, joint_uncertainty=0.6,
                                   exact_rate=200.0), node_name="mon")
    try:
        assert s.set_robot_description(urdf_text) is None
        m = s.on_joint_state(names(s), Q_OK, now=0.0)
        assert m.lambda_min >= 0.01 and int(m["box_outcome"]) == 1  # not decided per tick
        slow = _wait_slow(s)
        assert slow.error is None and slow.witness is not None
        box = by_name(s.take_statuses(now=0.1))["uncertainty box"]
        assert box.level == diagnostics.ERROR and box.value("outcome") == "unsafe"
        w = slow.witness
        assert np.all(np.abs(w.joints) <= 0.6 * (1 + 1e-12))
        assert np.all(w.virtual_joints == 0)  # no geometry error stated
        arm = IndependentArm(urdf_text, BASE, TIP, s.model.chain.locations)
        lam = float(arm.lambda_min((np.asarray(Q_OK) + w.joints)[None],
                                   w.virtual_joints[None])[0])
        assert lam < 0.01
        assert float(box.value("witness_lambda_min")) == pytest.approx(lam, abs=1e-12)
        # no tick yet
        assert by_name(s.take_statuses(now=0.2))["uncertainty box"].level == diagnostics.STALE
    finally:
        s.close()


def test_a_witness_of_the_previous_window_makes_no_window_unsafe(urdf_text):
    """Before: the box status used the slow thread's latest witness whatever its age, so a
    window whose ticks were all certified reported 'unsafe' from a witness of the window
    before (until the slow thread caught up). The slow thread is stopped after the first
    window, so the only result at hand is the earlier one."""
    near = list(Q_OK)
    near[3] = -0.72  # lambda_min 0.01007, just outside D: 0.005 rad errors can reach it
    s = MonitorState(MonitorConfig(base_link=BASE, tip_link=TIP, joint_uncertainty=0.005,
                                   exact_rate=200.0), node_name="mon")
    try:
        assert s.set_robot_description(urdf_text) is None
        m = s.on_joint_state(names(s), near, now=0.0)
        assert int(m["box_outcome"]) == 1
        assert _wait_slow(s).witness is not None
        assert by_name(s.take_statuses(now=0.1))["uncertainty box"].level == diagnostics.ERROR
        s.slow.stop()  # no newer result: the one at hand is of the previous window
        m = s.on_joint_state(names(s), Q_OK, now=0.15)
        assert int(m["box_outcome"]) == 0 and s.slow.result().witness is not None
        box = by_name(s.take_statuses(now=0.2))["uncertainty box"]
        assert box.level == diagnostics.OK and box.value("outcome") == "certified", box.message
        assert "witness_lambda_min" not in box.as_dict()
    finally:
        s.close()


def test_exact_keys_come_from_the_slow_thread(urdf_text):
    s = MonitorState(MonitorConfig(base_link=BASE, tip_link=TIP, exact_rate=200.0),
                     node_name="mon")
    try:
        assert s.set_robot_description(urdf_text) is None
        st = by_name(s.take_statuses(now=0.0))
        s.on_joint_state(names(s), Q_OK, now=0.0)
        slow = _wait_slow(s)
        st = by_name(s.take_statuses(now=0.1))
        exact = s.model.certifier.exact(np.asarray(Q_OK)).value  # same code, same input
        for task, part in (("joint margins", slice(0, 7)), ("geometry margins", slice(7, None))):
            d = st[task].as_dict()
            for e, v in zip(s.model.elements[part], exact[part]):
                assert float(d[f"exact/{e.key}"]) == v == slow.exact[s.model.elements.index(e)]
        assert s.slow.computed >= 1
        # its kernels run serially on it: numba's OpenMP pool would spin a second thread
        # after every witness search, on the core the joint_states thread needs
        assert s.slow.kernel_threads == 1
    finally:
        s.close()


def test_stale_after_timeout(state):
    # never ticked
    assert by_name(state.take_statuses(now=1.5))["inputs"].level == diagnostics.STALE
    state.on_joint_state(names(state), Q_OK, now=2.0)
    assert by_name(state.take_statuses(now=2.5))["inputs"].level == diagnostics.OK
    st = by_name(state.take_statuses(now=3.2))
    assert st["inputs"].level == diagnostics.STALE
    assert "no complete joint_states" in st["inputs"].message


def test_bad_urdf_keeps_last_model_and_recovers(state, urdf_text, pr2_chain):
    n = names(state)
    model = state.model
    for bad, why in (("<robot", "robot_description rejected"),
                     (urdf_text.replace('name="pr2_left_arm"', 'name="other"')
                      .replace('link name="l_gripper_tool_frame"', 'link name="x"')
                      .replace('<child link="l_gripper_tool_frame"', '<child link="x"'),
                      "robot 'other'")):
        err = state.set_robot_description(bad)
        assert err and why in err and "still serving" in err
        assert state.model is model
        m = state.on_joint_state(n, Q_OK, now=0.0)
        assert m.lambda_min == MarginModel(pr2_chain).evaluate(Q_OK).lambda_min
        inputs = by_name(state.take_statuses(now=0.1))["inputs"]
        assert inputs.level == diagnostics.ERROR and why in inputs.message
    assert state.set_robot_description(urdf_text) is None
    assert state.model is not model  # rebuilt, positions kept by name
    assert state.on_joint_state(n[:1], Q_OK[:1], now=0.2) is not None
    assert by_name(state.take_statuses(now=0.3))["inputs"].level == diagnostics.OK


def test_no_model_yet(urdf_text):
    s = MonitorState(MonitorConfig(base_link=BASE, tip_link=TIP))
    assert s.on_joint_state(["a"], [0.0], now=0.0) is None
    st = by_name(s.take_statuses(now=0.1))
    assert st["inputs"].level == diagnostics.ERROR
    assert "no robot_description" in st["inputs"].message
    assert st["lambda_min"].level == diagnostics.STALE
    # the documented keys are there before any model, so a dashboard needs no special case
    keys = dict(st["lambda_min"].values)
    assert keys["ticks"] == "0" and float(keys["lambda_0"]) == 0.01
    assert {"lambda_min", "lambda_0", "window_min", "ticks"} <= set(keys)


def test_fewer_joints_than_rows_is_a_chain_error(urdf_text):
    s = MonitorState(MonitorConfig(base_link=BASE, tip_link="l_upper_arm_roll_link"))
    assert s.set_robot_description(urdf_text) is None
    m = s.on_joint_state(["l_shoulder_pan_joint", "l_shoulder_lift_joint",
                          "l_upper_arm_roll_joint"], [0.1, 0.2, 0.3], now=0.0)
    assert m.lambda_min < m.lambda_0
    st = by_name(s.take_statuses(now=0.1))
    assert st["inputs"].level == diagnostics.ERROR and "rank-deficient" in st["inputs"].message
    assert st["lambda_min"].level == diagnostics.ERROR
    # rows=translation fixes it (3 joints, 3 rows)
    assert s.set_config(s.config.with_values(rows="translation",
                                             reference="end_effector")) is None
    s.on_joint_state(["l_shoulder_pan_joint"], [0.1], now=0.2)
    assert by_name(s.take_statuses(now=0.3))["inputs"].level == diagnostics.OK


@pytest.mark.parametrize("change, reason", [
    ({"lambda_0": -1.0}, "lambda_0"), ({"rows": "xyz"}, "rows"),
    ({"reference": "tool"}, "reference"), ({"publish_period": 0.0}, "publish_period"),
    ({"joint_uncertainty": math.nan}, "joint_uncertainty"), ({"tip_link": "nope"}, "nope"),
    ({"locations": ["l_nope_joint"]}, "l_nope_joint"),
])
def test_candidate_refuses_bad_config_with_reason(state, change, reason):
    with pytest.raises(ValueError, match=reason):
        state.candidate(state.config.with_values(**change))
