"""Republish a recorded bag's topics with their recorded QoS (robot_description
transient_local) and timing, so a live monitor can run against a bag (no rosbag2 needed).

Example:
  python -m singularity_monitor play bags/reference --topics /joint_states /robot_description
  python -m singularity_monitor play bags/reference --rate 0.5 --loop --ros-args -r __ns:=/replay

Ctrl-C or SIGTERM stops it (exit 0). A jump of more than --max-gap seconds between
consecutive log times is skipped with a warning instead of waited out.
"""
from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from singularity_monitor.commands.argtypes import nonneg_float, positive_float
from singularity_monitor.errors import UsageError

if TYPE_CHECKING:
    from singularity_monitor.ros.player import Player


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    parser.add_argument("--rate", type=positive_float, default=1.0, metavar="R",
                        help="playback speed factor (default 1.0)")
    parser.add_argument("--loop", action="store_true", help="play again from the start forever")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC",
                        help="topics to play (default: all)")
    parser.add_argument("--wait-for-subscribers", type=nonneg_float, default=0.0, metavar="SEC",
                        help="wait up to SEC seconds for a subscriber on every topic first")
    parser.add_argument("--max-gap", type=positive_float, default=10.0, metavar="SEC",
                        help="skip (with a warning) any jump of more than SEC seconds between "
                        "consecutive log times instead of waiting it out (default 10)")


def run(args: argparse.Namespace) -> int:
    from rclpy.executors import SingleThreadedExecutor

    from singularity_monitor.ros import spin
    from singularity_monitor.ros.player import Player

    player = None
    with spin.command_session("play", args.ros_args) as (ctx, stop):
        try:
            try:
                player = Player(args.bag, rate=args.rate, loop=args.loop, topics=args.topics,
                                wait_for_subscribers=args.wait_for_subscribers,
                                max_gap=args.max_gap, context=ctx)
            except ValueError as exc:
                raise UsageError(str(exc)) from None
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(player)
            player.start()
            spin.spin_while(ex, ctx, stop, lambda: not player.done.is_set())
            player.stop()
            if player.error:
                raise UsageError(player.error)
            print(player_summary(player, stop.signal))
        finally:
            if player is not None:
                player.stop()
            spin.destroy_quietly(player)
    return 0


def player_summary(player: Player, signal_name: str | None) -> str:
    """The line printed at the end: messages, topics, passes (with --loop) and the log-time
    gaps skipped (longer than --max-gap; each was also logged when it was met)."""
    line = f"published {player.published} messages on {len(player.topics)} topics"
    extra = []
    if player.loop:
        extra.append(f"{player.loops} full pass{'es' if player.loops != 1 else ''}")
    if player.gaps_skipped:
        extra.append(f"{player.gaps_skipped} log-time gap{'s' if player.gaps_skipped != 1 else ''}"
                     " skipped")
    if extra:
        line += ", " + ", ".join(extra)
    return line + (f" (stopped by {signal_name})" if signal_name else "")
