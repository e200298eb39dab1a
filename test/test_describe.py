"""Onboarding a new arm (issue 20 §1): `describe` lists a URDF's chains and writes a params file
the monitor accepts; "not in the URDF" names the closest links; xacro files load; the n < 6
advice is settings the core accepts; a multi-line -p robot_description gets a hint.

Independent sides: the chains' joints are the ones test/robots.py states by hand for each arm;
the reach is the sum of the joint origins' lengths read from the XML here; lambda_min is
Pinocchio's J (test/robots.py), never the package's.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET

import numpy as np
import pace
import pytest
import yaml
from cli_checks import bad_usage, one_line
from paths import REPO, erd_robots
from robots import ERD_ARMS, ROW_INDICES, PinArm, our_chain, pin_lambda_min

from singularity_monitor.commands.main import main
from singularity_monitor.core.describe import describe
from singularity_monitor.core.margins import MarginModel, MarginSettings, NoteCode
from singularity_monitor.core.urdf import load_urdf, parse_urdf
from singularity_monitor.errors import UrdfError

#: the Solo12 leg's normal standing pose (issue 20): inside D with lambda_0 0.01 and scale 1
SOLO_POSE = [0.1, 0.8, -1.6]


def _solo_path():
    return erd_robots() / "solo_description" / "robots" / "solo12.urdf"


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_solo_legs_are_the_chains_and_their_settings_are_accepted():
    text = _solo_path().read_text(encoding="utf-8")
    d = describe(parse_urdf(text))
    assert [(c.base_link, c.tip_link) for c in d.chains] == [
        ("base_link", f"{leg}_FOOT") for leg in ("FL", "FR", "HL", "HR")]
    root = ET.fromstring(text)
    origins = {j.get("name"): j.find("origin").get("xyz") for j in root.findall("joint")}
    for c in d.chains:
        leg = c.tip_link[:2]
        assert c.joints == (f"{leg}_HAA", f"{leg}_HFE", f"{leg}_KFE")
        # reach: the lengths of the joint origins after the first joint, from the XML
        lengths = [np.linalg.norm([float(v) for v in origins[n].split()])
                   for n in (f"{leg}_HFE", f"{leg}_KFE", f"{leg}_ANKLE")]
        assert math.isclose(c.reach, float(sum(lengths)), rel_tol=1e-12)
        s = c.settings
        assert (s.rows, s.reference) == ("translation", "end_effector")
        assert s.length_scale == float(f"{c.reach:.2g}")
    # the suggested settings are accepted, with no rank-deficiency note, and the leg's normal
    # pose is outside D (with lambda_0 0.01 and scale 1 it is inside: lambda_min 0.0093)
    c = d.chains[0]
    chain = our_chain(text, c.base_link, c.tip_link)
    model = MarginModel(chain, MarginSettings(lambda_0=c.settings.lambda_0,
                                              reference=c.settings.reference,
                                              rows=c.settings.rows,
                                              length_scale=c.settings.length_scale))
    assert model.note(NoteCode.RANK_DEFICIENT) is None
    pin = PinArm(text, c.base_link, c.tip_link, list(chain.names))
    raw = pin_lambda_min(pin, np.array(SOLO_POSE), "end_effector", ROW_INDICES["translation"])
    assert raw < 0.01  # the friction point: unscaled, the normal pose is "singular"
    assert raw / c.settings.length_scale ** 2 > c.settings.lambda_0
    assert not model.evaluate(SOLO_POSE).singular


def test_rank_deficient_note_names_settings_that_are_accepted():
    """A 3-joint leg with the default 6 rows: the note's advice, taken, is accepted."""
    chain = our_chain(_solo_path().read_text(encoding="utf-8"), "base_link", "FL_FOOT")
    note = MarginModel(chain).note(NoteCode.RANK_DEFICIENT)
    assert note is not None and "rows=translation with reference=end_effector" in str(note)
    advised = MarginModel(chain, MarginSettings(rows="translation", reference="end_effector"))
    assert advised.note(NoteCode.RANK_DEFICIENT) is None


