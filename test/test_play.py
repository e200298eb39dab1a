"""play: a Player and a live MonitorNode in-process (private Context); the monitor's per-tick
output for the played reference bag equals replay's table, matched by the joint_states stamp."""
from __future__ import annotations

import time

import pytest
from test_replay import BASE, REFERENCE, TIP, match_margin_messages, read_stamps, read_table

pytestmark = [pytest.mark.skipif(not (REFERENCE / "metadata.yaml").is_file(),
                                reason="no reference bag"), pytest.mark.ros]


def wait(ex, cond, timeout, what):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return
        ex.spin_once(timeout_sec=0.05)
    raise AssertionError(f"timed out waiting for {what}")


def test_play_into_live_monitor_matches_replay(ros_context, tmp_path):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy
    from sensor_msgs.msg import JointState

    from singularity_monitor.commands.main import main
    from singularity_monitor.ros.monitor import MonitorNode
    from singularity_monitor.ros.player import Player

    assert main(["replay", str(REFERENCE), "--out", str(tmp_path), "--no-plots"]) == 0
    header, data = read_table(tmp_path / "margins.parquet")
    col = {c: i for i, c in enumerate(header)}
    by_stamp = {int(s): i for i, s in enumerate(read_stamps(tmp_path / "margins.parquet")[:, 0])}

    ctx = ros_context
    mon = MonitorNode("live_mon", context=ctx, parameter_overrides=[
        Parameter("base_link", value=BASE), Parameter("tip_link", value=TIP),
        # every tick's output, compared to replay; none skipped on a busy machine
        Parameter("tick_topics", value="every"), Parameter("skip_backlog", value=3600.0)])
    probe = rclpy.create_node("play_probe", context=ctx)
    got: list[JointState] = []
    probe.create_subscription(JointState, "/live_mon/joint_margins", got.append, 2000)
    player = Player(REFERENCE, rate=2.0, topics=["/joint_states", "/robot_description"],
                    wait_for_subscribers=10.0, context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    for n in (mon, probe, player):
        ex.add_node(n)
    try:
        wait(ex, lambda: probe.count_publishers("/live_mon/joint_margins") > 0
             and player.publishers_by_topic["/joint_states"].get_subscription_count() > 0,
             10, "discovery")
        info = probe.get_publishers_info_by_topic("/robot_description")
        assert info and info[0].qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
        player.start()
        wait(ex, player.done.is_set, 60, "playback")
        wait(ex, lambda: len(got) >= len(data), 10, "monitor output")
        ex.spin_once(timeout_sec=0.2)
    finally:
        player.stop()
        for n in (player, probe, mon):
            n.destroy_node()
    assert player.error is None and player.published == len(data) + 1
    matched = len(match_margin_messages(got, data, col, by_stamp, rel=1e-9))
    # the subscription is best effort, but the monitor's dedicated joint_states thread keeps
    # up with the player in-process: every message is a tick
    assert matched == len(data)


def test_play_loop_counts_its_full_passes(ros_context, tmp_path):
    """--loop plays the bag again and again; the final line says how many full passes ran
    (the counter was kept and never shown). 6 messages at 20x take about 0.3 ms each."""
    from rclpy.executors import SingleThreadedExecutor

    from singularity_monitor.commands.play import player_summary
    from singularity_monitor.data.bag import BagReader, BagWriter
    from singularity_monitor.ros.player import Player

    ref = list(BagReader(REFERENCE).messages(topics=["/joint_states"]))[:6]
    bag = tmp_path / "six"
    with BagWriter(bag) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for _, _, log_ns, data in ref:
            w.write("/joint_states", data, log_ns)
    player = Player(bag, rate=20.0, loop=True, wait_for_subscribers=0.0, context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(player)
    player.start()
    try:
        wait(ex, lambda: player.published >= 6 * 3 + 1, 60.0, "three passes")
    finally:
        player.stop()
        ex.shutdown()
        player.destroy_node()
    passes = player.published // 6
    assert passes >= 3
    line = player_summary(player, "SIGINT")
    assert line.startswith(f"published {player.published} messages on 1 topics, ")
    assert player.loops == passes and f"{passes} full passes" in line  # a stop part-way is not one
    assert line.endswith("(stopped by SIGINT)")
