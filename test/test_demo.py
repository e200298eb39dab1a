"""`python -m singularity_monitor demo` as a subprocess on a tenth of the period: exit 0, the
table, and the bag counted with rosbags (independent reader) against its metadata.yaml."""
from __future__ import annotations

import os
import re
import subprocess
import sys

import pace
import pytest
import yaml
from paths import REPO

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _run(*args, timeout=120):
    timeout = pace.timeout(timeout)  # stated for a quiet machine
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "singularity_monitor", "demo", *args],
                          cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_demo_short_run(tmp_path):
    from rosbags.rosbag2 import Reader

    out = tmp_path / "demo"
    proc = _run("--out", str(out), "--period-fraction", "0.1")
    assert proc.returncode == 0, proc.stderr
    table = proc.stdout
    for label in ("lambda_min min / max", "bottleneck joint", "bottleneck virtual joint",
                  "ticks", "messages dropped"):
        assert label in table
    ticks = int(re.search(r"^ticks\s+(\d+)", table, re.M).group(1))
    assert ticks == 120  # 0.1 of 12 s at 100 Hz
    assert re.search(r"^messages dropped\s+0 ", table, re.M)
    lam = re.search(r"lambda_min min / max\s+([\d.]+) / ([\d.]+)", table)
    assert 0.0 < float(lam.group(1)) <= float(lam.group(2))

    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    expected = {t["topic_metadata"]["name"]: t["message_count"]
                for t in meta["topics_with_message_count"]}
    with Reader(out) as reader:
        counted = {}
        for conn, _, _ in reader.messages():
            counted[conn.topic] = counted.get(conn.topic, 0) + 1
    assert counted == {k: v for k, v in expected.items() if v}
    assert counted["/joint_states"] == ticks
    assert counted["/tracer/target"] == ticks
    assert counted["/robot_description"] == 1
    for t in ("lambda_min", "joint_margins", "geometry_margins"):
        assert counted[f"/singularity_monitor/{t}"] == ticks
    assert "/diagnostics" in expected
    _check_bottleneck_numbers(out, table)


def _check_bottleneck_numbers(bag, table: str) -> None:
    """The joint bottleneck's first-order margin and certified radius are the smallest
    published margin and the radius published with it (read back with rosbags), and its exact
    margin is where the independent kinematics (test/independent.py) reach lambda_0 on one
    side, with no crossing nearer on either side."""
    import numpy as np
    from independent import IndependentArm
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from singularity_monitor import resources

    m = re.search(r"^bottleneck joint\s+(\S+)\s+([\d.]+) rad first-order \(certified "
                  r"([\d.]+), exact ([\d.]+)\)", table, re.M)
    assert m, table
    name, first, cert, exact = m.group(1), *(float(m.group(k)) for k in (2, 3, 4))
    assert cert <= exact
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(bag) as reader:
        by_topic: dict[str, list] = {}
        for c, _t, raw in reader.messages():
            if c.topic in ("/joint_states", "/singularity_monitor/joint_margins"):
                by_topic.setdefault(c.topic, []).append(store.deserialize_cdr(raw, c.msgtype))
    jm = by_topic["/singularity_monitor/joint_margins"]
    j = list(jm[0].name).index(name)
    first_order = np.array([msg.position[j] for msg in jm])
    k = int(np.argmin(first_order))  # no tick of this run is inside the region
    assert round(first_order[k], 4) == first
    assert round(float(jm[k].effort[j]), 4) == cert
    q = np.array(by_topic["/joint_states"][k].position)
    d = resources.pr2_defaults()
    arm = IndependentArm(resources.pr2_urdf().read_text(), d["base_link"], d["tip_link"])
    lam = []
    for sign in (1.0, -1.0):
        qs = np.repeat(q[None], 401, axis=0)
        qs[:, j] += sign * np.linspace(0.0, exact, 401)
        lam.append(arm.lambda_min(qs))
    assert min(v[:-1].min() for v in lam) >= 0.01 - 1e-9  # nothing nearer (at 4 digits)
    # the crossing: exact rounded to 4 digits, so within 5e-5 rad of lambda_0 on one side
    assert min(abs(v[-1] - 0.01) for v in lam) < 5e-5 * 0.5


def test_demo_bad_input_is_one_line(tmp_path):
    proc = _run("--out", str(tmp_path / "x"), "--period-fraction", "-1")
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "period-fraction" in proc.stderr
    assert "Traceback" not in proc.stderr


@pytest.mark.parametrize("kind", ["fifo", "device", "too large"])
def test_demo_urdf_must_be_a_bounded_regular_file(tmp_path, kind):
    """Before: --urdf was read with read_text(): a FIFO blocked the command forever and
    /dev/zero grew memory without end. Now one line, exit 2, at once."""
    from singularity_monitor.core.urdf import MAX_URDF_BYTES

    if kind == "fifo":
        path = tmp_path / "urdf.fifo"
        os.mkfifo(path)
    elif kind == "device":
        path = "/dev/zero"
    else:
        path = tmp_path / "big.urdf"
        with open(path, "wb") as f:
            f.truncate(MAX_URDF_BYTES + 1)  # sparse: no disk used
    proc = _run("--out", str(tmp_path / "x"), "--urdf", str(path), "--base", "a", "--tip", "b",
                timeout=pace.timeout(60))
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "--urdf" in proc.stderr, proc.stderr
    assert {"fifo": "FIFO", "device": "character device", "too large": "limit"}[kind] \
        in proc.stderr


