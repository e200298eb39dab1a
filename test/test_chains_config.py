"""live/chains.py without ROS: a chain's configuration is the top level with its own values."""
from __future__ import annotations

import pytest

from singularity_monitor.errors import ConfigError
from singularity_monitor.live.chains import chain_config, chain_configs_from_params
from singularity_monitor.live.monitor_config import MonitorConfig


def test_a_chain_inherits_every_value_it_does_not_set():
    top = MonitorConfig(base_link="torso_lift_link", lambda_0=0.02, rows="rotation",
                        joint_uncertainty=0.1)
    right = chain_config(top, "right", {"tip_link": "r_gripper_tool_frame", "lambda_0": 0.005,
                                        "locations": None})
    assert (right.base_link, right.tip_link, right.lambda_0, right.rows,
            right.joint_uncertainty, right.chains) == \
        ("torso_lift_link", "r_gripper_tool_frame", 0.005, "rotation", 0.1, ())
    assert right.locations == top.locations


def test_refusals_name_the_chain():
    top = MonitorConfig(base_link="b")
    with pytest.raises(ConfigError, match=r"^chain 'left': set left.base_link and left.tip_link"):
        chain_config(top, "left", {})
    with pytest.raises(ConfigError, match=r"^chain 'left': publish_period cannot be set per"):
        chain_config(top, "left", {"tip_link": "t", "publish_period": 2.0})
    with pytest.raises(ConfigError, match=r"^chain 'left': .*lambda_0"):
        chain_config(top, "left", {"tip_link": "t", "lambda_0": -1.0})
    for names, why in ((["a", "a"], "given twice"), (["lambda_0"], "a parameter's name"),
                       (["1x"], "not a chain name"), (["a/b"], "not a chain name")):
        with pytest.raises(ConfigError, match=why):
            chain_configs_from_params({"chains": names})


def test_params_nested_or_flat_and_without_chains():
    nested = chain_configs_from_params({"chains": ["l", "r"], "base_link": "b",
                                        "l": {"tip_link": "lt"}, "r.tip_link": "rt",
                                        "joint_uncertainties": None})
    assert {c: (k.base_link, k.tip_link) for c, k in nested.items()} == \
        {"l": ("b", "lt"), "r": ("b", "rt")}
    one = chain_configs_from_params({"base_link": "b", "tip_link": "t"})
    assert list(one) == [""] and one[""].tip_link == "t"
    with pytest.raises(ConfigError, match="unknown parameter 'x'"):
        chain_configs_from_params({"chains": ["l"], "l": {"tip_link": "t"}, "x": 1})
