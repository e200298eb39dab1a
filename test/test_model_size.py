"""Bounded model size (issue 16): the certified constants in O(E^2) memory, and a joint limit.

The reference for the constants is the direct per-column sum of docs/derivation.md §3 (the (E, E, n)
table the package used up to issue 16, kept here verbatim as the independent side): the new
expanded sums must give the same N0, N1 and K on every test arm, for both references and every
row choice, to 1e-15 relative (bit-for-bit where the sums happen to round alike).
"""
from __future__ import annotations

import numpy as np
import pace
import pytest
from robots import ARM_NAMES, arm_case, our_chain

from singularity_monitor.core import constants


def _m(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    with np.errstate(invalid="ignore"):
        return np.where((a == 0.0) | (b == 0.0), 0.0, a * b)


def direct_second_bounds(table, w, v, reference, rows, ang=True):
    """The pre-issue-16 implementation: every (e, f, d) term in one (E, E, n) table."""
    n = int((table.joint >= 0).sum())
    lin_rows = rows in ("full", "translation")
    ang_rows = ang and rows in ("full", "rotation")
    key = table.key

    def norm(lin, angular, keep, axis):
        s = np.zeros(np.broadcast_shapes(lin.shape, angular.shape, keep.shape))
        if lin_rows:
            s = s + _m(lin, lin)
        if ang_rows:
            s = s + _m(angular, angular)
        return np.sqrt(np.where(keep, s, 0.0).sum(axis=axis))

    we, wf, wd = w[:, None, None], w[None, :, None], w[None, None, :n]
    ve, vf, vd = v[:, None, None], v[None, :, None], v[None, None, :n]
    kf, kd = key[None, :, None], key[None, None, :n]
    e1, d1 = w[:, None], w[None, :n]
    v1e, v1d = v[:, None], v[None, :n]
    k1e, k1d = key[:, None], key[None, :n]
    if reference == "spatial":
        K = norm(_m(e1, v1d) + _m(d1, v1e), _m(e1, d1), k1d > k1e, axis=1)
        lin = _m(we, _m(wf, vd) + _m(wd, vf)) + _m(_m(wf, wd), ve)
        N = norm(lin, _m(_m(we, wf), wd), kd > kf, axis=2)
    else:
        down = k1d >= k1e
        lin1 = np.where(down, _m(e1, v1d), _m(d1, v1e))
        K = norm(lin1, np.where(down, _m(e1, d1), 0.0), np.ones_like(down), axis=1)
        down2 = kd >= kf
        lin = np.where(down2, _m(_m(we, wf), vd), _m(_m(we, wd), vf))
        angular = np.where(down2, _m(_m(we, wf), wd), 0.0)
        N = norm(lin, angular, np.ones_like(down2), axis=2)
    upper = key[:, None] <= key[None, :]
    return np.where(upper, N, N.T), K


def _same(new: np.ndarray, old: np.ndarray) -> None:
    assert new.shape == old.shape
    assert np.array_equal(np.isinf(new), np.isinf(old))
    assert np.array_equal(new == 0.0, old == 0.0)
    finite = np.isfinite(old) & (old != 0.0)
    rel = np.abs(new[finite] - old[finite]) / np.abs(old[finite])
    assert rel.max(initial=0.0) <= 1e-15, rel.max()


COMBOS = [("spatial", "full"), ("spatial", "rotation"), ("end_effector", "full"),
          ("end_effector", "translation"), ("end_effector", "rotation")]


@pytest.mark.parametrize("arm", ARM_NAMES)
@pytest.mark.parametrize("reference,rows", COMBOS)
def test_constants_equal_the_direct_sum(arm: str, reference: str, rows: str) -> None:
    text, base, tip = arm_case(arm)
    chain = our_chain(text, base, tip)
    consts = constants.chain_constants(chain, chain.locations, reference, rows)
    table = consts.elements
    lam = consts.lam_base if reference == "spatial" else consts.lam_tip
    v = np.where(table.rotation, _m(consts.w, lam), consts.tnorm)
    N_old, K_old = direct_second_bounds(table, consts.w, v, reference, rows)
    _same(consts.N0, N_old)
    _same(consts.K, K_old)
    # the growth N1 of a box (angular parts left out), with an unbounded V in it too
    rng = np.random.default_rng(16)
    v1 = np.where(table.rotation, rng.uniform(0.0, 2.0, table.size), 0.0)
    v1[rng.integers(0, table.size)] = np.inf
    for vv in (v1, np.where(table.rotation, np.inf, 1.0)):
        new = constants._second_bounds(table, consts.w, vv, reference, rows, ang=False)
        old = direct_second_bounds(table, consts.w, vv, reference, rows, ang=False)
        _same(new[0], old[0])
        _same(new[1], old[1])


# -- the joint limit -----------------------------------------------------------------------

def serial_chain_urdf(n: int, base: str = "l0", tip: str | None = None) -> str:
    """A URDF of n revolute joints in series from ``base`` to ``tip`` (default l<n>)."""
    names = [base] + [f"l{i}" for i in range(1, n)] + [tip or f"l{n}"]
    links = "".join(f'<link name="{ln}"/>' for ln in names)
    joints = "".join(
        f'<joint name="j{i}" type="revolute"><parent link="{names[i - 1]}"/>'
        f'<child link="{names[i]}"/><origin xyz="0.01 0.002 0.02" rpy="0.1 0 0.2"/>'
        f'<axis xyz="{("0 0 1", "0 1 0", "1 0 0")[i % 3]}"/>'
        f'<limit lower="-3" upper="3" velocity="1"/></joint>' for i in range(1, n + 1))
    return f'<robot name="long">{links}{joints}</robot>'


def test_the_longest_chain_accepted_builds_in_bounded_memory() -> None:
    """At MAX_CHAIN_JOINTS (100) the model's build allocates a bounded amount (before: the
    (E, E, n) tables took 2.1 GB at 100 joints). tracemalloc sees numpy's buffers."""
    import tracemalloc

    from singularity_monitor.core.chain import MAX_CHAIN_JOINTS
    from singularity_monitor.core.margins import MarginModel
    from singularity_monitor.core.urdf import parse_urdf

    chain = parse_urdf(serial_chain_urdf(MAX_CHAIN_JOINTS)).chain("l0", f"l{MAX_CHAIN_JOINTS}")
    MarginModel(parse_urdf(serial_chain_urdf(7)).chain("l0", "l7"))  # compiled kernels first
    tracemalloc.start()
    try:
        model = MarginModel(chain)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert len(model.elements) == 7 * MAX_CHAIN_JOINTS + 6
    assert peak < 100 * 2 ** 20, f"{peak / 2 ** 20:.0f} MB"


@pytest.mark.parametrize("n", [101, 300, 10_000])
def test_a_chain_over_the_limit_is_refused_in_one_line(n: int) -> None:
    from singularity_monitor.core.urdf import parse_urdf
    from singularity_monitor.errors import ModelError

    robot = parse_urdf(serial_chain_urdf(n))
    with pytest.raises(ModelError, match=f"has {n} moving joints, over the limit of 100") as info:
        robot.chain("l0", f"l{n}")
    assert "\n" not in str(info.value)
    robot.chain("l0", "l100")  # the same URDF's first 100 joints are a chain like any other


def test_too_many_elements_are_refused_before_the_tables() -> None:
    """chain_constants checks the element count itself (any caller, before the E^2 tables)."""
    from singularity_monitor.core.urdf import parse_urdf
    from singularity_monitor.errors import ModelError

    chain = parse_urdf(serial_chain_urdf(100)).chain("l0", "l100")
    aug = chain.with_uncertainty_chain("j50")  # 106 joints, 6 of them virtual: still accepted
    assert aug.n == 106
    with pytest.raises(ModelError, match="over the limit"):
        constants.chain_constants(chain, chain.locations + ["base"], "spatial", "full")


def test_analyze_refuses_a_long_chain_in_one_line(tmp_path, capfd) -> None:
    """Before: a 1000-link URDF grew analyze to 24 GB; 10,000 links gave a MemoryError."""
    from cli_checks import one_line

    from singularity_monitor.commands.main import main

    for n in (300, 10_000):
        path = tmp_path / f"long{n}.urdf"
        path.write_text(serial_chain_urdf(n))
        code = main(["analyze", "--urdf", str(path), "--base", "l0", "--tip", f"l{n}",
                     "--positions", ",".join(["0.1"] * n)])
        one_line(code, capfd.readouterr().err, f"{n} moving joints", "over the limit")


def test_replay_of_a_bag_with_a_long_chain_is_one_line(tmp_path, capfd) -> None:
    """Before: replay of a bag whose URDF has 300 joints gave a traceback."""
    from cli_checks import one_line
    from fast_bags import joint_states_bag, smooth_q

    from singularity_monitor.commands.main import main

    n = 300
    joint_states_bag(tmp_path / "bag", serial_chain_urdf(n), [f"j{i}" for i in range(1, n + 1)],
                     20, smooth_q(n))
    code = main(["replay", str(tmp_path / "bag"), "--base", "l0", "--tip", f"l{n}",
                 "--out", str(tmp_path / "out"), "--no-plots"])
    one_line(code, capfd.readouterr().err, "over the limit")
    assert not (tmp_path / "out" / "summary.json").exists()


def test_the_live_monitor_keeps_serving_after_a_long_chain() -> None:
    """A robot_description with 300 joints between base and tip: the last good model keeps
    serving, the reason is on the inputs status (before: a MemoryError out of the callback)."""
    from singularity_monitor.live.monitor_config import MonitorConfig
    from singularity_monitor.live.monitor_state import MonitorState

    state = MonitorState(MonitorConfig(base_link="l0", tip_link="tip"))
    assert state.set_robot_description(serial_chain_urdf(7, tip="tip")) is None
    model = state.model
    for n in (101, 300):
        err = state.set_robot_description(serial_chain_urdf(n, tip="tip"))
        assert err and "over the limit of 100" in err and "still serving" in err
        assert state.model is model
        assert state.on_joint_state([f"j{i}" for i in range(1, 8)], [0.1] * 7, now=0.0) \
            is not None


@pytest.mark.ros
def test_the_monitor_node_keeps_serving_after_a_long_chain_on_the_topic(ros_context) -> None:
    """The real node, its URDF from the latched topic: a 7-joint arm, then one 300-joint
    robot_description. The node survives it, the inputs status names the limit, and the
    7-joint model keeps ticking (before: a MemoryError out of the subscription callback)."""
    from diagnostic_msgs.msg import DiagnosticStatus
    from rclpy.parameter import Parameter
    from std_msgs.msg import String
    from test_monitor_node import Harness

    h = Harness(ros_context, [Parameter("base_link", value="l0"),
                              Parameter("tip_link", value="tip")])
    try:
        names = [f"j{i}" for i in range(1, 8)]
        h.urdf.publish(String(data=serial_chain_urdf(7, tip="tip")))
        h.wait(lambda: h.mon.state.model is not None, "the 7-joint model")
        model = h.mon.state.model
        first = h.tick(names, [0.1] * 7)
        h.urdf.publish(String(data=serial_chain_urdf(300, tip="tip")))
        st = h.diag_until(lambda s: "over the limit of 100" in s["inputs"].message,
                          "the refusal on the inputs status", timeout=pace.timeout(20.0))
        assert st["inputs"].level == DiagnosticStatus.ERROR
        assert "still serving" in st["inputs"].message
        assert h.mon.state.model is model
        again = h.tick(names, [0.1] * 7)
        assert list(again.position) == list(first.position)
    finally:
        h.close()