@pytest.mark.parametrize("arm", ERD_ARMS, ids=lambda a: a.name)
def test_every_known_arm_is_among_the_suggestions(arm):
    """The chain test/robots.py names for each arm (its moving joints) is suggested, from the
    same base, and the suggested tip's chain is accepted by the loader."""
    text = arm.text()
    expected = our_chain(text, arm.base, arm.tip).names
    d = describe(parse_urdf(text))
    assert any(list(c.joints) == expected for c in d.chains), [c.joints for c in d.chains]
    assert d.chains[0].joints == tuple(expected)  # the arm comes first, before any finger
    for c in d.chains:
        assert list(parse_urdf(text).chain(c.base_link, c.tip_link).names) == list(c.joints)


def test_pr2_arms_come_first():
    text = (erd_robots() / "pr2_description" / "urdf" / "pr2.urdf").read_text(encoding="utf-8")
    d = describe(parse_urdf(text))
    assert {(c.base_link, c.tip_link) for c in d.chains[:2]} == {
        ("torso_lift_link", "l_gripper_tool_frame"), ("torso_lift_link", "r_gripper_tool_frame")}
    assert all(c.settings.rows == "full" for c in d.chains[:2])


def test_describe_cli_text_json_and_params_file(capsys, tmp_path):
    path = str(_solo_path())
    code, out, err = _run(capsys, "describe", "--urdf", path)
    assert code == 0 and err == ""
    assert "base_link -> FL_FOOT: 3 joints" in out and "FL_KFE" in out
    params = yaml.safe_load(out[out.index("/**:"):])["/**"]["ros__parameters"]
    assert params["robot_description"] == ""  # printed: the topic path
    assert (params["rows"], params["reference"]) == ("translation", "end_effector")

    code, out, _ = _run(capsys, "describe", "--urdf", path, "--json")
    doc = json.loads(out)
    assert code == 0 and doc["robot"] == "solo" and len(doc["chains"]) == 4
    assert {j["name"] for j in doc["joints"]} == {j.get("name") for j in
                                                  ET.parse(path).getroot().findall("joint")}

    out_file = tmp_path / "solo.yaml"
    code, out, _ = _run(capsys, "describe", "--urdf", path, "--base", "base_link", "--tip",
                        "HR_FOOT", "--params-out", str(out_file))
    assert code == 0 and str(out_file) in out
    params = yaml.safe_load(out_file.read_text())["/**"]["ros__parameters"]
    assert params["tip_link"] == "HR_FOOT"
    # the embedded URDF is the file, exactly (a YAML literal block)
    assert params["robot_description"].strip() == _solo_path().read_text().strip()


@pytest.mark.parametrize("argv, words", [
    (["describe"], ["--urdf"]),
    (["describe", "--urdf", "/nonexistent/arm.urdf"], ["arm.urdf"]),
    (["describe", "--urdf", "SOLO", "--base", "base_link"], ["--tip"]),
    (["describe", "--urdf", "SOLO", "--base", "base_link", "--tip", "FL_FOOTT"],
     ["FL_FOOTT", "closest", "'FL_FOOT'"]),
    (["describe", "--urdf", "SOLO", "--params-out", "/nonexistent/dir/x.yaml"],
     ["--params-out"]),
])
def test_describe_bad_usage_is_one_line(capsys, argv, words):
    argv = [str(_solo_path()) if a == "SOLO" else a for a in argv]
    try:
        err = bad_usage(capsys, argv)
    except SystemExit as exc:  # argparse's own (a missing --urdf)
        assert exc.code == 2
        err = capsys.readouterr().err
    for word in words:
        assert word.lower() in err.lower(), err


