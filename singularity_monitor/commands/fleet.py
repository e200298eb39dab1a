"""Replay many bags on a Dask cluster: every tick into one Parquet dataset (partitioned by bag),
a summary row per bag (fleet_summary.parquet / .csv) and fleet_report.html (bags ranked by
worst margin, histograms across the fleet).

Bags are directories or .mcap files, as paths, globs or fsspec URLs (file://, s3://, gs://...).
By default an embedded Dask LocalCluster with one worker process per core runs the work
(nothing to start); --scheduler uses an existing cluster, whose workers must see --out at the
same path. A bag with more than --max-ticks joint_states messages is split into chunk ranges
that merge exactly into what replay gives. --params FILE with ``chains: [left, right]`` (a fleet
of dual-arm robots) runs the fleet once per chain into OUT/<chain>/ on the same cluster, as
replay --params does. A bag that cannot be read is one row with its error;
the others go on. Re-running skips every bag whose output is complete and current (same bag
bytes, same options), so an interrupted run resumes.

Examples:
  python -m singularity_monitor fleet 'bags/*' --out fleet_out
  python -m singularity_monitor fleet s3://robots/2026-12-*/ --out /shared/fleet \\
      --scheduler tcp://scheduler:8786 --chain panda=panda_link0,panda_link8
"""
from __future__ import annotations

import argparse
import hashlib
import logging
import os
import sys

from singularity_monitor.commands.argtypes import positive_int
from singularity_monitor.commands.common import (
    add_model_arguments,
    add_progress_argument,
    wants_progress,
)
from singularity_monitor.commands.replay import add_params_argument, chain_arguments
from singularity_monitor.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bags", nargs="+", metavar="BAG_OR_GLOB",
                        help="bag directories or .mcap files: paths, globs or fsspec URLs")
    parser.add_argument("--out", default="fleet_out", metavar="DIR",
                        help="output directory (default: ./fleet_out)")
    parser.add_argument("--scheduler", metavar="ADDRESS",
                        help="an existing Dask scheduler, e.g. tcp://host:8786 (default: an "
                        "embedded LocalCluster)")
    parser.add_argument("--workers", type=positive_int, metavar="N",
                        help="worker processes of the embedded cluster (default: one per core)")
    parser.add_argument("--max-ticks", type=positive_int, default=1_000_000, metavar="N",
                        help="split a bag with more joint_states messages into chunk ranges of "
                        "about N (default 1000000)")
    parser.add_argument("--chain", action="append", default=[], metavar="ROBOT=BASE,TIP",
                        help="chain of the robot named ROBOT in the recorded URDF (repeatable; "
                        "the PR2 left arm needs none)")
    add_model_arguments(parser, urdf_help="URDF file for every bag (default: each bag's "
                        "recorded robot_description)")
    parser.add_argument("--joint-states", metavar="TOPIC",
                        help="JointState topic (default: /joint_states or the only one)")
    add_progress_argument(parser, "Dask's progress bar")
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 when a bag could not be read or was read damaged "
                        "(truncated, damaged chunks); default: exit 0 whatever the bags held")
    add_params_argument(parser)


def _chains(items: list[str]) -> dict[str, tuple[str, str]]:
    out = {}
    for item in items:
        robot, sep, ends = item.partition("=")
        base, comma, tip = ends.partition(",")
        if not (sep and comma and robot and base and tip):
            raise UsageError(f"--chain {item!r}: expected ROBOT=BASE,TIP")
        out[robot] = (base, tip)
    return out


#: options of the fleet command that do not decide a bag's output
_FLEET_ONLY = {"bags", "out", "scheduler", "workers", "max_ticks", "chain", "progress",
               "strict", "command", "ros_args", "joint_states", "params"}


def fleet_options(args: argparse.Namespace):
    """FleetOptions from the parsed arguments: the model factory (the replay command's, with
    --chain) and the options that decide each bag's output."""
    from singularity_monitor.commands.replay import model_factory
    from singularity_monitor.core.urdf import UrdfError, read_urdf_file
    from singularity_monitor.offline.fleet import FleetOptions

    urdf_text = None
    if args.urdf is not None:
        # a regular file of bounded size only, as load_urdf reads one (a FIFO would block,
        # /dev/zero never end); a xacro file expanded
        try:
            urdf_text = read_urdf_file(str(args.urdf)).decode("utf-8")
        except UrdfError as exc:
            raise UsageError(str(exc)) from None
        except UnicodeDecodeError as exc:
            raise UsageError(f"cannot read URDF {args.urdf}: not UTF-8 text ({exc.reason} at "
                             f"byte {exc.start})") from None
    chains = _chains(args.chain)
    # every model option of the command line (add_model_arguments), whatever it grows to
    model_options = {k: v for k, v in vars(args).items()
                     if k not in _FLEET_ONLY and not k.startswith("_")}
    ns = argparse.Namespace(**dict(model_options, urdf=urdf_text, chains=chains))
    factory = model_factory(ns)
    if urdf_text is not None:
        factory(None)  # a bad --urdf/--base/--tip is the user's input: one line before any work
    options = dict(model_options, chains=chains,
                   urdf=hashlib.sha256(urdf_text.encode()).hexdigest() if urdf_text else None)
    return FleetOptions(factory, urdf_given=urdf_text is not None,
                        joint_states_topic=args.joint_states, max_ticks=args.max_ticks,
                        options=options)


