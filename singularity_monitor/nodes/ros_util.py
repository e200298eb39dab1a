"""Shared rclpy helpers for the package's nodes: QoS profiles, parameter descriptors, spinning.

QoS choices:

* :data:`JOINT_STATES_QOS` - best effort, volatile, keep last 1000: a best-effort subscription
  matches both reliable publishers (joint_state_broadcaster) and best-effort ones; depth 1000
  absorbs a 1 s stall of the process (a loaded machine, a model rebuild) at 1 kHz without loss.
* :data:`ROBOT_DESCRIPTION_QOS` - reliable, transient_local, depth 1: what
  robot_state_publisher offers, so the latched URDF arrives even when published earlier.
* :data:`TICK_QOS` - reliable, volatile, keep last 1000 for per-tick outputs: a reliable
  publisher serves reliable and best-effort subscribers (plotters, recorders); keep-last
  history overwrites samples a slow reliable subscriber has not acknowledged, so it holds 1 s
  at 1 kHz.
* :data:`DIAGNOSTICS_QOS` - reliable, volatile, depth 10 (diagnostic_updater's default).
"""
from __future__ import annotations

import math
from typing import Callable, Sequence

from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, ParameterType
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

JOINT_STATES_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                              reliability=ReliabilityPolicy.BEST_EFFORT,
                              durability=DurabilityPolicy.VOLATILE)
ROBOT_DESCRIPTION_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                                   reliability=ReliabilityPolicy.RELIABLE,
                                   durability=DurabilityPolicy.TRANSIENT_LOCAL)
TICK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
DIAGNOSTICS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)


def float_descriptor(description: str, lower: float = 0.0, upper: float = math.inf,
                     unit: str = "") -> ParameterDescriptor:
    """A double parameter with a range [lower, upper] (shown by `ros2 param describe`)."""
    text = f"{description} [{unit}]" if unit else description
    return ParameterDescriptor(
        name="", type=ParameterType.PARAMETER_DOUBLE, description=text,
        additional_constraints=f"{lower:g} <= value <= {upper:g}",
        floating_point_range=[FloatingPointRange(from_value=float(lower), to_value=float(upper),
                                                 step=0.0)])


def string_descriptor(description: str, choices: Sequence[str] = (),
                      read_only: bool = False) -> ParameterDescriptor:
    """A string parameter, optionally one of ``choices``."""
    return ParameterDescriptor(
        name="", type=ParameterType.PARAMETER_STRING, description=description,
        additional_constraints=f"one of: {', '.join(choices)}" if choices else "",
        read_only=read_only)


def string_array_descriptor(description: str, constraints: str = "") -> ParameterDescriptor:
    return ParameterDescriptor(name="", type=ParameterType.PARAMETER_STRING_ARRAY,
                               description=description, additional_constraints=constraints)


def spin_quietly(node, executor=None) -> int:
    """Spin ``node`` until SIGINT or context shutdown; 0 on a clean stop, never a traceback.

    rclpy.init installs a SIGINT handler that shuts the context down, so the spin ends with
    ExternalShutdownException (or KeyboardInterrupt on a second SIGINT): both are a normal stop.
    """
    from rclpy.executors import ExternalShutdownException

    if executor is None:
        executor = make_executor(node.context)
    executor.add_node(node)
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        try:
            executor.remove_node(node)
        except Exception:  # noqa: BLE001 - the context may already be gone
            pass
        try:
            node.destroy_node()
        except Exception:  # noqa: BLE001
            pass
        try:
            executor.shutdown(timeout_sec=1.0)
        except Exception:  # noqa: BLE001
            pass
    return 0


def make_executor(context):
    """The executor the commands spin: rclpy's SingleThreadedExecutor. (rclpy's
    experimental EventsExecutor from the Jazzy wheels busy-looped without dispatching
    subscriptions when tried here, so it is not used.)"""
    from rclpy.executors import SingleThreadedExecutor

    return SingleThreadedExecutor(context=context)


def run_ros_command(argv_name: str, ros_args: Sequence[str],
                    node_factory: Callable[[object], tuple]) -> int:
    """Init a private Context with ``ros_args``, build ``(node, executor) =
    node_factory(context)``, spin quietly until SIGINT, shut down; returns 0.

    Bad --ros-args, or a ValueError from the factory (bad parameters), raise ValueError with a
    one-line message after the context is shut down (the command turns it into exit 2).
    """
    import rclpy

    from singularity_monitor import joint_states, kinematics

    context = rclpy.Context()
    try:
        joint_states.warm_up()
        kinematics.warm_up()  # before rclpy owns SIGINT: a Ctrl-C during a first-run compile is not lost
        rclpy.init(args=[argv_name] + list(ros_args), context=context)
    except Exception as exc:  # noqa: BLE001 - rcl argument errors
        raise ValueError(f"bad --ros-args: {str(exc).splitlines()[0] if str(exc) else exc!r}") \
            from None
    try:
        node, executor = node_factory(context)
        return spin_quietly(node, executor)
    except KeyboardInterrupt:
        return 0
    finally:
        if context.ok():
            rclpy.shutdown(context=context)


__all__ = ["DIAGNOSTICS_QOS", "JOINT_STATES_QOS", "ROBOT_DESCRIPTION_QOS", "TICK_QOS",
           "float_descriptor", "make_executor", "run_ros_command", "spin_quietly",
           "string_array_descriptor", "string_descriptor"]
