"""The paper's Sec. VI on a recorded trajectory (default: the package's reference bag).

Finds the joint with the smallest gamma_theta (eq. 9) and the virtual joint with the smallest
gamma_alpha (eq. 14); re-evaluates the trajectory with constant offsets of 0.5, 0.9, 1.1 and 2 x
each bound and reports whether lambda_min enters the singular region (Figs. 9, 13); computes
exact margins (certified root isolation, docs/derivation.md §1) at the bottleneck steps and on an
even subsample of the trajectory, with first-order/exact ratios, certified radii checked
against them and the uncertainty box over every tick. Writes OUT/summary.json, plots and
OUT/report.html (all of it on one self-contained page). With --params FILE holding
``chains: [left, right]`` (a dual-arm robot) each chain is validated into OUT/<chain>/, and
OUT/report.html leads with every chain's verdict.

Example:
  python -m singularity_monitor validate --out validate_out
"""
from __future__ import annotations

import argparse

from singularity_monitor.commands.argtypes import positive_float, positive_int
from singularity_monitor.commands.common import add_progress_argument, wants_progress
from singularity_monitor.commands.replay import (
    add_bag_arguments,
    add_params_argument,
    add_strict_argument,
    chain_arguments,
    finish,
    model_factory,
    naming_chain,
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_bag_arguments(parser, optional_bag=True)
    parser.add_argument("--out", default="validate_out", metavar="DIR",
                        help="output directory (default: ./validate_out)")
    parser.add_argument("--exact-steps", type=positive_int, default=60, metavar="N",
                        help="time steps (evenly subsampled) for exact margins (default 60)")
    parser.add_argument("--range-rot", type=positive_float, default=3.141592653589793,
                        metavar="RAD",
                        help="search range for rotations (default pi)")
    parser.add_argument("--no-plots", action="store_true", help="skip the PNG plots")
    add_progress_argument(parser, "a progress bar over the exact-margin steps")
    add_params_argument(parser)
    add_strict_argument(parser)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    chains = chain_arguments(args)
    code = 0
    summaries = {}
    for chain, ns in chains.items():
        if chain:
            print(f"== chain {chain}")
        out = Path(args.out) / chain if chain else Path(args.out)
        factory = naming_chain(chain, model_factory(ns)) if chain else model_factory(ns)
        chain_code, summaries[chain] = _validate_one(ns, factory, out)
        code = max(code, chain_code)
    if list(chains) != [""]:
        from singularity_monitor import resources
        from singularity_monitor.offline.report import chains_report

        bag = args.bag or str(resources.reference_bag())
        page = chains_report(Path(args.out), "validate", bag, summaries)
        print(f"every chain's verdict: {Path(args.out) / page}")
    return code


def _validate_one(args: argparse.Namespace, factory, out) -> tuple[int, dict]:
    from singularity_monitor import resources
    from singularity_monitor.offline.replay import read_trajectory
    from singularity_monitor.offline.validate import format_table, validate

    bag = args.bag or str(resources.reference_bag())
    traj = read_trajectory(bag, factory, urdf_given=args.urdf is not None,
                           joint_states_topic=args.joint_states)
    result = validate(traj, out, exact_steps=args.exact_steps, range_rot=args.range_rot,
                      range_trans=traj.model.settings.uncertainty.translation_range,
                      plots=not args.no_plots,
                      progress=wants_progress(args))
    print(format_table(result.summary))
    print(f"files in {out}: " + ", ".join(result.files))
    return finish(traj.info["read"], args.strict), result.summary
