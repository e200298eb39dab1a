"""Arguments and set-up shared by the commands that build a MarginModel from a URDF."""
from __future__ import annotations

import argparse
import sys

from singularity_monitor.commands.argtypes import nonneg_float, nonneg_floats, positive_float
from singularity_monitor.core.defaults import DEFAULT_LAMBDA_0
from singularity_monitor.errors import UsageError, one_line


def add_model_arguments(parser: argparse.ArgumentParser, urdf_help: str | None = None) -> None:
    """--urdf --base --tip --lambda0 (also --lambda-0, --lambda_0) --reference --rows --locations
    (PR2 left arm defaults)."""
    parser.add_argument("--urdf", metavar="FILE",
                        help=urdf_help or "URDF file (default: the package's PR2 left arm)")
    parser.add_argument("--base", metavar="LINK", help="chain base link (default: torso_lift_link "
                        "for the PR2 URDF)")
    parser.add_argument("--tip", metavar="LINK", help="chain tip link (default: "
                        "l_gripper_tool_frame for the PR2 URDF)")
    # --lambda-0 and --lambda_0 spell it as the node's parameter lambda_0 does.
    parser.add_argument("--lambda0", "--lambda-0", "--lambda_0", dest="lambda0",
                        type=nonneg_float, default=None, metavar="L0",
                        help=f"singular-region threshold lambda_0 (default {DEFAULT_LAMBDA_0:g})")
    parser.add_argument("--reference", choices=("spatial", "end_effector"), default=None,
                        help="Jacobian reference: the paper's spatial J (default) or the "
                        "tip-origin velocity in base axes")
    parser.add_argument("--rows", choices=("full", "translation", "rotation"), default=None,
                        help="task rows of J (default full)")
    parser.add_argument("--length-scale", type=positive_float, default=None, metavar="M",
                        help="divide J's linear rows by this length in metres (default 1; "
                        "see docs/core.md on choosing lambda_0)")
    parser.add_argument("--locations", default=None, metavar="LIST",
                        help="uncertainty-chain locations: all (default), none, or "
                        "base,JOINT,... (after JOINT)")
    unc = parser.add_argument_group(
        "stated uncertainties (all errors at once: the certified box, docs/certified.md)")
    unc.add_argument("--joint-uncertainty", type=nonneg_floats, default=None, metavar="X[,X,...]",
                     help="every joint's error (rad; m for a prismatic joint), or one value per "
                     "joint, base to tip (default 0)")
    unc.add_argument("--translation-uncertainty", type=nonneg_float, default=None, metavar="M",
                     help="every geometry translation error t* (m, default 0)")
    unc.add_argument("--rotation-uncertainty", type=nonneg_float, default=None, metavar="RAD",
                     help="every geometry rotation error r* (rad, default 0)")
    unc.add_argument("--translation-range", type=positive_float, default=None, metavar="M",
                     help="search range of the exact margins of translations and prismatic "
                     "joints (m, default 1; rotations: pi)")


def add_progress_argument(parser: argparse.ArgumentParser, bar: str = "a progress bar") -> None:
    """--progress: ``bar`` on stderr even when stderr is not a terminal (:func:`wants_progress`)."""
    parser.add_argument("--progress", action="store_true",
                        help=f"show {bar} on stderr even when it is not a terminal")


def wants_progress(args: argparse.Namespace) -> bool:
    """A progress bar on a terminal, and anywhere with --progress."""
    return bool(args.progress or sys.stderr.isatty())


#: what an option left open means (the package's defaults)
DEFAULTS = {"reference": "spatial", "rows": "full", "length_scale": 1.0, "locations": "all",
            "joint_uncertainty": 0.0, "translation_uncertainty": 0.0,
            "rotation_uncertainty": 0.0, "translation_range": 1.0}


def build_model(args: argparse.Namespace, urdf_text: str | None = None,
                recorded: dict | None = None, exact: bool | None = None):
    """MarginModel from the parsed arguments; URDF from --urdf, else urdf_text, else the PR2.
    Every setting the command line leaves open comes from ``recorded`` (the monitor's
    configuration recorded in a bag, when there is one), else from :data:`DEFAULTS`.
    ``exact``: compute exact margins every tick (default: the ``--exact`` option, if any)."""
    from singularity_monitor.data import run_config

    recorded = recorded or {}

    def setting(name: str, option: str | None = None):
        given = getattr(args, option or name, None)
        if given is not None:
            return given
        value = recorded.get(name, DEFAULTS.get(name))
        if isinstance(value, run_config.NotUnderstood):  # no certificate for an unknown box
            raise UsageError(f"{value}: the uncertainty box would not be the monitor's; pass "
                             f"--{(option or name).replace('_', '-')} to replay with a value")
        return value

    from singularity_monitor import resources
    from singularity_monitor.core.certified import Uncertainty
    from singularity_monitor.core.margins import MarginModel, MarginSettings, parse_locations
    from singularity_monitor.core.urdf import load_urdf

    defaults = resources.pr2_defaults()
    use_pr2 = args.urdf is None and urdf_text is None
    base = args.base or recorded.get("base_link") or (defaults["base_link"] if use_pr2 else None)
    tip = args.tip or recorded.get("tip_link") or (defaults["tip_link"] if use_pr2 else None)
    if base is None or tip is None:
        raise UsageError("--base and --tip are required with a URDF other than the PR2 default "
                         "(python -m singularity_monitor describe --urdf FILE lists its chains)")
    try:
        lambda0 = setting("lambda_0", "lambda0")
        lambda0 = DEFAULT_LAMBDA_0 if lambda0 is None else float(lambda0)
        robot = load_urdf(args.urdf if args.urdf is not None else
                          (urdf_text if urdf_text is not None else resources.pr2_urdf()))
        chain = robot.chain(base, tip)
        joint = setting("joint_uncertainty")
        uncertainty = Uncertainty(
            joint=tuple(joint) if isinstance(joint, (list, tuple)) else float(joint),
            translation=float(setting("translation_uncertainty")),
            rotation=float(setting("rotation_uncertainty")),
            translation_range=float(setting("translation_range")))
        settings = MarginSettings(lambda_0=lambda0, reference=setting("reference"),
                                  rows=setting("rows"),
                                  locations=parse_locations(setting("locations")),
                                  length_scale=float(setting("length_scale")),
                                  uncertainty=uncertainty,
                                  exact=bool(getattr(args, "exact", False) if exact is None
                                             else exact))
        return MarginModel(chain, settings)
    except (ValueError, TypeError) as exc:  # a bad --locations or --lambda0: the user's input
        # (a recorded configuration's values are checked by run_config.parse; TypeError too,
        # so a value of a wrong type from anywhere is one line, not a traceback)
        raise UsageError(one_line(exc)) from None