def test_not_in_the_urdf_names_the_closest():
    robot = load_urdf(str(_solo_path()))
    with pytest.raises(UrdfError) as info:
        robot.chain("base_lnk", "FL_FOOT")
    assert "closest: 'base_link'" in str(info.value) and "\n" not in str(info.value)
    with pytest.raises(ValueError) as info:
        our_chain(_solo_path().read_text(), "base_link", "FL_FOOT").location_index("FL_HFEE")
    assert "closest: 'FL_HFE'" in str(info.value)


XACRO = """<?xml version="1.0"?>
<robot name="two" xmlns:xacro="http://www.ros.org/wiki/xacro">
  <xacro:property name="l" value="0.25"/>
  <xacro:macro name="link_joint" params="i parent">
    <link name="l${i}"/>
    <joint name="j${i}" type="revolute"><parent link="${parent}"/><child link="l${i}"/>
      <origin xyz="${l} 0 0"/><axis xyz="0 0 1"/>
      <limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
  </xacro:macro>
  <link name="base"/>
  <xacro:link_joint i="1" parent="base"/>
  <xacro:link_joint i="2" parent="l1"/>
  <xacro:link_joint i="3" parent="l2"/>
  <xacro:include filename="INCLUDE"/>
</robot>
"""


def test_xacro_is_a_urdf(tmp_path, capsys):
    inc = tmp_path / "tool.xacro"
    inc.write_text('<robot xmlns:xacro="http://www.ros.org/wiki/xacro"><link name="tool"/>'
                   '<joint name="tj" type="fixed"><parent link="l3"/><child link="tool"/>'
                   '<origin xyz="${l} 0 0"/></joint></robot>')
    path = tmp_path / "two.urdf.xacro"
    path.write_text(XACRO.replace("INCLUDE", str(inc)))
    chain = load_urdf(str(path)).chain("base", "tool")
    assert chain.names == ["j1", "j2", "j3"]
    assert np.allclose(chain.tip[:3, 3], [1.0, 0, 0], atol=0, rtol=0)  # 4 x 0.25, from ${l}
    code, out, _ = _run(capsys, "describe", "--urdf", str(path))
    assert code == 0 and "base -> tool: 3 joints" in out
    # $(find pkg) of a package the ament index does not hold: one line that says what to do
    path.write_text(XACRO.replace("INCLUDE", "$(find no_such_pkg_xyz)/urdf/tool.xacro"))
    err = bad_usage(capsys, ["analyze", "--urdf", str(path), "--base", "base", "--tip", "l3",
                             "--positions", "0,0,0"])
    assert "no_such_pkg_xyz" in err and "ament index" in err
    # an undefined name: one line naming it
    path.write_text(XACRO.replace("${l} 0 0", "${length} 0 0").replace(
        '<xacro:include filename="INCLUDE"/>', ""))
    err = bad_usage(capsys, ["describe", "--urdf", str(path)])
    assert "length" in err and str(path) in err


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.mark.ros
def test_multi_line_robot_description_parameter_says_what_to_do():
    text = (erd_robots() / "tiago_description" / "robots" / "tiago.urdf").read_text()
    proc = subprocess.run([sys.executable, "-m", "singularity_monitor", "monitor", "--ros-args",
                           "-p", f"robot_description:={text}"], cwd=REPO, env=_env(),
                          capture_output=True, text=True, timeout=pace.timeout(120))
    one_line(proc.returncode, proc.stderr, "robot_description", "params file", "describe",
             "robot_description topic")


