"""replay of a dual-arm bag with several chains (issue 20 §2): ``--params FILE`` with
``chains: [left, right]`` writes OUT/<chain>/, each equal to a one-chain replay of that arm.

The bag is written here (BagWriter): the full PR2 (example-robot-data's, both arms) on
robot_description, and joint_states carrying both arms, partly in one message and partly in
per-arm messages (the merge per chain)."""
from __future__ import annotations

import json
import re

import numpy as np
import pytest
import yaml
from rclpy.serialization import serialize_message
from robots import PR2_FULL, PinArm, pin_lambda_min
from sensor_msgs.msg import JointState
from std_msgs.msg import String
from test_report import CHROMIUM, parse, render

from singularity_monitor.commands.main import main
from singularity_monitor.core.urdf import parse_urdf
from singularity_monitor.data.bag import BagWriter

BASE = "torso_lift_link"
TIPS = {"left": "l_gripper_tool_frame", "right": "r_gripper_tool_frame"}


@pytest.fixture(scope="module")
def dual_arm_bag(tmp_path_factory):
    urdf = PR2_FULL.text()
    robot = parse_urdf(urdf)
    names = {c: list(robot.chain(BASE, tip).names) for c, tip in TIPS.items()}
    bag = tmp_path_factory.mktemp("dual") / "bag"
    rng = np.random.default_rng(20)
    q0 = {c: rng.uniform(-1.0, 1.0, 7) for c in TIPS}
    t0 = 1_700_000_000 * 10**9
    with BagWriter(bag) as w:
        w.add_topic("/robot_description", "std_msgs/msg/String")
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        w.write("/robot_description", serialize_message(String(data=urdf)), t0)
        for k in range(40):
            t = t0 + (k + 1) * 10**7
            qs = {c: q0[c] + 0.03 * k * np.arange(1, 8) / 7 for c in TIPS}
            parts = ([("left", "right")] if k % 3 else [("left",), ("right",)])
            for n, part in enumerate(parts):
                msg = JointState()
                msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t + n * 1000, 10**9)
                msg.name = [j for c in part for j in names[c]] + ["torso_lift_joint"]
                msg.position = [float(x) for c in part for x in qs[c]] + [0.05]
                w.write("/joint_states", serialize_message(msg), t + n * 1000)
    return bag, urdf, names


def params_file(path, **chain_extra):
    chains = {c: {"base_link": BASE, "tip_link": tip} for c, tip in TIPS.items()}
    for c, extra in chain_extra.items():
        chains[c].update(extra)
    doc = {"/**": {"ros__parameters": {"chains": list(TIPS), "lambda_0": 0.02,
                                       "joint_uncertainty": 0.1, **chains}}}
    path.write_text(yaml.safe_dump(doc))
    return path


def test_replay_of_both_arms_equals_a_one_chain_replay_of_each(dual_arm_bag, tmp_path, capsys):
    bag, urdf, names = dual_arm_bag
    params = params_file(tmp_path / "both.yaml", right={"lambda_0": 0.005})
    out = tmp_path / "both"
    assert main(["replay", str(bag), "--out", str(out), "--params", str(params), "--csv",
                 "--no-plots"]) == 0
    printed = capsys.readouterr().out
    assert "== chain left" in printed and "== chain right" in printed
    for chain, tip in TIPS.items():
        one = tmp_path / f"one_{chain}"
        lam0 = "0.005" if chain == "right" else "0.02"
        assert main(["replay", str(bag), "--out", str(one), "--base", BASE, "--tip", tip,
                     "--lambda0", lam0, "--joint-uncertainty", "0.1", "--csv",
                     "--no-plots"]) == 0
        assert (out / chain / "margins.csv").read_bytes() == (one / "margins.csv").read_bytes()
        got = json.loads((out / chain / "summary.json").read_text())
        want = json.loads((one / "summary.json").read_text())
        for key in ("ticks", "messages", "lambda_min", "lambda_0", "bottleneck_joint",
                    "bottleneck_virtual_joint"):
            assert got[key] == want[key], (chain, key)
        assert got["ticks"] == 40 and got["lambda_0"] == float(lam0)
    # and the numbers are Pinocchio's: the first tick of each arm
    rows = {c: (out / c / "margins.csv").read_text().splitlines() for c in TIPS}
    rng = np.random.default_rng(20)
    q0 = {c: rng.uniform(-1.0, 1.0, 7) for c in TIPS}
    for chain, tip in TIPS.items():
        header = rows[chain][0].split(",")
        first = dict(zip(header, rows[chain][1].split(",")))
        want = pin_lambda_min(PinArm(urdf, BASE, tip, names[chain]), q0[chain], "spatial",
                              [0, 1, 2, 3, 4, 5])
        assert float(first["lambda_min"]) == pytest.approx(want, rel=1e-8)  # 10 digits


