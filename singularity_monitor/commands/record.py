"""Record ROS 2 topics into a rosbag2 MCAP bag, for users without `ros2 bag` (no rosbag2 wheel
exists): raw CDR as received, the publishers' QoS, latched topics kept.

By default it records what the monitor needs and produces: joint_states, robot_description,
/diagnostics and the monitor's per-tick topics and configuration (so `replay BAG` needs no
flags afterwards). The bag is as durable as the tracer's recordings: chunks handed to the OS
as they close (at most ~1 s lost on SIGKILL), SIGINT and SIGTERM finalise it (exit 0), a full
disk stops the recording cleanly with what was written readable.

Example:
  python -m singularity_monitor record -o my_run
  python -m singularity_monitor record /joint_states /tf -o my_run --fsync chunk
  ros2 run singularity_monitor record -o my_run --ros-args -r __ns:=/arm
"""
from __future__ import annotations

import argparse
import time

from singularity_monitor.commands.argtypes import positive_float
from singularity_monitor.errors import UsageError
from singularity_monitor.ros.topics import DEFAULT_RECORDED

#: the monitor's inputs, /diagnostics and its outputs (node name singularity_monitor)
DEFAULT_TOPICS = DEFAULT_RECORDED


#: longest wait, at a stop, for the messages queued or in flight
DRAIN_S = 1.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("topics", nargs="*", metavar="TOPIC",
                        help="topics to record (default: " + ", ".join(DEFAULT_TOPICS) + ")")
    parser.add_argument("-o", "--out", required=True, metavar="BAG",
                        help="bag directory to create (must not exist, unless --overwrite)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an existing bag this package wrote (any other directory "
                        "or file is refused, never deleted)")
    parser.add_argument("--duration", type=positive_float, default=None, metavar="S",
                        help="stop after S seconds (default: until SIGINT/SIGTERM)")
    parser.add_argument("--fsync", choices=("none", "chunk", "close"), default="close",
                        help="when to fsync the bag: never, after every chunk, or on close "
                        "(default close; see docs/reliability.md)")


def run(args: argparse.Namespace) -> int:
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from singularity_monitor.data.bag import BagError, BagWriter
    from singularity_monitor.data.outdir import OutputRefused, check_replaceable
    from singularity_monitor.ros import spin
    from singularity_monitor.ros.recorder import Recorder

    topics = list(args.topics) or list(DEFAULT_TOPICS)
    node = recorder = None
    with spin.command_session("record", args.ros_args) as (context, stop):
        try:
            if args.overwrite:  # only a bag we wrote is deleted (data.outdir)
                try:
                    check_replaceable(args.out, "--overwrite", bag=True)
                except OutputRefused as exc:
                    raise UsageError(str(exc)) from None
            try:
                writer = BagWriter(args.out, overwrite=args.overwrite, fsync=args.fsync)
            except (BagError, OSError) as exc:
                raise UsageError(f"-o {args.out}: {exc}") from None
            node = rclpy.create_node("recorder", context=context)
            recorder = Recorder(node, writer, topics)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            node.get_logger().info(f"recording {', '.join(topics)} into {args.out}")
            end = None if args.duration is None else time.monotonic() + args.duration
            spin.spin_while(executor, context, stop, lambda: (
                end is None or time.monotonic() < end) and recorder.status["state"] == "recording")
            # Take what is queued or in flight at the stop (SIGINT/SIGTERM, --duration) before
            # closing, as the tracer does: the last messages published were lost before.
            if recorder.status["state"] == "recording" and not spin.settle(
                    executor, context, lambda: sum(recorder.counts.values()),
                    timeout=DRAIN_S):
                node.get_logger().warning(
                    f"publishers still sending {DRAIN_S:g} s after the stop: later messages "
                    "are not in the bag")
        finally:
            if recorder is not None:
                recorder.close()  # once, whatever happened: the bag is finalised
            spin.destroy_quietly(node)
        counts = recorder.counts
        waiting = f" (waiting for a publisher: {', '.join(recorder.pending)})" \
            if recorder.pending else ""
        print(f"recorded {sum(counts.values())} messages on {len(counts)} topics into "
              f"{args.out}{waiting}")
        for topic, entry in sorted(recorder.loss.items()):  # also in the bag's loss.json
            if entry["lost"] or entry.get("gaps"):
                stamps = (f", {entry['gaps']} gaps in header.stamp (largest Δt "
                          f"{entry['largest_dt_s']:.3g} s)") if "gaps" in entry else ""
                print(f"  {topic}: {entry['recorded']} recorded, {entry['lost']} lost before "
                      f"the bag (publisher sequence gaps){stamps}")
        if recorder.error:  # a full disk while recording or while finishing the bag
            raise UsageError(f"recording stopped: {recorder.error}")
    return 0
