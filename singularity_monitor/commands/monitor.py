"""Run the live singularity monitor node (default name: singularity_monitor).

Subscribes joint_states (sensor_msgs/JointState) and the URDF (parameter robot_description, or
the robot_description topic while that parameter is empty); publishes /diagnostics every
publish_period; per tick ~/lambda_min (std_msgs/Float64), ~/joint_margins and
~/geometry_margins (sensor_msgs/JointState: position = margin, velocity = dlambda, effort =
certified radius) and ~/scalars (sensor_msgs/JointState: the tick's scalars, stamped); and the
latched ~/config (std_msgs/String: the configuration the margins are computed with).

Parameters are ROS parameters, e.g.:
  python -m singularity_monitor monitor --ros-args --params-file config/monitor.yaml
  ros2 run singularity_monitor monitor --ros-args -p base_link:=torso_lift_link ...
See docs/monitor.md. Ctrl-C or SIGTERM stops it (exit 0).
"""
from __future__ import annotations

import argparse

from singularity_monitor.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass  # everything is a ROS parameter (--ros-args -p NAME:=VALUE / --params-file FILE)


def run(args: argparse.Namespace) -> int:
    from singularity_monitor.ros import spin
    from singularity_monitor.ros.monitor import MonitorNode

    def factory(context):
        node = MonitorNode(context=context)
        executor = spin.make_executor(context)
        return node, executor

    try:
        return spin.run_ros_command("monitor", args.ros_args, factory)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
