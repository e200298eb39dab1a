"""The monitor node's parameters, declared once (:mod:`singularity_monitor.core.params`).

The ROS node derives its parameter descriptors from :class:`MonitorConfig`, validates every
change with it and rebuilds its model when a parameter in :data:`MODEL_PARAMETERS` changes;
``config/monitor.yaml`` is checked against it by a test.
"""
from __future__ import annotations

from dataclasses import dataclass

from singularity_monitor.core.certified import Uncertainty
from singularity_monitor.core.margins import DEFAULT_LAMBDA_0, MarginSettings, parse_locations
from singularity_monitor.core.params import ParamConfig, param
from singularity_monitor.errors import ConfigError, ModelError

__all__ = ["DEFAULT_NODE_NAME", "MODEL_PARAMETERS", "MonitorConfig"]

DEFAULT_NODE_NAME = "singularity_monitor"
#: s: measured in bench/bench_monitor.py (docs/monitor.md, "Batched ticks")
DEFAULT_TICK_PERIOD = 0.01
DEFAULT_TICK_TOPICS = "newest"
#: s: a backlog the node has kept this long is no scheduling hiccup (those, 60-250 ms on the
#: shared machine, made 0.05 s skip states an in-process node could evaluate in time)
DEFAULT_SKIP_BACKLOG = 0.25
#: parameters whose change rebuilds the margins model
MODEL_PARAMETERS = ("robot_description", "base_link", "tip_link", "lambda_0", "reference",
                    "rows", "locations", "length_scale", "joint_uncertainty",
                    "joint_uncertainties", "translation_uncertainty", "rotation_uncertainty",
                    "translation_range")


@dataclass(frozen=True)
class MonitorConfig(ParamConfig):
    """Every parameter of the monitor node."""

    NODE = DEFAULT_NODE_NAME

    robot_description: str = param(
        "", "URDF XML of the robot; empty: subscribe to the robot_description topic "
        "(robot_state_publisher)")
    base_link: str = param("", "first link of the monitored chain")
    tip_link: str = param("", "last link of the monitored chain (tool frame)")
    chains: tuple[str, ...] = param(
        (), "several chains on one joint_states (e.g. [left, right]): each has its own model, "
        "topics ~/<chain>/... and statuses, set by <chain>.base_link, <chain>.tip_link and "
        "optionally <chain>.<model parameter> (default: the top-level value); empty: the one "
        "chain of base_link and tip_link; read at start-up", type="str[]")
    lambda_0: float = param(DEFAULT_LAMBDA_0, "singular region threshold: "
                            "lambda_min(J J^T) < lambda_0 (eq. 5)", lower=0.0, upper=1e6)
    reference: str = param("spatial", "Jacobian reference: spatial (the paper's J) or "
                           "end_effector (tool-origin velocity in base axes)",
                           choices=("spatial", "end_effector"))
    rows: str = param("full", "task rows of J", choices=("full", "translation", "rotation"))
    length_scale: float = param(1.0, "J's linear rows are divided by this length, so lambda_0 "
                                "means the same on a small and a large arm (docs/core.md)",
                                unit="m", lower=1e-6, upper=1e6)
    locations: tuple[str, ...] = param(
        ("all",), "geometry-uncertainty locations (Theorem 2): 'all', 'none', or 'base' and "
        "joint names (uncertainty after that joint)", type="str[]")
    joint_uncertainty: float = param(
        0.0, "stated error of every joint (m for a prismatic joint): the joint margins status "
        "WARNs where it is not certified, and every joint is in the uncertainty box",
        unit="rad", lower=0.0, upper=1e6)
    joint_uncertainties: tuple[float, ...] = param(
        (), "one stated error per joint, base to tip (empty: joint_uncertainty for every "
        "joint)", type="float[]", unit="rad or m", lower=0.0, upper=1e6)
    translation_uncertainty: float = param(
        0.0, "stated geometry translation error (t* virtual joints)", unit="m", lower=0.0,
        upper=1e6)
    rotation_uncertainty: float = param(
        0.0, "stated geometry rotation error (r* virtual joints)", unit="rad", lower=0.0,
        upper=1e6)
    translation_range: float = param(
        1.0, "search range of the exact margins of translations and prismatic joints "
        "(rotations: pi)", unit="m", lower=0.0, lower_open=True, upper=1e3)
    exact_rate: float = param(
        10.0, "rate of the exact margins and the box witness search, on a thread of their own "
        "(about 1 ms each for a 7-joint arm; never delays a tick); 0: off", unit="Hz",
        lower=0.0, upper=1000.0)
    publish_period: float = param(1.0, "/diagnostics period", unit="s", lower=0.001,
                                  upper=3600.0)
    stale_timeout: float = param(1.0, "inputs STALE when no complete joint_states for this "
                                 "long", unit="s", lower=0.001, upper=3600.0)
    input_lag_warning: float = param(0.1, "inputs WARN when a joint_states message is processed "
                                     "this long after its receipt, or (one publisher) this "
                                     "much later than its send time and the publisher's "
                                     "clock offset allow (a flood, an overload, a stall); "
                                     "by the local clock only, so another host's clock skew "
                                     "is no lag",
                                     unit="s", lower=0.0, lower_open=True, upper=3600.0)
    tick_period: float = param(
        DEFAULT_TICK_PERIOD, "the joint_states thread sleeps this long between wake-ups and "
        "then evaluates every message that arrived meanwhile in one batch (each is still a "
        "tick); a tick's outputs are up to this much later; 0: wake on every message",
        unit="s", lower=0.0, upper=1.0)
    tick_topics: str = param(
        DEFAULT_TICK_TOPICS, "per-tick topics (~/lambda_min, ~/joint_margins, "
        "~/geometry_margins, ~/scalars): 'newest' publishes the newest tick of each wake-up "
        "(at most 1/tick_period per second), 'every' publishes every tick",
        choices=("newest", "every"))
    skip_backlog: float = param(
        DEFAULT_SKIP_BACKLOG, "a complete joint_states state received this long (plus "
        "tick_period) before its wake-up is not evaluated when a newer one of the same "
        "wake-up is (counted as skipped in the inputs and lambda_min statuses): the newest "
        "pose first when the node cannot keep up",
        unit="s", lower=0.0, lower_open=True, upper=3600.0)
    limit_tolerance: float = param(0.05, "inputs WARN when a position is beyond its URDF limit "
                                   "by more than this", unit="rad or m", lower=0.0, upper=1e6)

    def settings(self) -> MarginSettings:
        """The margins core's settings; ConfigError with a reason for a bad value."""
        try:
            joint = tuple(self.joint_uncertainties) if self.joint_uncertainties else \
                float(self.joint_uncertainty)
            uncertainty = Uncertainty(joint=joint, translation=float(self.translation_uncertainty),
                                      rotation=float(self.rotation_uncertainty),
                                      translation_range=float(self.translation_range))
            return MarginSettings(lambda_0=float(self.lambda_0), reference=self.reference,
                                  rows=self.rows, locations=parse_locations(list(self.locations)),
                                  length_scale=float(self.length_scale), uncertainty=uncertainty)
        except ModelError as exc:
            raise ConfigError(str(exc)) from None

    def check(self) -> None:
        self.settings()
