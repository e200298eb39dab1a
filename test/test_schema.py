"""The per-tick schema is the single source of every output: a field added to it appears in
analyze's table and JSON, replay's columns and summary, the monitor's statuses -- with no other
edit. This is the worked example of docs/design.md (the condition number sigma_max/sigma_min,
from the eigenvalues the kernel already returns), checked against Pinocchio's J."""
from __future__ import annotations

import csv
import io
import json

import numpy as np
import pytest
from cli_help import command_help
from robots import PinArm, pr2_arm_text

BASE, TIP = "torso_lift_link", "l_gripper_tool_frame"


def condition_number_field():
    from singularity_monitor.core.schema import OutputField, Scope

    # --- the worked example, as docs/design.md writes it ---------------------------------
    return OutputField(
        "condition_number", Scope.TICK, "sigma_max / sigma_min of J (1 = isotropic)", "1",
        lambda raw: np.sqrt(raw.eigenvalues[:, -1] / raw.eigenvalues[:, 0]),
        label="κ(J)", status_key="condition_number", reduce="max")


@pytest.fixture
def with_condition_number(monkeypatch):
    from singularity_monitor.core import schema

    monkeypatch.setattr(schema, "FIELDS", schema.FIELDS + (condition_number_field(),))


def _pin_condition(q) -> float:
    arm = PinArm(pr2_arm_text(), BASE, TIP, [
        "l_shoulder_pan_joint", "l_shoulder_lift_joint", "l_upper_arm_roll_joint",
        "l_elbow_flex_joint", "l_forearm_roll_joint", "l_wrist_flex_joint", "l_wrist_roll_joint"])
    s = np.linalg.svd(arm.jacobian(np.asarray(q, dtype=float), "spatial"), compute_uv=False)
    return float(s[0] / s[-1])


def test_analyze_shows_the_new_field(with_condition_number, capsys):
    from singularity_monitor.commands.main import main

    q = [0.3, 0.2, 1.0, -1.2, 0.5, -0.8, 0.1]
    assert main(["analyze", "--positions", ",".join(map(str, q)), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["condition_number"] == pytest.approx(_pin_condition(q), rel=1e-9)


def test_replay_writes_the_new_column(with_condition_number, tmp_path):
    from paths import REPO

    from singularity_monitor.commands.main import main

    out = tmp_path / "r"
    args = ["replay", str(REPO / "bags" / "reference"), "--out", str(out), "--no-plots"]
    assert main(args + (["--csv"] if _has_csv_flag() else [])) == 0
    rows = list(csv.DictReader(io.StringIO((out / "margins.csv").read_text())))
    assert "condition_number" in rows[0]
    s = json.loads((out / "summary.json").read_text())
    assert "condition_number" in [f["name"] for f in s["fields"]]
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(REPO / "bags" / "reference") as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        for k, (conn, _t, raw) in enumerate(reader.messages(connections=conns)):
            if k in (0, 600, 1199):
                q = store.deserialize_cdr(raw, conn.msgtype).position
                assert float(rows[k]["condition_number"]) == pytest.approx(
                    _pin_condition(q), rel=1e-8)


def _has_csv_flag() -> bool:
    return "--csv" in command_help("replay")


def test_monitor_statuses_carry_the_new_field(with_condition_number):
    from singularity_monitor import resources
    from singularity_monitor.live.monitor_config import MonitorConfig
    from singularity_monitor.live.monitor_state import MonitorState

    state = MonitorState(MonitorConfig(base_link=BASE, tip_link=TIP))
    assert state.set_robot_description(resources.pr2_urdf().read_text()) is None
    names = list(state.model.joint_names)
    q = [0.3, 0.2, 1.0, -1.2, 0.5, -0.8, 0.1]
    assert state.on_joint_state(names, q, now=0.0) is not None
    lam = {s.name: s for s in state.take_statuses(now=0.1)}["singularity_monitor: lambda_min"]
    assert float(lam.value("condition_number")) == pytest.approx(_pin_condition(q), rel=1e-9)


def test_parquet_and_the_fleets_configuration_carry_a_new_field(monkeypatch, tmp_path):
    """margins.parquet gains the column (with its unit), and the fleet's configuration hash
    changes, so every bag's output is recomputed with the new field."""
    import pyarrow.parquet as pq
    from paths import REPO

    from singularity_monitor.commands.main import main
    from singularity_monitor.core import schema
    from singularity_monitor.offline.fleet.resume import config_hash

    before = config_hash({"lambda0": None})
    monkeypatch.setattr(schema, "FIELDS", schema.FIELDS + (condition_number_field(),))
    assert config_hash({"lambda0": None}) != before
    assert main(["replay", str(REPO / "bags" / "reference"), "--out", str(tmp_path),
                 "--no-plots"]) == 0
    field = pq.read_schema(tmp_path / "margins.parquet").field("condition_number")
    assert field.metadata[b"unit"] == b"1"
    values = pq.read_table(tmp_path / "margins.parquet", columns=["condition_number"])
    assert values.num_rows == 1200 and min(values.column(0).to_pylist()) >= 1.0
