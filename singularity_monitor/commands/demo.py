"""Run the tracer and the monitor in one process on the PR2 left arm for one period of the
default curve (config/tracer.yaml), record bags/demo (replacing an earlier one) and print a
summary: lambda_min min/max, the bottleneck joint and virtual joint with their smallest
margins, ticks and messages dropped (must be 0).

The tracer is stepped in lock-step with the monitor (one simulated 1/rate s step per monitor
tick), so the demo runs faster than real time. Exit 0; 1 if a message was dropped or a QP step
was not solved; 2 on bad input. Tracer parameters can be changed with --ros-args, e.g.
  python -m singularity_monitor demo --ros-args -p "joint_offsets:=[0.,0.,0.,0.1,0.,0.,0.]"
SIGINT or SIGTERM ends the run early the same way: no further step, every published message
recorded, the bag finalised, the table printed (exit as above). See docs/tracer.md.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from singularity_monitor.commands.argtypes import finite_float
from singularity_monitor.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", metavar="DIR", type=Path, default=None,
                        help="bag directory to record (default bags/demo); an existing one is "
                        "replaced only if it is a bag this package wrote")
    parser.add_argument("--urdf", metavar="FILE", type=Path, default=None,
                        help="another arm's URDF (default: the package's PR2 left arm); the "
                        "curve then follows the arm's workspace (docs/tracer.md)")
    parser.add_argument("--base", metavar="LINK", help="chain base link (with --urdf)")
    parser.add_argument("--tip", metavar="LINK", help="chain tip link (with --urdf)")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("--duration", type=finite_float, metavar="S", default=None,
                       help="simulated seconds to run (default: one period of the curve)")
    group.add_argument("--period-fraction", type=finite_float, metavar="F", default=1.0,
                       help="run this fraction of the curve's period (default 1)")


def run(args: argparse.Namespace) -> int:
    from singularity_monitor.ros.demo import DEFAULT_OUT, format_table, run_demo
    from singularity_monitor.ros.spin import StopRequest

    arm: dict[str, str] = {}
    if args.urdf is not None:
        if not (args.base and args.tip):
            raise UsageError("--urdf needs --base and --tip (the chain to trace)")
        from singularity_monitor.core.urdf import UrdfError, load_urdf, read_urdf_file

        # a regular file of bounded size only (a FIFO would block, /dev/zero never end); a
        # xacro file expanded
        try:
            data = read_urdf_file(str(args.urdf))
            arm["robot_description"] = data.decode("utf-8")
        except UrdfError as exc:
            raise UsageError(f"--urdf: {exc}") from None
        except UnicodeDecodeError as exc:
            raise UsageError(f"--urdf {args.urdf}: not UTF-8 text ({exc.reason} at byte "
                             f"{exc.start})") from None
        load_urdf(arm["robot_description"]).chain(args.base, args.tip)  # one line if unusable
        arm.update(base_link=args.base, tip_link=args.tip)
    elif args.base or args.tip:
        raise UsageError("--base and --tip go with --urdf")
    try:
        with StopRequest() as stop:  # SIGINT/SIGTERM: stop stepping, record, finalise
            result = run_demo(args.out or DEFAULT_OUT, duration=args.duration,
                              period_fraction=args.period_fraction, ros_args=args.ros_args,
                              tracer_parameters=arm, stop=stop)
    except (ValueError, RuntimeError) as exc:
        raise UsageError(str(exc)) from None
    print(format_table(result))
    return 0 if result.total_dropped == 0 and result.unsolved == 0 else 1
