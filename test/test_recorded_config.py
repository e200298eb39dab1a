"""A bag the monitor recorded for a non-PR2 arm replays with no flags (issue 11 item 3): the
monitor publishes its configuration latched on ~/config, the recorder keeps it, and replay
takes every setting the command line leaves open from it.

A UR5 (example-robot-data) is monitored with settings that differ from every default
(end-effector reference, lambda_0 0.005, length_scale 0.6, two locations); the bag's
robot_description, joint_states, config and per-tick margins are recorded; `replay BAG` with no
flags must give what the monitor published, tick for tick, and what `replay` with the same
settings spelled out gives.
"""
from __future__ import annotations

import json
import time

import numpy as np
import pace
import pytest
import rclpy
from cli_help import command_help
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from robots import arm_case, our_chain, random_configurations
from sensor_msgs.msg import JointState
from std_msgs.msg import String

pytestmark = pytest.mark.ros

SETTINGS = {"reference": "end_effector", "lambda_0": 0.005, "length_scale": 0.6,
            "joint_uncertainties": [0.001, 0.002, 0.003, 0.004, 0.005, 0.006],
            "translation_uncertainty": 0.003, "translation_range": 0.5}


def _record_ur5(ctx, out):
    from singularity_monitor.data.bag import BagWriter
    from singularity_monitor.ros import qos
    from singularity_monitor.ros.monitor import MonitorNode
    from singularity_monitor.ros.recorder import Recorder

    text, base, tip = arm_case("ur5")
    chain = our_chain(text, base, tip)
    mon = MonitorNode(context=ctx, parameter_overrides=[
        Parameter("base_link", value=base), Parameter("tip_link", value=tip),
        Parameter("locations", value=["base", chain.names[2]]),
        *[Parameter(k, value=v) for k, v in SETTINGS.items()]])
    node = rclpy.create_node("ur5_robot", context=ctx)
    rec_node = rclpy.create_node("ur5_recorder", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    for n in (mon, node, rec_node):
        ex.add_node(n)
    urdf = node.create_publisher(String, "robot_description", qos.ROBOT_DESCRIPTION_QOS)
    urdf.publish(String(data=text))
    js = node.create_publisher(JointState, "joint_states", 100)
    topics = ["/joint_states", "/robot_description", "/singularity_monitor/config",
              "/singularity_monitor/joint_margins", "/singularity_monitor/geometry_margins"]
    recorder = Recorder(rec_node, BagWriter(out), topics)
    margins: list[JointState] = []
    node.create_subscription(JointState, "/singularity_monitor/joint_margins", margins.append, 100)

    def spin_until(cond, what, timeout=20.0):
        timeout = pace.timeout(timeout)  # stated for a quiet machine
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, f"timed out waiting for {what}"
            ex.spin_once(timeout_sec=0.01)

    try:
        spin_until(lambda: mon.state.model is not None and not recorder.pending
                   and js.get_subscription_count() >= 2, "monitor and recorder")
        qs = random_configurations(chain, np.random.default_rng(5), 40)
        for k, q in enumerate(qs):
            msg = JointState()
            msg.header.stamp.sec, msg.header.stamp.nanosec = 100 + k, 0
            msg.name, msg.position = list(chain.names), [float(v) for v in q]
            js.publish(msg)
            spin_until(lambda k=k: len(margins) > k, "a tick")
        # the latched topics too: a late joiner gets them after the reliable handshake, which
        # can take longer than the 40 ticks (the bag then lacked robot_description, 1 run in 12)
        spin_until(lambda: recorder.counts.get("/singularity_monitor/joint_margins", 0) >= 40
                   and recorder.counts.get("/robot_description", 0) >= 1
                   and recorder.counts.get("/singularity_monitor/config", 0) >= 1,
                   "the recorder")
    finally:
        recorder.close()
        for n in (mon, node, rec_node):
            n.destroy_node()
    return chain, margins


def test_replay_needs_no_flags_on_a_monitored_ur5_bag(ros_context, tmp_path):
    from singularity_monitor.commands.main import main

    chain, published = _record_ur5(ros_context, tmp_path / "bag")
    plain, spelled = tmp_path / "plain", tmp_path / "spelled"
    csv = ["--csv"] if _has_csv_flag() else []
    assert main(["replay", str(tmp_path / "bag"), "--out", str(plain), "--no-plots"] + csv) == 0
    text, base, tip = arm_case("ur5")
    assert main(["replay", str(tmp_path / "bag"), "--out", str(spelled), "--no-plots",
                 "--base", base, "--tip", tip, "--reference", "end_effector", "--lambda0",
                 "0.005", "--length-scale", "0.6", "--locations",
                 f"base,{chain.names[2]}", "--joint-uncertainty",
                 ",".join(map(str, SETTINGS["joint_uncertainties"])),
                 "--translation-uncertainty", "0.003", "--translation-range", "0.5"] + csv) == 0
    a = json.loads((plain / "summary.json").read_text())
    b = json.loads((spelled / "summary.json").read_text())
    assert (a["base_link"], a["tip_link"], a["reference"], a["lambda_0"], a["length_scale"]) == \
        (base, tip, "end_effector", 0.005, 0.6)
    assert a["locations"] == ["base", chain.names[2]] and a["ticks"] == 40
    assert a["uncertainty"] == {"joint": None, "translation": 0.003, "rotation": None,
                                "joints": dict(zip(chain.names, SETTINGS["joint_uncertainties"]))}
    assert any("recorded on /singularity_monitor/config" in n for n in a["notes"])
    assert a["joints"] == b["joints"] and a["virtual_joints"] == b["virtual_joints"]
    # and tick for tick what the live monitor published (repr-exact floats in the bag)
    import csv as csvmod

    rows = list(csvmod.DictReader((plain / "margins.csv").open()))
    for row, msg in zip(rows, published):
        got = [float(row[f"margin/{j}"]) for j in chain.names]
        np.testing.assert_allclose(got, list(msg.position), rtol=5e-10)
        got = [float(row[f"certified/{j}"]) for j in chain.names]
        np.testing.assert_allclose(got, list(msg.effort), rtol=5e-10)
    for key in ("certified_scale", "box_outcome"):  # the box used the recorded errors
        assert [r[key] for r in rows] == \
            [r[key] for r in csvmod.DictReader((spelled / "margins.csv").open())]


def _has_csv_flag() -> bool:
    return "--csv" in command_help("replay")


def test_a_foreign_config_topic_is_ignored(tmp_path):
    """Another package's std_msgs/String on a topic named config is not ours: replay falls
    back to its own defaults (parse returns None), and says nothing about it."""
    from singularity_monitor.data.run_config import document, parse

    assert parse("use_sim_time: true") is None and parse('{"a": 1}') is None
    doc = parse(document("r", {"base_link": "b", "tip_link": "t", "lambda_0": 0.1}, ["x"]))
    assert doc == {"robot": "r", "base_link": "b", "tip_link": "t", "lambda_0": 0.1}