def test_a_bad_chain_in_the_params_file_is_one_line(dual_arm_bag, tmp_path, capsys):
    bag, _, _ = dual_arm_bag
    params = params_file(tmp_path / "bad.yaml", right={"tip_link": "r_nowhere"})
    assert main(["replay", str(bag), "--out", str(tmp_path / "o"), "--params", str(params),
                 "--no-plots"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "chain 'right': link 'r_nowhere'" in err, err
    params = params_file(tmp_path / "unset.yaml", left={"tip_link": ""})
    assert main(["replay", str(bag), "--out", str(tmp_path / "o"), "--params", str(params),
                 "--no-plots"]) == 2
    assert "chain 'left': set left.base_link and left.tip_link" in capsys.readouterr().err


def test_validate_of_both_arms_equals_a_one_chain_validate_of_each(dual_arm_bag, tmp_path,
                                                                    capsys):
    bag, _, _ = dual_arm_bag
    params = params_file(tmp_path / "both.yaml")
    out = tmp_path / "both"
    assert main(["validate", str(bag), "--out", str(out), "--params", str(params),
                 "--exact-steps", "3", "--no-plots"]) == 0
    assert "== chain right" in capsys.readouterr().out
    for chain, tip in TIPS.items():
        one = tmp_path / f"one_{chain}"
        assert main(["validate", str(bag), "--out", str(one), "--base", BASE, "--tip", tip,
                     "--lambda0", "0.02", "--joint-uncertainty", "0.1", "--exact-steps", "3",
                     "--no-plots"]) == 0
        got = json.loads((out / chain / "summary.json").read_text())
        want = json.loads((one / "summary.json").read_text())
        got.pop("files", None), want.pop("files", None)
        assert json.dumps(got, sort_keys=True, default=str).replace(str(out / chain), "OUT") \
            == json.dumps(want, sort_keys=True, default=str).replace(str(one), "OUT"), chain


def test_fleet_of_both_arms_gives_each_chain_its_replay_minimum(dual_arm_bag, tmp_path,
                                                                capsys):
    import csv

    bag, _, _ = dual_arm_bag
    params = params_file(tmp_path / "both.yaml")
    out = tmp_path / "fleet"
    assert main(["fleet", str(bag), "--out", str(out), "--params", str(params),
                 "--workers", "1"]) == 0
    assert "== chain right" in capsys.readouterr().out
    for chain, tip in TIPS.items():
        one = tmp_path / f"one_{chain}"
        assert main(["replay", str(bag), "--out", str(one), "--base", BASE, "--tip", tip,
                     "--lambda0", "0.02", "--joint-uncertainty", "0.1", "--no-plots"]) == 0
        want = json.loads((one / "summary.json").read_text())
        with open(out / chain / "fleet_summary.csv", newline="") as handle:
            (row,) = list(csv.DictReader(handle))
        assert float(row["lambda_min"]) == pytest.approx(want["lambda_min"]["min"], rel=1e-9)
        assert int(row["ticks"]) == want["ticks"] == 40
    # OUT/report.html: each chain's fleet verdict, whether it enters D from Pinocchio's λmin
    bag_, urdf, names = dual_arm_bag
    cells = parse((out / "report.html").read_text(encoding="utf-8"))
    for chain in TIPS:
        entering = int(_pin_min_lambda(urdf, names, chain) < 0.02)
        row = [t for _, t in cells.row(id=f"chain-{chain}")]
        assert row[1] == f"{BASE} → {TIPS[chain]}"
        assert row[3].split("\n")[0] == (f"1 bag: 1 read, 0 could not be read; {entering} of 1 "
                                         "enter the singular region D."), row[3]
        assert (row[2] == "ERROR") == bool(entering)  # no witness search per tick in a fleet
        assert row[5] == f"{chain}/fleet_report.html"
        link = next(a for tag, a in cells.tags if tag == "a" and a.get("id") == f"link-{chain}")
        assert (out / link["href"]).is_file()


def _pin_min_lambda(urdf, names, chain) -> float:
    """The chain's smallest λmin over the bag's 40 configurations, from Pinocchio."""
    arm = PinArm(urdf, BASE, TIPS[chain], names[chain])
    rng = np.random.default_rng(20)
    q0 = {c: rng.uniform(-1.0, 1.0, 7) for c in TIPS}
    return min(pin_lambda_min(arm, q0[chain] + 0.03 * k * np.arange(1, 8) / 7, "spatial",
                              [0, 1, 2, 3, 4, 5]) for k in range(40))


@pytest.mark.skipif(not CHROMIUM.exists(), reason="headless Chromium is not installed")
@pytest.mark.parametrize("command", ["replay", "validate"])
def test_the_chains_page_leads_with_each_chains_verdict(dual_arm_bag, tmp_path, capsys,
                                                       command):
    """OUT/report.html of a two-chain run, rendered in headless Chromium: one row per chain
    with that chain's own banner (the right arm's λ0 is set above its smallest λmin, which
    Pinocchio gives, so it enters D: ERROR; the left arm's below it: outside D), the worst
    level heading the page, and links that open each chain's page."""
    bag, urdf, names = dual_arm_bag
    lam = {c: _pin_min_lambda(urdf, names, c) for c in TIPS}
    params = params_file(tmp_path / "p.yaml", left={"lambda_0": 0.5 * lam["left"]},
                         right={"lambda_0": 1.5 * lam["right"]})
    out = tmp_path / "out"
    extra = ["--exact-steps", "3"] if command == "validate" else []
    assert main([command, str(bag), "--out", str(out), "--params", str(params), "--no-plots",
                 *extra]) == 0
    assert f"every chain's verdict: {out / 'report.html'}" in capsys.readouterr().out
    dom, probe, shot = render(out / "report.html", tmp_path / "browser")
    assert probe["ready"] == "complete"
    cells = parse(dom)
    for chain, first in (("left", "Stays outside the singular region D"),
                         ("right", "ENTERS the singular region D")):
        row = [t for _, t in cells.row(id=f"chain-{chain}")]
        page = (out / chain / "report.html").read_text(encoding="utf-8")
        level = re.search(r'class="verdict (\w+)"', page).group(1)
        assert row[0] == chain and row[1] == f"{BASE} → {TIPS[chain]}"
        assert row[2] == {"ok": "OK", "warn": "WARN", "bad": "ERROR"}[level]
        assert row[3].startswith(first), (chain, row[3])
        banner = json.loads((out / chain / "summary.json").read_text())["verdict"]["lines"]
        assert row[3].split("\n") == banner
        link = next(a for tag, a in cells.tags if tag == "a" and a.get("id") == f"link-{chain}")
        assert (out / link["href"]).resolve() == (out / chain / "report.html").resolve()
    assert cells.row(id="chain-right")[2][1] == "ERROR"
    assert re.search(r'class="verdict bad" id="verdict"', dom)
    from PIL import Image

    with Image.open(shot) as im:  # the banner tinted red by the page's own stylesheet
        top = np.asarray(im.convert("RGB"))[:400].reshape(-1, 3)
    assert np.all(top == (253, 236, 234), axis=1).sum() > 5000
