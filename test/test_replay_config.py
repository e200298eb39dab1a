"""A bag's recorded monitor configuration (``~/config``) is untrusted input: a value of the
wrong type or range is ignored with a note (the default decides), never a traceback, except a
stated uncertainty: the box is a claim about it, so a bad one is refused in one line (exit 2)
unless the command line gives the value (issue 16); a message that is not a std_msgs/String is
one line naming the config topic. Real MCAP bags
written with the package's writer and CDR encoder; replay runs in-process through
commands.main; the expected values are the documented defaults, written out."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from robots import pr2_arm_text
from test_replay import PR2_JOINTS

from singularity_monitor.data.parquet import CONFIG_KEY

T0 = 1_700_000_000_000_000_000
CONFIG = "/singularity_monitor/config"


def config_bag(path: Path, config: str | bytes, n: int = 60) -> Path:
    """A PR2 left-arm bag: robot_description, n joint_states and one message on ~/config
    (``config``: the JSON text, or raw bytes for a message that is not a String)."""
    from singularity_monitor.data.bag import BagWriter, encode

    w = BagWriter(path)
    latched = {"durability": "transient_local", "depth": 1}
    w.add_topic("/robot_description", "std_msgs/msg/String", latched)
    w.add_topic(CONFIG, "std_msgs/msg/String", latched)
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    w.write("/robot_description", encode("std_msgs/msg/String", {"data": pr2_arm_text()}), T0)
    w.write(CONFIG, config if isinstance(config, bytes)
            else encode("std_msgs/msg/String", {"data": config}), T0 + 1)
    for k in range(n):
        t = T0 + 10 + k * 10_000_000
        q = [0.3 * math.sin(k / 9 + j) - (1.2 if j == 3 else 0.0) for j in range(7)]
        w.write("/joint_states", encode("sensor_msgs/msg/JointState", {
            "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": ""},
            "name": PR2_JOINTS, "position": q, "velocity": [], "effort": []}), t)
    w.close()
    return path


def replay(capsys, bag: Path, out: Path) -> tuple[int, str]:
    from singularity_monitor.commands.main import main

    code = main(["replay", str(bag), "--out", str(out), "--no-plots"])
    return code, capsys.readouterr().err.strip()


HOSTILE = {"lambda_0": "x", "translation_uncertainty": [1], "locations": 5, "rows": {},
           "reference": ["spatial"], "length_scale": -1, "joint_uncertainty": [0.1, "a"],
           "rotation_uncertainty": True, "translation_range": float("inf"), "base_link": 7}


UNCERTAINTIES = ("joint_uncertainty", "translation_uncertainty", "rotation_uncertainty")


@pytest.mark.parametrize("key", sorted(set(HOSTILE) - set(UNCERTAINTIES)))
def test_a_recorded_value_of_the_wrong_type_is_ignored_with_a_note(tmp_path, capsys, key):
    # Before: "lambda_0": "x" -> ValueError traceback; "translation_uncertainty": [1] or
    # "locations": 5 -> TypeError traceback; "rows": {} -> TypeError (unhashable).
    text = json.dumps({"singularity_monitor": 1, "robot": "pr2", key: HOSTILE[key]})
    bag = config_bag(tmp_path / "bag", text)
    code, err = replay(capsys, bag, tmp_path / "o")
    assert code == 0, err
    assert "Traceback" not in err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert any(n.startswith(f"{CONFIG}: the recorded {key} ") and n.endswith(": ignored")
               for n in s["notes"]), s["notes"]
    # the documented defaults decide instead
    assert s["lambda_0"] == 0.01 and s["reference"] == "spatial" and s["rows"] == "full"
    assert s["length_scale"] == 1.0 and s["base_link"] == "torso_lift_link"
    assert s["uncertainty"] == {"joint": None, "translation": None, "rotation": None}
    assert s["ticks"] == 60


@pytest.mark.parametrize("key", UNCERTAINTIES)
@pytest.mark.parametrize("bad", [-0.1, "nan", "garbage", [0.1, "a"], True])
def test_a_recorded_uncertainty_not_understood_is_refused(tmp_path, capsys, key, bad):
    """Before: replayed with the uncertainty set to 0, the box "certified" on every tick, only
    a note in summary.json and exit 0. Now: exit 2, one line naming the option, no outputs."""
    text = json.dumps({"singularity_monitor": 1, "robot": "pr2", key: bad,
                       "translation_uncertainty" if key != "translation_uncertainty"
                       else "rotation_uncertainty": 0.001})
    bag = config_bag(tmp_path / "bag", text)
    code, err = replay(capsys, bag, tmp_path / "o")
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"the recorded {key} " in err and f"--{key.replace('_', '-')}" in err, err
    assert not (tmp_path / "o" / "summary.json").exists()


def test_a_bad_recorded_uncertainty_given_on_the_command_line_replays(tmp_path, capsys):
    """The command line's value overrides the recorded one: the run is the user's box."""
    from singularity_monitor.commands.main import main

    text = json.dumps({"singularity_monitor": 1, "robot": "pr2", "translation_uncertainty": -0.1})
    bag = config_bag(tmp_path / "bag", text)
    code = main(["replay", str(bag), "--out", str(tmp_path / "o"), "--no-plots",
                 "--translation-uncertainty", "0.002"])
    assert code == 0, capsys.readouterr().err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["uncertainty"]["translation"] == 0.002
    assert any("the recorded translation_uncertainty -0.1 " in n for n in s["notes"])


def test_good_recorded_values_next_to_bad_ones_are_used(tmp_path, capsys):
    text = json.dumps({"singularity_monitor": 1, "robot": "pr2", "lambda_0": 0.02,
                       "length_scale": 0.5, "locations": "none", "rows": {}})
    bag = config_bag(tmp_path / "bag", text)
    code, err = replay(capsys, bag, tmp_path / "o")
    assert code == 0, err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["lambda_0"] == 0.02 and s["length_scale"] == 0.5 and s["locations"] == []
    assert s["rows"] == "full"
    import pyarrow.parquet as pq

    meta = json.loads(pq.read_schema(tmp_path / "o" / "margins.parquet").metadata[CONFIG_KEY])
    assert meta["lambda_0"] == 0.02


def test_a_config_message_that_is_not_a_string_names_the_config_topic(tmp_path, capsys):
    # Before: "robot_description message is not a valid std_msgs/String" for the config's.
    bag = config_bag(tmp_path / "bag", b"\x00\x01\x00\x00\xff\xff\xff\x7f")
    code, err = replay(capsys, bag, tmp_path / "o")
    assert code == 2 and len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert f"{CONFIG} message is not a valid std_msgs/String" in err
    assert "robot_description" not in err
