"""The monitor's topic names, in one place and without rclpy (the commands' ``--help`` needs
them): the node's inputs and outputs (:mod:`singularity_monitor.ros.monitor`), and what a
recording of a monitored run holds by default (``record``, the demo, :class:`Recorder`).

``~/`` names are the node's own (``/<node name>/...`` in the root namespace).
"""
from __future__ import annotations

from singularity_monitor.live.monitor_config import DEFAULT_NODE_NAME

__all__ = ["CONFIG_TOPIC", "DEFAULT_RECORDED", "DIAGNOSTICS_TOPIC", "GEOMETRY_MARGINS_TOPIC",
           "JOINT_MARGINS_TOPIC", "JOINT_STATES_TOPIC", "LAMBDA_MIN_TOPIC",
           "ROBOT_DESCRIPTION_TOPIC", "SCALARS_TOPIC", "TICK_TOPICS", "monitor_topics"]

JOINT_STATES_TOPIC = "joint_states"
ROBOT_DESCRIPTION_TOPIC = "robot_description"
DIAGNOSTICS_TOPIC = "/diagnostics"
LAMBDA_MIN_TOPIC = "~/lambda_min"
JOINT_MARGINS_TOPIC = "~/joint_margins"
GEOMETRY_MARGINS_TOPIC = "~/geometry_margins"
SCALARS_TOPIC = "~/scalars"
CONFIG_TOPIC = "~/config"
#: what the node publishes per tick, in this order
TICK_TOPICS = (LAMBDA_MIN_TOPIC, JOINT_MARGINS_TOPIC, GEOMETRY_MARGINS_TOPIC, SCALARS_TOPIC)


def monitor_topics(node_name: str = DEFAULT_NODE_NAME, *, config: bool = True) -> list[str]:
    """The absolute names of a monitor's per-tick topics (:data:`TICK_TOPICS` order), then its
    ``~/config`` unless ``config=False``, for the node ``node_name`` in the root namespace."""
    base = "/" + node_name.strip("/")
    topics = TICK_TOPICS + ((CONFIG_TOPIC,) if config else ())
    return [f"{base}/{t[2:]}" for t in topics]


#: A monitored run's recording: the monitor's inputs, /diagnostics, its outputs and config.
DEFAULT_RECORDED = (JOINT_STATES_TOPIC, ROBOT_DESCRIPTION_TOPIC, DIAGNOSTICS_TOPIC,
                    *monitor_topics())
