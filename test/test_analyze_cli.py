"""`python -m singularity_monitor analyze --json` as a subprocess: the JSON shape of the issue and
values that agree with finite differences of lambda_min computed from Pinocchio's Jacobian
(numpy.linalg.eigvalsh); bad input exits 2 with one line on stderr and no traceback."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pace
import pytest
from paths import REPO
from robots import (
    ERD_ARMS,
    PinArm,
    arm_case,
    fd_joint_lambda,
    fd_virtual_lambda,
    our_chain,
    pin_lambda_min,
    random_configurations,
)

pytestmark = pytest.mark.slow

PANDA = next(a for a in ERD_ARMS if a.name == "panda")


def analyze(*args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "singularity_monitor", "analyze", *args],
                          capture_output=True, text=True,
                          timeout=pace.timeout(120), env=env, cwd=REPO)


def check_shape(doc: dict, joint_names: list[str], locations: list[str]) -> None:
    """The issue's shape: {lambda_min, lambda_0, singular, joints: [{name, dlambda, margin}],
    virtual_joints: [{after, axis, dlambda, margin}]} (further keys are allowed)."""
    assert {"lambda_min", "lambda_0", "singular", "joints", "virtual_joints"} <= set(doc)
    assert isinstance(doc["lambda_min"], float) and isinstance(doc["lambda_0"], float)
    assert isinstance(doc["singular"], bool)
    assert [j["name"] for j in doc["joints"]] == joint_names
    for item in doc["joints"] + doc["virtual_joints"]:
        assert isinstance(item["dlambda"], float)
        assert item["margin"] is None or (isinstance(item["margin"], float) and item["margin"] >= 0)
    axes = ["tx", "ty", "tz", "rx", "ry", "rz"]
    assert [(v["after"], v["axis"]) for v in doc["virtual_joints"]] == [
        (loc, ax) for loc in locations for ax in axes]


def check_values(doc: dict, name: str, q: np.ndarray, lam0: float) -> None:
    text, base, tip = arm_case(name)
    chain = our_chain(text, base, tip)
    pa = PinArm(text, base, tip, chain.names)
    lam = pin_lambda_min(pa, q, "spatial", [0, 1, 2, 3, 4, 5])
    assert doc["lambda_min"] == pytest.approx(lam, rel=1e-9)
    assert doc["lambda_0"] == lam0 and doc["singular"] == (lam < lam0)
    for items, fd in ((doc["joints"], fd_joint_lambda(pa, q, "spatial", "full")),
                      (doc["virtual_joints"],
                       fd_virtual_lambda(name, chain, q, "spatial", "full"))):
        got = np.array([v["dlambda"] for v in items])
        np.testing.assert_allclose(got, fd, atol=1e-6)
        for item, d in zip(items, fd):
            if abs(d) > 1e-3:
                assert item["margin"] == pytest.approx(abs((lam0 - lam) / d), rel=1e-5)
            elif abs(d) < 1e-12 and item["margin"] is not None:
                pytest.fail(f"{item}: dlambda is 0 but the margin is bounded")


def test_pr2_json_shape_and_values():
    q = np.array([0.3, 0.2, 1.0, -1.2, 0.5, -0.8, 0.1])
    proc = analyze("--positions", ",".join(map(str, q)), "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    text, base, tip = arm_case("pr2")
    chain = our_chain(text, base, tip)
    check_shape(doc, chain.names, ["base"] + chain.names)
    check_values(doc, "pr2", q, 0.01)
    assert doc["joints"][-1]["margin"] is None  # lambda'_7 = 0 for the spatial Jacobian


def test_panda_json_with_options():
    text, base, tip = arm_case("panda")
    chain = our_chain(text, base, tip)
    q = random_configurations(chain, np.random.default_rng(8), 1)[0]
    proc = analyze("--urdf", str(PANDA.path()), "--base", base, "--tip", tip, "--lambda0", "0.002",
                   "--locations", f"base,{chain.names[2]}",
                   "--positions=" + ",".join(repr(float(v)) for v in q), "--json")
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    check_shape(doc, chain.names, ["base", chain.names[2]])
    pa = PinArm(text, base, tip, chain.names)
    lam = pin_lambda_min(pa, q, "spatial", [0, 1, 2, 3, 4, 5])
    assert doc["lambda_min"] == pytest.approx(lam, rel=1e-9)
    vfd = fd_virtual_lambda("panda", chain, q, "spatial", "full").reshape(-1, 6)
    expected = np.concatenate([vfd[0], vfd[3]])
    np.testing.assert_allclose([v["dlambda"] for v in doc["virtual_joints"]], expected, atol=1e-6)
    np.testing.assert_allclose([v["dlambda"] for v in doc["joints"]],
                               fd_joint_lambda(pa, q, "spatial", "full"), atol=1e-6)


def test_table_output_names_the_bottleneck():
    proc = analyze("--positions", "0.3,0.2,1.0,-1.2,0.5,-0.8,0.1")
    assert proc.returncode == 0, proc.stderr
    assert "lambda_min" in proc.stdout and "bottleneck joint" in proc.stdout


@pytest.mark.parametrize("args, words", [
    (["--positions", "0,0,0"], ["got 3 values", "7 moving joints"]),
    (["--positions", "0,0,nan,0,0,0,0"], ["finite"]),
    (["--positions", "a,b"], ["not a comma-separated list"]),
    (["--positions", "0,0,0,0,0,0,0", "--tip", "no_such_link"], ["no_such_link"]),
    (["--positions", "0,0,0,0,0,0,0", "--base", "l_gripper_tool_frame", "--tip",
      "torso_lift_link"], ["no chain"]),
    (["--positions", "0,0,0,0,0,0,0", "--base", "l_wrist_roll_link"], ["no moving joint"]),
    (["--positions", "0,0,0,0,0,0,0", "--urdf", "/nonexistent.urdf", "--base", "a", "--tip", "b"],
     ["cannot read urdf"]),
    (["--positions", "0", "--urdf", "BAD_URDF", "--base", "a", "--tip", "b"], ["not well-formed"]),
    (["--positions", "0,0,0,0,0,0,0", "--urdf", str(REPO / "package.xml")], ["--base"]),
    (["--positions", "0,0,0,0,0,0,0", "--locations", "base,nope"], ["unknown location"]),
    (["--positions", "0,0,0,0,0,0,0", "--lambda0", "-1"], ["lambda0"]),
    (["--positions", "0,0,0,0,0,0,0", "--rows", "diagonal"], ["rows"]),
    (["--positions", "0,0,0,0,0,0,0", "--bogus"], ["unrecognized"]),
])
def test_bad_input_exits_2_with_one_line(args, words, tmp_path):
    if "BAD_URDF" in args:
        bad = tmp_path / "bad.urdf"
        bad.write_text("<robot><link name='a'></robot>")
        args = [str(bad) if a == "BAD_URDF" else a for a in args]
    proc = analyze(*args)
    assert proc.returncode == 2, (proc.stdout, proc.stderr)
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    error_lines = [line for line in lines if "error:" in line]
    assert len(error_lines) == 1, proc.stderr
    assert len(lines) == 1, proc.stderr  # argparse's errors too (OneLineParser: no usage)
    message = error_lines[0].lower()
    for word in words:
        assert word.lower() in message, message
    assert proc.stdout == ""