@pytest.mark.ros
def test_describe_params_file_runs_the_live_monitor(ros_context, tmp_path, capsys):
    """URDF -> describe --params-out -> the monitor process with that file alone -> a tick
    whose lambda_min is Pinocchio's, outside D at the leg's normal pose."""
    import rclpy
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    params = tmp_path / "solo.yaml"
    assert _run(capsys, "describe", "--urdf", str(_solo_path()), "--params-out",
                str(params))[0] == 0
    proc = subprocess.Popen([sys.executable, "-m", "singularity_monitor", "monitor", "--ros-args",
                             "--params-file", str(params), "-p", "publish_period:=0.2"],
                            cwd=REPO, env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    node = rclpy.create_node("describe_test", context=ros_context)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    diags: list[DiagnosticArray] = []
    node.create_subscription(DiagnosticArray, "/diagnostics", diags.append, 50)
    js = node.create_publisher(JointState, "joint_states", 10)
    text = _solo_path().read_text()
    names = ["FL_HAA", "FL_HFE", "FL_KFE"]
    scale = yaml.safe_load(params.read_text())["/**"]["ros__parameters"]["length_scale"]
    expected = pin_lambda_min(PinArm(text, "base_link", "FL_FOOT", names), np.array(SOLO_POSE),
                              "end_effector", ROW_INDICES["translation"]) / scale ** 2

    def status():
        for arr in diags[::-1]:
            st = {s.name: s for s in arr.status}
            lam = st.get("singularity_monitor: lambda_min")
            if lam is not None and {k.key: k.value for k in lam.values}.get("ticks", "0") != "0":
                return lam
        return None

    try:
        end = time.monotonic() + pace.timeout(90)  # a cold numba cache in the child: compiles first
        while status() is None:
            assert proc.poll() is None, f"monitor exited: {proc.communicate()[1]}"
            assert time.monotonic() < end, "no tick from the monitor"
            msg = JointState(name=names, position=SOLO_POSE)
            msg.header.stamp = Time(sec=1)
            js.publish(msg)
            ex.spin_once(timeout_sec=0.1)
        lam = status()
        values = {k.key: k.value for k in lam.values}
        assert lam.level == DiagnosticStatus.OK, lam.message
        assert math.isclose(float(values["lambda_min"]), expected, rel_tol=1e-9)
        assert lam.hardware_id == "solo"
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            _, err = proc.communicate(timeout=pace.timeout(20))
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
        ex.shutdown()
        node.destroy_node()
    assert proc.returncode == 0 and "Traceback" not in err, err


def test_describe_chains_writes_a_two_arm_params_file_the_node_runs(capsys, tmp_path):
    """Both arms of an arm no other test uses (TIAGo Pro): describe --chains left=1,right=2
    --params-out -> rcl's own params-file parser -> a node with both chains, each the arm the
    URDF loader reads between those links (joint names stated here by hand), and the offline
    reader (replay/validate --params) sees the same chains."""
    import rclpy

    from singularity_monitor.core.urdf import load_urdf
    from singularity_monitor.live.chains import chain_configs_from_params
    from singularity_monitor.ros.monitor import MonitorNode

    urdf = erd_robots() / "tiago_pro_description" / "robots" / "tiago_pro.urdf"
    params = tmp_path / "tiago_pro.yaml"
    code, out, err = _run(capsys, "describe", "--urdf", str(urdf), "--chains", "left=1,right=2",
                          "--params-out", str(params))
    assert code == 0, err
    want = {side: ("torso_lift_link", f"gripper_{side}_base_link",
                   tuple(f"arm_{side}_{k}_joint" for k in range(1, 8)))
            for side in ("left", "right")}
    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["--ros-args", "--params-file", str(params)],
               domain_id=int(os.environ.get("ROS_DOMAIN_ID", "0")))
    try:
        mon = MonitorNode("tiago_pro_monitor", context=ctx)
        try:
            got = {io.name: (io.state.model.chain.base_link, io.state.model.chain.tip_link,
                             tuple(io.state.model.chain.names)) for io in mon.chains}
        finally:
            mon.destroy_node()
    finally:
        rclpy.shutdown(context=ctx)
    assert got == want
    robot = load_urdf(str(urdf))
    assert all(robot.chain(b, t).names == list(n) for b, t, n in want.values())
    offline = chain_configs_from_params(yaml.safe_load(params.read_text())["/**"]
                                        ["ros__parameters"])
    assert {c: (k.base_link, k.tip_link) for c, k in offline.items()} == \
        {c: w[:2] for c, w in want.items()}
