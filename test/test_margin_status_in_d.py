"""The margin statuses of a window that enters the singular region D (issue 20 §3).

Inside D every margin is 0, so "the worst element" is a tie among all of them: the status must
name the element closest to D over the ticks outside it (the shared bottleneck rule on the
margins recomputed here with a separate MarginModel), not the first element of the chain, and
must not count the elements that cannot change J (Element.affects_jacobian; the wrist roll and
the tool-frame errors of the PR2 with the spatial Jacobian), which bear any error.
"""
from __future__ import annotations

import numpy as np
import pytest

from singularity_monitor import resources
from singularity_monitor.core.margins import MarginModel
from singularity_monitor.live import diagnostics
from singularity_monitor.live.monitor_state import MonitorConfig, MonitorState

BASE, TIP = "torso_lift_link", "l_gripper_tool_frame"
Q_OK = [0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1]  # lambda_min ~ 0.025 > lambda_0
Q_SING = [0.3, 0.2, 0.5, -0.05, 0.4, -0.8, 0.1]  # elbow almost straight: inside D


@pytest.fixture
def state() -> MonitorState:
    s = MonitorState(MonitorConfig(base_link=BASE, tip_link=TIP), node_name="mon")
    assert s.set_robot_description(resources.pr2_urdf().read_text()) is None
    return s


def _statuses(state: MonitorState, **uncertainty) -> dict[str, diagnostics.Status]:
    assert state.set_config(state.config.with_values(**uncertainty)) is None
    names = list(state.model.chain.names)
    for k, q in enumerate((Q_OK, Q_SING)):
        state.on_joint_state(names, q, now=0.01 * k)
    return {s.name.split(": ", 1)[1]: s for s in state.take_statuses(now=0.1)}


def _expected(pr2_chain, field: str, group: slice) -> tuple[str, int]:
    """(the element with the smallest ``field`` outside D among those that can change J, how
    many can change J), from an independent model's evaluation of the tick outside D."""
    ref = MarginModel(pr2_chain)
    assert ref.evaluate(Q_SING).lambda_min < ref.settings.lambda_0 < ref.evaluate(
        Q_OK).lambda_min
    out = ref.evaluate_batch(np.array([Q_OK]))
    elements = ref.elements[group]
    values = out[field][0, group]
    movable = [k for k, e in enumerate(elements) if e.affects_jacobian]
    assert len(movable) < len(elements)  # the chain has an element that cannot change J
    k = min(movable, key=lambda i: values[i])
    return elements[k].key, len(movable)


def test_first_order_worst_inside_d_is_the_one_closest_to_d_outside(state, pr2_chain):
    st = _statuses(state, joint_uncertainty=1e-4, translation_uncertainty=0.0,
                   rotation_uncertainty=0.0)["joint margins"]
    name, movable = _expected(pr2_chain, "margin", slice(0, 7))
    assert state.model.elements[0].key != name  # the old rule's pick (the first) differs
    assert st.level == diagnostics.WARN
    assert st.message.startswith(f"{movable} first-order margin(s) fell below"), st.message
    assert f"worst {name}: 0 inside the singular region" in st.message, st.message


def test_geometry_worst_inside_d_is_the_one_closest_to_d_outside(state, pr2_chain):
    st = _statuses(state, joint_uncertainty=0.0, translation_uncertainty=1e-4,
                   rotation_uncertainty=1e-4)["geometry margins"]
    name, movable = _expected(pr2_chain, "margin", slice(7, None))
    assert st.level == diagnostics.WARN
    assert st.message.startswith(f"{movable} first-order margin(s) fell below"), st.message
    assert f"worst {name}: 0 inside the singular region" in st.message, st.message
