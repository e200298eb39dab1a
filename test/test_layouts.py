"""The shipped display files (config/plotjuggler_monitor.xml, config/foxglove_monitor.json,
config/diagnostic_aggregator.yaml) are what tools/make_layouts.py writes today, and they name
what the real monitor node publishes: the node runs in-process (default node name, the
package's params file, the PR2 URDF), the test subscribes to the topics *as the files name
them*, and the element names / indices and the status names must be those in its messages.
The layouts show the guarantee: every margin element's certified radius (effort) beside its
first-order estimate (position), and the uncertainty box's scale and outcome (~/scalars)."""
from __future__ import annotations

import importlib.util
import json
import sys
import time
import xml.etree.ElementTree as ET

import pytest
import yaml
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from paths import REPO
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64

from singularity_monitor import resources
from singularity_monitor.live.monitor_state import DEFAULT_NODE_NAME
from singularity_monitor.ros import monitor
from singularity_monitor.ros.topics import TICK_TOPICS

pytestmark = pytest.mark.ros

CONFIG = REPO / "config"
Q = [0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1]


def _generator():
    path = REPO / "tools" / "make_layouts.py"
    spec = importlib.util.spec_from_file_location("make_layouts", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # a dataclass looks its module up there
    spec.loader.exec_module(module)
    return module


def test_shipped_files_are_generated_from_the_list():
    gen = _generator()
    for name, text in gen.render(gen.elements()).items():
        assert (CONFIG / name).read_text(encoding="utf-8") == text, \
            f"config/{name} is stale: run `python tools/make_layouts.py`"


def _plotjuggler(text: str | None = None) -> tuple[dict[str, list[tuple[str, str]]], set[str]]:
    """curves per topic: [(element, field)], and the subscriber's selected topics."""
    root = ET.fromstring(text if text is not None else
                         (CONFIG / "plotjuggler_monitor.xml").read_text(encoding="utf-8"))
    selected = {t.get("name") for t in root.iter("topic")}
    curves: dict[str, list[tuple[str, str]]] = {}
    topics = sorted(selected, key=len, reverse=True)
    for curve in root.iter("curve"):
        name = curve.get("name")
        topic = next(t for t in topics if name.startswith(t + "/"))
        rest = name[len(topic) + 1:]
        element, _, field = rest.rpartition("/")
        curves.setdefault(topic, []).append((element, field))
    return curves, selected


def _foxglove() -> dict[str, list[tuple[str, str, int | None]]]:
    """series per topic: [(label, field, index or None)]."""
    doc = json.loads((CONFIG / "foxglove_monitor.json").read_text())
    out: dict[str, list[tuple[str, str, int | None]]] = {}
    for _panel_id, config in doc["configById"].items():
        for path in config.get("paths", []):
            topic, _, field = path["value"].partition(".")
            index = None
            if field.endswith("]"):
                field, _, k = field[:-1].partition("[")
                index = int(k)
            out.setdefault(topic, []).append((path["label"], field, index))
    # every panel in configById is placed in the layout tree
    placed, stack = set(), [doc["layout"]]
    while stack:
        node = stack.pop()
        if isinstance(node, str):
            placed.add(node)
        else:
            stack += [node["first"], node["second"]]
    assert placed == set(doc["configById"])
    return out


@pytest.fixture
def published(ros_context):
    """One tick and one /diagnostics array from the real node, on the topics the files name."""
    import rclpy

    params = yaml.safe_load(resources.config_file("monitor.yaml").read_text())["/**"]
    params = params["ros__parameters"]
    mon = monitor.MonitorNode(context=ros_context, parameter_overrides=[
        Parameter("robot_description", value=resources.pr2_urdf().read_text()),
        Parameter("base_link", value=params["base_link"]),
        Parameter("tip_link", value=params["tip_link"]),
        Parameter("locations", value=list(params["locations"])),
        Parameter("publish_period", value=0.2)])
    assert mon.get_name() == DEFAULT_NODE_NAME
    node = rclpy.create_node("layout_test", context=ros_context)
    curves, selected = _plotjuggler()
    got: dict[str, list] = {t: [] for t in selected}
    types = {mon.resolve_topic_name(monitor.LAMBDA_MIN_TOPIC): Float64,
             mon.resolve_topic_name(monitor.JOINT_MARGINS_TOPIC): JointState,
             mon.resolve_topic_name(monitor.GEOMETRY_MARGINS_TOPIC): JointState,
             mon.resolve_topic_name(monitor.SCALARS_TOPIC): JointState,
             monitor.DIAGNOSTICS_TOPIC: DiagnosticArray}
    for topic in selected:  # a topic the node does not publish has no type here: KeyError
        node.create_subscription(types[topic], topic, got[topic].append, 100)
    pub = node.create_publisher(JointState, monitor.JOINT_STATES_TOPIC, 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(mon)
    ex.add_node(node)
    names = mon.state.model.joint_names
    end = time.monotonic() + 20
    try:
        while not all(got.values()):
            assert time.monotonic() < end, {t: len(v) for t, v in got.items()}
            msg = JointState(name=list(names), position=Q)
            msg.header.stamp = Time(sec=1)
            pub.publish(msg)
            ex.spin_once(timeout_sec=0.05)
        yield got
    finally:
        ex.shutdown()
        mon.destroy_node()
        node.destroy_node()


def test_layouts_name_what_the_node_publishes(published):
    curves, selected = _plotjuggler()
    fox = _foxglove()
    assert set(curves) <= selected and set(fox) <= selected | {monitor.DIAGNOSTICS_TOPIC}
    scalars = f"/{DEFAULT_NODE_NAME}/scalars"
    assert scalars in published  # the box is plotted
    for topic, messages in published.items():
        msg = messages[-1]
        if topic == scalars:
            # the box's scale and outcome, by name (PlotJuggler) and by index (Foxglove)
            assert {e for e, _ in curves[topic]} == {"certified_scale", "box_outcome"}
            assert {e for e, _ in curves[topic]} <= set(msg.name) and \
                {f for _, f in curves[topic]} == {"position"}
            for label, field, k in fox[topic]:
                assert field == "position" and msg.name[k] == label, topic
            assert {label for label, _, _ in fox[topic]} == {"certified_scale", "box_outcome"}
        elif isinstance(msg, JointState):
            # PlotJuggler plots a JointState element by name: every name is one the node sends,
            # and together the plots show all of them, each with its certified radius (effort)
            # beside its first-order estimate (position)
            assert {e for e, _ in curves[topic]} == set(msg.name), topic
            assert len(msg.effort) == len(msg.name) > 0, topic  # the node sends the radius
            for field in ("effort", "position"):
                assert {e for e, f in curves[topic] if f == field} == set(msg.name), (topic, field)
            assert {f for _, f in curves[topic]} <= {"position", "velocity", "effort"}
            # Foxglove plots it by index: the label at index k is the node's name k
            for label, field, k in fox[topic]:
                assert field in ("position", "velocity", "effort") and msg.name[k] == label, topic
            for field in ("effort", "position"):
                assert {lb for lb, f, _ in fox[topic] if f == field} == set(msg.name), \
                    (topic, field)
        elif isinstance(msg, Float64):
            assert curves[topic] == [("", "data")], topic
            assert [(f, k) for _, f, k in fox[topic]] == [("data", None)]


def test_aggregator_expects_the_node_statuses(published):
    doc = yaml.safe_load((CONFIG / "diagnostic_aggregator.yaml").read_text())
    params = doc["analyzers"]["ros__parameters"]
    analyzers = [v for v in params.values() if isinstance(v, dict)]
    assert [a["type"] for a in analyzers] == ["diagnostic_aggregator/GenericAnalyzer"]
    sent = {s.name for s in published[monitor.DIAGNOSTICS_TOPIC][-1].status}
    assert set(analyzers[0]["expected"]) == sent
    assert all(name.startswith(p) for p in analyzers[0]["remove_prefix"] for name in sent)


def test_node_name_and_namespace_name_the_topics_ros_resolves(ros_context):
    """Before: make_layouts.py had no node-name or namespace option, though the launch file
    offers both. rclpy resolves the node's own topic names for that name and namespace; the
    files name exactly those, and the aggregator the node's statuses."""
    gen = _generator()
    names = gen.Names(gen.elements(), node="arm_monitor", namespace="left")
    files = gen.render(names)
    _, selected = _plotjuggler(files["plotjuggler_monitor.xml"])
    mon = monitor.MonitorNode("arm_monitor", context=ros_context, namespace="/left")
    try:
        expected = {mon.resolve_topic_name(t) for t in TICK_TOPICS} | {monitor.DIAGNOSTICS_TOPIC}
        assert selected == expected
        assert all(t.startswith("/left/arm_monitor/")
                   for t in expected - {monitor.DIAGNOSTICS_TOPIC})
        fox = json.loads(files["foxglove_monitor.json"])
        paths = {p["value"].partition(".")[0] for c in fox["configById"].values()
                 for p in c.get("paths", [])}
        assert paths <= expected and paths
        agg = yaml.safe_load(files["diagnostic_aggregator.yaml"])["analyzers"]["ros__parameters"]
        assert all(n.startswith(f"{mon.get_name()}: ") for n in agg["arm_monitor"]["expected"])
    finally:
        mon.destroy_node()


def test_bad_node_name_is_one_line(capsys):
    gen = _generator()
    with pytest.raises(SystemExit) as info:
        gen.main(["--node-name", "9 bad", "--out", "/nonexistent"])
    assert info.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--node-name" in err


def test_layouts_for_a_params_file_written_by_describe(tmp_path, capsys):
    """The onboarding path: describe's params file (URDF inside) -> layouts naming that arm's
    joints, as the loader reads them from the URDF."""
    from paths import erd_robots

    from singularity_monitor.commands.main import main
    from singularity_monitor.core.urdf import load_urdf

    urdf = erd_robots() / "solo_description" / "robots" / "solo12.urdf"
    params = tmp_path / "solo.yaml"
    assert main(["describe", "--urdf", str(urdf), "--params-out", str(params)]) == 0
    gen = _generator()
    names = gen.elements(params_file=params)
    assert names["joints"] == load_urdf(str(urdf)).chain("base_link", "FL_FOOT").names
    curves, _ = _plotjuggler(gen.render(names)["plotjuggler_monitor.xml"])
    joints = f"/{DEFAULT_NODE_NAME}/joint_margins"
    assert {e for e, f in curves[joints] if f == "effort"} == {"FL_HAA", "FL_HFE", "FL_KFE"}
    capsys.readouterr()


def test_layouts_of_a_two_chain_params_file_name_what_that_node_publishes(ros_context, tmp_path):
    """Issue 20 §4 with §2: for config/pr2_both_arms.yaml (chains: [left, right]) the files
    name each chain's topics as the real two-chain node creates them (~/left/..., ~/right/...),
    each chain's elements as the URDF loader reads that arm, one PlotJuggler tab per chain, and
    every status the node publishes."""
    from robots import PR2_FULL

    from singularity_monitor.core.urdf import load_urdf

    gen = _generator()
    urdf = tmp_path / "pr2.urdf"
    urdf.write_text(PR2_FULL.text(), encoding="utf-8")
    assert gen.main(["--params", str(REPO / "config" / "pr2_both_arms.yaml"), "--urdf", str(urdf),
                     "--out", str(tmp_path / "out")]) == 0
    files = {p.name: p.read_text(encoding="utf-8") for p in (tmp_path / "out").iterdir()}
    params = yaml.safe_load((REPO / "config" / "pr2_both_arms.yaml").read_text())["/**"]
    params = params["ros__parameters"]
    tips = {c: params[c]["tip_link"] for c in params["chains"]}
    mon = monitor.MonitorNode(context=ros_context, parameter_overrides=[
        Parameter("robot_description", value=PR2_FULL.text()),
        Parameter("chains", value=list(tips)), Parameter("base_link", value=params["base_link"]),
        Parameter("exact_rate", value=0.0)] + [
        Parameter(f"{c}.tip_link", value=t) for c, t in tips.items()])
    try:
        published = {p.topic_name for p in mon.publishers}
        curves, selected = _plotjuggler(files["plotjuggler_monitor.xml"])
        assert selected - {monitor.DIAGNOSTICS_TOPIC} <= published
        for chain, tip in tips.items():
            mine = {mon.resolve_topic_name(f"~/{chain}/{t[2:]}") for t in TICK_TOPICS}
            assert mine <= selected, chain  # every per-tick topic of the chain is plotted
            joints = load_urdf(str(urdf)).chain(params["base_link"], tip).names
            topic = mon.resolve_topic_name(f"~/{chain}/joint_margins")
            assert [e for e, f in curves[topic] if f == "position"] == list(joints)
        root = ET.fromstring(files["plotjuggler_monitor.xml"])
        assert [t.get("tab_name") for t in root.iter("Tab")] == \
            [f"singularity_monitor {c}" for c in tips]
        fox = json.loads(files["foxglove_monitor.json"])
        paths = {p["value"].partition(".")[0] for c in fox["configById"].values()
                 for p in c.get("paths", [])}
        assert paths == selected - {monitor.DIAGNOSTICS_TOPIC}
        agg = yaml.safe_load(files["diagnostic_aggregator.yaml"])["analyzers"]["ros__parameters"]
        sent = {s.name for io in mon.chains for s in io.state.take_statuses(0.0)}
        assert set(agg[mon.get_name()]["expected"]) == sent and len(sent) == 10
    finally:
        mon.destroy_node()
