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

With Fast DDS (the default rmw) the node runs under config/fastdds_bounded_memory.xml unless
FASTRTPS_DEFAULT_PROFILES_FILE or RMW_FASTRTPS_USE_QOS_FROM_XML is already set: the profile
frees each joint_states sample once it is taken, so a flood of large messages cannot grow the
process; see docs/reliability.md, "Memory under a flood". RMW_FASTRTPS_USE_QOS_FROM_XML=0 opts
out.
"""
from __future__ import annotations

import argparse
import os
from collections.abc import Mapping

from singularity_monitor.errors import UsageError

#: The shipped profile (config/) and the variables that make Fast DDS read it.
DDS_PROFILE = "fastdds_bounded_memory.xml"
DDS_PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "RMW_FASTRTPS_USE_QOS_FROM_XML")
FAST_DDS_RMWS = ("", "rmw_fastrtps_cpp", "rmw_fastrtps_dynamic_cpp")  # "" = the default rmw


def dds_profile_environment(environ: Mapping[str, str]) -> dict[str, str]:
    """The variables to set before rmw starts: the bounded-memory profile, unless the user
    chose a profile or the XML setting, or runs another middleware (then nothing)."""
    from singularity_monitor import resources

    if any(v in environ for v in DDS_PROFILE_VARIABLES):
        return {}
    if environ.get("RMW_IMPLEMENTATION", "") not in FAST_DDS_RMWS:
        return {}
    profile = resources.config_file(DDS_PROFILE)
    if not profile.is_file():
        return {}
    return {"FASTRTPS_DEFAULT_PROFILES_FILE": str(profile), "RMW_FASTRTPS_USE_QOS_FROM_XML": "1"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass  # everything is a ROS parameter (--ros-args -p NAME:=VALUE / --params-file FILE)


def run(args: argparse.Namespace) -> int:
    from singularity_monitor.ros import spin
    from singularity_monitor.ros.monitor import MonitorNode

    os.environ.update(dds_profile_environment(os.environ))  # read by rmw when it starts

    def factory(context):
        node = MonitorNode(context=context)
        executor = spin.make_executor(context)
        return node, executor

    try:
        return spin.run_ros_command("monitor", args.ros_args, factory)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
