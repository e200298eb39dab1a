"""Finish a bag whose recorder never finished it: a killed recorder (SIGKILL, a power cut) or
one stopped by a file-size limit (``ulimit -f``) leaves an MCAP file with no summary, which this
package reads but rosbags, the mcap library's indexed reader and ``ros2 bag`` cannot open.
`repair` appends the summary, the footer and (if the disk cut it off) the last chunk's message
index, in place, and writes metadata.yaml with the counts the file really holds. A bag that is
already complete is left as it is. Needs room on the disk (and under the file-size limit) for
the summary: a few KiB per hundred chunks.

Example:
  python -m singularity_monitor repair my_run
"""
from __future__ import annotations

import argparse


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", metavar="BAG", help="the bag directory to finish")


def run(args: argparse.Namespace) -> int:
    from singularity_monitor.data.bag.repair import repair_bag

    result = repair_bag(args.bag)
    if result.repaired:
        print(f"{result.path}: finished: {result.messages} messages in {result.chunks} chunks "
              "(summary, footer and metadata.yaml written)")
    else:
        print(f"{result.path}: already complete ({result.messages} messages in "
              f"{result.chunks} chunks): nothing written")
    return 0
