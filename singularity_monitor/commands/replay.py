"""Recompute lambda_min and every margin (Theorems 1 and 2) for each joint_states tick of a
recorded rosbag2 MCAP bag (a bag directory or a single .mcap), without a ROS runtime.

Writes OUT/margins.parquet (one row per tick; OUT/margins.csv instead with --csv),
OUT/summary.json (smallest lambda_min and margins and when, bottlenecks, skipped ticks,
truncation) and PNG plots (Figs. 7-12 style). The URDF is
the recorded robot_description unless --urdf is given; base/tip default to the PR2 left arm's
when the robot is the PR2 left arm. MCAP and SQLite3 (.db3) bags are read.

--params FILE reads the chain and model parameters from a monitor params file (ROS 2 format,
``/**: ros__parameters:``); with ``chains: [left, right]`` (a dual-arm robot) every chain is
replayed, one output set per chain in OUT/<chain>/, and the summary is printed per chain;
OUT/report.html leads with every chain's verdict and links to each chain's page.
Options given on the command line apply to every chain.

A truncated bag or a damaged chunk is read as far as it can be: summary.json's "read" and
"notes" and a warning on stderr say what is missing; --strict makes that exit 1.

OUT/report.html shows all of it on one self-contained page (open it in any browser).

Example:
  python -m singularity_monitor replay bags/reference --out replay_out
"""
from __future__ import annotations

import argparse
import sys

from singularity_monitor.commands.common import (
    add_model_arguments,
    add_progress_argument,
    wants_progress,
)
from singularity_monitor.errors import UsageError, one_line


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bag_arguments(parser)
    parser.add_argument("--out", default="replay_out", metavar="DIR",
                        help="output directory (default: ./replay_out)")
    parser.add_argument("--plot-location", action="append", metavar="LOC",
                        help="location for the geometry plots (repeatable; default: the "
                        "bottleneck virtual joint's)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    parser.add_argument("--exact", action="store_true",
                        help="also the exact margin of every element at every tick (about 1 ms "
                        "per tick on a 7-joint arm with every location)")
    parser.add_argument("--csv", action="store_true",
                        help="write margins.csv (10 significant digits) instead of "
                        "margins.parquet (float64, zstd)")
    add_progress_argument(parser)
    add_params_argument(parser)
    add_strict_argument(parser)


def add_params_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--params", metavar="FILE",
                        help="monitor params file (ros__parameters): the chain and model "
                        "parameters; with chains: [left, right] each chain is replayed into "
                        "OUT/<chain>/ (command-line options apply to every chain)")


def chain_arguments(args: argparse.Namespace) -> dict[str, argparse.Namespace]:
    """``{chain: arguments}`` of ``--params FILE`` (``{"": args}`` without it, or for a file
    without ``chains``): the file's values for every model option the command line leaves
    open. UsageError for a file that cannot be used."""
    if not getattr(args, "params", None):
        return {"": args}
    import yaml

    from singularity_monitor.live.chains import chain_configs_from_params

    try:
        with open(args.params, encoding="utf-8") as handle:
            doc = yaml.safe_load(handle)
        params = next(iter(doc.values()))["ros__parameters"]
        configs = chain_configs_from_params(params)
    except OSError as exc:
        raise UsageError(f"--params {args.params}: {exc.strerror or exc}") from None
    except (yaml.YAMLError, AttributeError, StopIteration, KeyError, TypeError) as exc:
        raise UsageError(f"--params {args.params}: not a params file (/**: ros__parameters:"
                         f" ...): {one_line(exc)}") from None
    except ValueError as exc:  # ConfigError: a bad chain or value, named
        raise UsageError(f"--params {args.params}: {exc}") from None
    if len(configs) > 1 and (args.base or args.tip):
        raise UsageError("--base and --tip set one chain: the params file has chains "
                         f"{', '.join(configs)} (set <chain>.base_link there)")
    out = {}
    for chain, c in configs.items():
        joint = list(c.joint_uncertainties) or float(c.joint_uncertainty)
        file_values = {"base": c.base_link or None, "tip": c.tip_link or None,
                       "lambda0": c.lambda_0, "reference": c.reference, "rows": c.rows,
                       "length_scale": c.length_scale, "locations": list(c.locations),
                       "joint_uncertainty": joint,
                       "translation_uncertainty": c.translation_uncertainty,
                       "rotation_uncertainty": c.rotation_uncertainty,
                       "translation_range": c.translation_range}
        ns = argparse.Namespace(**vars(args))
        for key, value in file_values.items():
            if getattr(ns, key, None) is None:
                setattr(ns, key, value)
        out[chain] = ns
    return out


def add_strict_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 if any part of the bag could not be read (a truncated "
                        "file, a damaged chunk); without it such a bag is read as far as it "
                        "can be, with a warning on stderr")


def read_problems(read: dict) -> list[str]:
    """Warnings (one line each) about what of the bag could not be read; [] for a bag read
    completely. Printed on stderr by replay and validate; --strict turns them into exit 1."""
    from singularity_monitor.offline.source import damage_notes, truncation_note

    cut = truncation_note(read)  # the same line as summary.json's note
    return ([cut] if cut else []) + damage_notes(read)


