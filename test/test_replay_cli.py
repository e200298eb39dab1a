"""The bag commands' (replay, play) options on bad input: one line on stderr and exit code 2,
never an option quietly ignored. Real bags; commands run in-process through commands.main."""
from __future__ import annotations

import pytest
from cli_checks import bad_usage
from fast_bags import joint_states_bag, pr2_q
from robots import pr2_arm_text
from test_replay import PR2_JOINTS

from singularity_monitor.commands.main import main


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    return joint_states_bag(tmp_path_factory.mktemp("bag") / "arm", pr2_arm_text(), PR2_JOINTS,
                            50, pr2_q())


def test_replay_plot_location_that_the_model_lacks_is_refused(bag, tmp_path, capsys):
    # Before: exit 0, and the geometry plot of that location was silently left out.
    err = bad_usage(capsys, ["replay", str(bag), "--out", str(tmp_path / "o"),
                             "--plot-location", "bogus"])
    assert "--plot-location bogus" in err and "l_elbow_flex_joint" in err
    assert not (tmp_path / "o" / "margins.parquet").exists()
    err = bad_usage(capsys, ["replay", str(bag), "--out", str(tmp_path / "o2"), "--locations",
                             "none", "--plot-location", "base"])
    assert "--plot-location base" in err
    # a location the model has: its plot is written
    assert main(["replay", str(bag), "--out", str(tmp_path / "ok"),
                 "--plot-location", "l_elbow_flex_joint"]) == 0
    capsys.readouterr()
    assert (tmp_path / "ok" / "geometry_l_elbow_flex_joint.png").is_file()


@pytest.mark.parametrize("value", ["-1", "nan", "inf", "x"])
def test_play_wait_for_subscribers_must_be_a_finite_nonnegative_number(bag, capsys, value):
    # Before: a plain float: -1, nan and inf were accepted.
    err = bad_usage(capsys, ["play", str(bag), "--wait-for-subscribers", value])
    assert "--wait-for-subscribers" in err