def test_demo_bad_ros_args_are_one_line(tmp_path):
    """Before: the demo initialised its Context itself, so rcl's own ERROR line came out too
    (two lines for one bad remapping rule)."""
    proc = _run("--out", str(tmp_path / "x"), "--ros-args", "-r", "bad rule", timeout=60)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.strip().count("\n") == 0 and "bad --ros-args" in proc.stderr, \
        proc.stderr


def test_demo_with_the_papers_joint_offset_reports_the_singular_ticks(tmp_path):
    """delta theta_4 = 0.1 rad (the paper's Fig. 9 experiment): the table's count of ticks in
    the singular region equals the recorded lambda_min values below lambda_0 (read back with
    rosbags), and the bottleneck is taken outside the region (a positive margin)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    out = tmp_path / "offset"
    proc = _run("--out", str(out), "--ros-args", "-p",
                "joint_offsets:=[0.0, 0.0, 0.0, 0.1, 0.0, 0.0, 0.0]")
    assert proc.returncode == 0, proc.stderr
    ts = get_typestore(Stores.ROS2_JAZZY)
    with Reader(out) as reader:
        conns = [c for c in reader.connections if c.topic == "/singularity_monitor/lambda_min"]
        lams = [ts.deserialize_cdr(raw, c.msgtype).data for c, _, raw in
                reader.messages(connections=conns)]
    inside = sum(1 for v in lams if v < 0.01)
    m = re.search(r"^ticks in singular region\s+(\d+) of (\d+)", proc.stdout, re.M)
    assert m and int(m.group(1)) == inside and int(m.group(2)) == len(lams)
    joint = re.search(r"^bottleneck joint\s+(\S+)\s+([\d.]+) rad", proc.stdout, re.M)
    assert inside > 0 and "ENTERS" in proc.stdout  # as in the paper: 0.1 rad > the 0.086 bound
    assert joint and float(joint.group(2)) > 0.0


def test_demo_on_another_arm_then_replay_with_no_flags(tmp_path):
    """`demo --urdf ur5.urdf --base --tip`: the tracer's curve follows the UR5's workspace, the
    monitor's configuration is recorded, and `replay BAG` needs no flags for this arm; its
    lambda_min equals Pinocchio's at the recorded joint_states (read with rosbags)."""
    import json

    import numpy as np
    from robots import ERD_ARMS, PinArm, arm_case, pin_lambda_min
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ur5 = next(a for a in ERD_ARMS if a.name == "ur5")
    out = tmp_path / "demo"
    proc = _run("--out", str(out), "--period-fraction", "0.05", "--urdf", str(ur5.path()),
                "--base", ur5.base, "--tip", ur5.tip)
    assert proc.returncode == 0, proc.stderr
    assert re.search(r"^messages dropped\s+0 ", proc.stdout, re.M)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    rep = subprocess.run([sys.executable, "-m", "singularity_monitor", "replay", str(out),
                          "--out", str(tmp_path / "r"), "--no-plots"], cwd=REPO, env=env,
                         capture_output=True, text=True, timeout=pace.timeout(120))
    assert rep.returncode == 0, rep.stderr
    s = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert (s["robot"], s["base_link"], s["tip_link"]) == ("ur5", ur5.base, ur5.tip)
    text, base, tip = arm_case("ur5")
    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(out) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        qs = [np.array(store.deserialize_cdr(raw, c.msgtype).position)
              for c, _t, raw in reader.messages(connections=conns)]
    names = [j for j in s["joints"]]
    pin = PinArm(text, base, tip, names)
    lam = min(pin_lambda_min(pin, q, "spatial", [0, 1, 2, 3, 4, 5]) for q in qs)
    assert s["lambda_min"]["min"] == np.float64(lam) or abs(s["lambda_min"]["min"] - lam) < 1e-12


def test_demo_stopped_at_start_takes_no_step(tmp_path):
    """A stop already set when the demo starts (Ctrl-C during start-up) takes no step and ends
    the run as at its end: a result with no tick and no bottleneck, the bag finalised (the
    split run_demo's result step without ticks)."""
    from singularity_monitor.ros.demo import run_demo
    from singularity_monitor.ros.spin import StopRequest

    stop = StopRequest()  # not installed: set as its handler sets it on SIGINT
    stop.signal = "SIGINT"
    stop.event.set()
    result = run_demo(tmp_path / "demo", period_fraction=0.1, stop=stop)
    assert result.interrupted == "SIGINT"
    assert result.ticks == 0 and result.steps == 0
    assert result.bottleneck_joint is None and result.bottleneck_virtual is None
    assert (tmp_path / "demo" / "metadata.yaml").is_file()