def finish(read: dict, strict: bool) -> int:
    """Prints the read warnings on stderr; the exit code (1 with --strict and any damage)."""
    problems = read_problems(read)
    for line in problems:
        print(f"warning: {line}", file=sys.stderr)
    damaged = read.get("truncated") or read.get("chunks_damaged")
    if strict and damaged:
        print("error: --strict: the bag was not read completely", file=sys.stderr)
        return 1
    return 0


def add_bag_arguments(parser: argparse.ArgumentParser, optional_bag: bool = False) -> None:
    if optional_bag:
        parser.add_argument("bag", nargs="?", metavar="BAG",
                            help="bag directory or .mcap file (default: the reference bag)")
    else:
        parser.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    add_model_arguments(parser, urdf_help="URDF file (default: the bag's robot_description)")
    parser.add_argument("--joint-states", metavar="TOPIC",
                        help="JointState topic (default: /joint_states or the only one)")


def model_factory(args: argparse.Namespace):
    """urdf_text (from the bag, or None with --urdf) -> MarginModel, via build_model."""
    from singularity_monitor import resources
    from singularity_monitor.commands.common import build_model
    from singularity_monitor.core.urdf import UrdfError, load_urdf

    def make(urdf_text, recorded=None):
        ns = argparse.Namespace(**vars(args))
        recorded = recorded or {}
        chains = getattr(ns, "chains", None)  # fleet --chain ROBOT=BASE,TIP: before the recorded
        if chains and (ns.base is None or ns.tip is None) and urdf_text is not None:
            try:
                robot = load_urdf(urdf_text).name
            except UrdfError as exc:
                raise UsageError(f"recorded robot_description: {exc}") from None
            if robot in chains:
                ns.base, ns.tip = ns.base or chains[robot][0], ns.tip or chains[robot][1]
        if recorded.get("base_link") and recorded.get("tip_link"):
            ns.base = ns.base or recorded["base_link"]
            ns.tip = ns.tip or recorded["tip_link"]
        if (ns.base is None or ns.tip is None) and urdf_text is not None:
            try:
                name = load_urdf(urdf_text).name
            except UrdfError as exc:
                raise UsageError(f"recorded robot_description: {exc}") from None
            if name == "pr2_left_arm":
                d = resources.pr2_defaults()
                ns.base = ns.base or d["base_link"]
                ns.tip = ns.tip or d["tip_link"]
            elif chains is not None:
                raise UsageError(f"the recorded robot is {name!r}: pass --chain "
                                 f"{name}=BASE,TIP (or --base and --tip)")
            else:
                raise UsageError(f"the recorded robot is {name!r} and the bag holds no monitor "
                                 "configuration: pass --base and --tip")
        if ns.urdf is None and urdf_text is None:
            raise UsageError("no URDF: pass --urdf")
        return build_model(ns, urdf_text, recorded)

    return make


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from singularity_monitor.offline.replay import replay, replay_chains
    from singularity_monitor.offline.report import REPORT_FILE

    options = dict(joint_states_topic=args.joint_states,
                   progress=wants_progress(args),
                   plot_locations=args.plot_location, plots=not args.no_plots,
                   table_format="csv" if args.csv else "parquet")
    chains = chain_arguments(args)
    if list(chains) == [""]:
        one = chains[""]
        result = replay(args.bag, args.out, model_factory(one), urdf_given=args.urdf is not None,
                        **options)
        print_summary(result)
        return finish(result.summary["read"], args.strict)
    factories = {c: naming_chain(c, model_factory(ns)) for c, ns in chains.items()}
    results = replay_chains(args.bag, args.out, factories, urdf_given=args.urdf is not None,
                            **options)
    code = 0
    for chain, result in results.items():
        print(f"== chain {chain}")
        print_summary(result)
        code = max(code, finish(result.summary["read"], args.strict))
    print(f"every chain's verdict: {Path(args.out) / REPORT_FILE}")
    return code


def naming_chain(chain: str, factory):
    """``factory``, whose refusals (a link not in the URDF, a bad value) name the chain."""
    def make(urdf_text, recorded=None):
        try:
            return factory(urdf_text, recorded)
        except UsageError as exc:
            raise UsageError(f"chain {chain!r}: {exc}") from None

    return make


def print_summary(result) -> None:
    """The printed summary of one replay (one chain)."""
    from singularity_monitor.data import loss

    s = result.summary
    lam = s["lambda_min"]
    print(f"{loss.describe(s['ticks'], s['messages'], s['gaps'], s['gaps']['recorder_lost'])}"
          f" on {s['joint_states_topic']} ({s['skipped']['nonfinite_ticks']} non-finite "
          f"skipped) -> {result.out_dir}")
    print(f"smallest lambda_min {lam['min']:.6g} at t = {lam['t']:.3f} s "
          f"(lambda_0 = {s['lambda_0']:g}; {lam['singular_ticks']} ticks in the singular region)")
    for key, label in (("bottleneck_joint", "bottleneck joint"),
                       ("bottleneck_virtual_joint", "bottleneck geometry error")):
        b = s[key]
        if b:
            print(f"{label}: {b['name']} margin {b['margin']:.6g} {b['unit']} at t = "
                  f"{b['t']:.3f} s")
    for note in s["notes"]:
        print(f"note: {note}")
    print("files: " + ", ".join(result.files))