def client_for(args: argparse.Namespace):
    """A Dask client: of the scheduler at --scheduler, or of an embedded LocalCluster with
    --workers single-threaded worker processes."""
    from distributed import Client, LocalCluster

    if args.scheduler:
        if args.workers:
            raise UsageError("--workers sizes the embedded cluster; with --scheduler the "
                             "cluster's own workers are used")
        try:
            return Client(args.scheduler, timeout="20s")
        except (OSError, TimeoutError, ValueError) as exc:
            raise UsageError(f"cannot reach the Dask scheduler {args.scheduler}: "
                             f"{str(exc).splitlines()[0] if str(exc) else type(exc).__name__}"
                             ) from None
    cluster = LocalCluster(n_workers=args.workers or os.cpu_count() or 1, threads_per_worker=1,
                           processes=True, dashboard_address=":0", silence_logs=logging.ERROR)
    return Client(cluster)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from singularity_monitor.commands.replay import naming_chain
    from singularity_monitor.offline.fleet import run_fleet
    from singularity_monitor.offline.fleet.bags import find_bags
    from singularity_monitor.offline.fleet.report import chain_entry
    from singularity_monitor.offline.report import chains_report

    options = {}
    for chain, ns in chain_arguments(args).items():
        try:
            options[chain] = fleet_options(ns)
        except UsageError as exc:
            raise UsageError(f"chain {chain!r}: {exc}" if chain else str(exc)) from None
        if chain:
            options[chain].model_factory = naming_chain(chain, options[chain].model_factory)
    bags = find_bags(args.bags)  # a glob that matches nothing: one line before any cluster
    client = client_for(args)
    code = 0
    entries = {}
    try:
        for chain, chain_options in options.items():
            result = run_fleet(bags, Path(args.out) / chain if chain else args.out,
                               chain_options, client,
                               progress=wants_progress(args), found=True)
            if chain:
                print(f"== chain {chain}")
                entries[chain] = chain_entry(result.rows)
            code = max(code, report(result, args.strict))
        if entries:
            index = chains_report(Path(args.out), "fleet", args.bags[0] if len(args.bags) == 1
                                  else f"{len(args.bags)} locations", entries,
                                  page="fleet_report.html")
            print(f"every chain's verdict: {Path(args.out) / index}")
    finally:
        cluster = client.cluster
        client.close()
        if cluster is not None and not args.scheduler:
            cluster.close()
    return code


def report(result, strict: bool) -> int:
    """The printed summary of one fleet run (one chain); its exit code."""
    from singularity_monitor.offline.fleet.summary import primary_field, ranked

    rows = result.rows
    print(f"{len(rows)} bags: {result.count('computed')} computed, {result.count('skipped')} "
          f"up to date, {result.count('failed')} could not be read -> {result.out}")
    p = primary_field()
    for k, r in enumerate(ranked(rows)[:5], 1):
        b = f"bottleneck {r['bottleneck_joint']} {p} {r[f'bottleneck_joint_{p}']:.6g} " \
            f"{r['bottleneck_joint_unit']}" if r.get("bottleneck_joint") else "no bottleneck"
        print(f"{k}. {r['bag']} ({r['robot']}, {r['ticks']} ticks): lambda_min "
              f"{r['lambda_min']:.6g}, {b}")
    for r in rows:
        if r.get("error"):
            print(f"error: {r['error']}")
    print("files: " + ", ".join(result.files) + ", margins/, bags/")
    damaged = [r for r in rows if not r.get("error") and (r.get("truncated")
                                                          or r.get("chunks_damaged"))]
    if strict and (result.count("failed") or damaged):
        print(f"--strict: {result.count('failed')} bag(s) could not be read, {len(damaged)} "
              "read damaged", file=sys.stderr)
        return 1
    return 0
