"""Run the QP IK tracer node (default name: tracer) on the PR2 left arm or any URDF arm.

Publishes joint_states at `rate` (default 100 Hz; each timer tick is one simulated step of
1/rate s), the Lissajous target on ~/target (geometry_msgs/PointStamped) and the URDF on
robot_description (transient_local). Defaults: config/tracer.yaml; change them with ROS
parameters, e.g.:
  python -m singularity_monitor tracer --ros-args -p duration:=12.0 -p record:=/tmp/trace
  ros2 run singularity_monitor tracer --ros-args -p "joint_offsets:=[0.,0.,0.,0.1,0.,0.,0.]"
See docs/tracer.md. Ctrl-C or SIGTERM stops it (exit 0): publishing stops, the recorder takes
what was published, a bag being recorded is finalised.
"""
from __future__ import annotations

import argparse

#: longest wait, at a stop, for the recorder to take what was published
DRAIN_S = 2.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    pass


def run(args: argparse.Namespace) -> int:
    from rclpy.executors import SingleThreadedExecutor

    from singularity_monitor.core.kinematics import warm_up
    from singularity_monitor.ros import spin
    from singularity_monitor.ros.tracer import TracerNode

    warm_up()  # compile before the node exists: a stop request then finds a bag to finalise
    node = None
    with spin.command_session("tracer", args.ros_args) as (context, stop):
        try:
            node = TracerNode(context=context)  # ConfigError & co.: one line, exit 2
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            spin.spin_while(executor, context, stop, lambda: not node.done)
            # Stop publishing, then let the recorder take every message already published
            # (a SIGINT/SIGTERM stop lost the last one before).
            node.stop_publishing()
            if not spin.drain(executor, context, node.recorded_all, timeout=DRAIN_S):
                node.get_logger().warning(
                    f"the recorder did not take every published message within {DRAIN_S:g} s: "
                    "the bag lacks the last ones")
            if stop.signal:
                node.get_logger().info(f"{stop.signal}: stopped after {node.tracer.steps} "
                                       f"steps, {node.tracer.unsolved} unsolved QPs")
        finally:
            if node is not None:
                node.close()
            spin.destroy_quietly(node)
    return 0
