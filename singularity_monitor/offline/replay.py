"""Offline replay: stream a bag's joint_states through the batched core, like the live monitor.

ROS-free (no rclpy). The pipeline, all streaming (memory does not grow with the bag's length):

1. :class:`~singularity_monitor.data.bag.BagReader` yields the raw CDR of ``joint_states`` (and the
   first ``robot_description``, which gives the URDF unless the caller brings one).
2. :class:`~singularity_monitor.data.joint_states.BatchDecoder` reads stamp, names and positions
   straight from the CDR bytes of a batch in one compiled call (the name lists are cached).
3. :class:`~singularity_monitor.data.joint_states.JointStateMerger` merges them by name, block by
   block -- the same implementation the live monitor uses one message at a time (rules in
   :mod:`singularity_monitor.data.joint_states`): a message updates the chain joints it names
   (extra joints are ignored); it is a *tick* when it names at least one chain joint and
   leaves every chain joint known. Malformed messages, messages with a non-finite chain-joint
   position and messages with no chain joint are skipped (not merged) and counted.
4. :meth:`MarginModel.evaluate_batch` computes lambda_min, lambda'_j and gamma_theta_j (eq. 9,
   11), lambda~'_alpha and gamma_alpha (eq. 14-16) for a block of ticks; the block is written to
   ``margins.parquet`` (:mod:`singularity_monitor.data.parquet`, one row group per block) or
   ``margins.csv`` (:mod:`singularity_monitor.data.fastcsv`) and folded into running minima.

:func:`stream` is that pass (the fleet runs it on chunk ranges of a bag); :func:`replay` writes
the table, summary.json and the plots; :func:`read_trajectory` gives the whole trajectory as
arrays (validate). Errors are :class:`ReplayError` with one line.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from singularity_monitor import interrupt
from singularity_monitor.core.margins import BatchMargins, MarginModel
from singularity_monitor.data.loss import StampGaps
from singularity_monitor.data.outdir import StagedDir
from singularity_monitor.data.run_config import settings as run_config_settings
from singularity_monitor.errors import ReplayError
from singularity_monitor.offline.outputs import TableSink, write_json
from singularity_monitor.offline.plots import stated_uncertainty
from singularity_monitor.offline.series import Series
from singularity_monitor.offline.source import (
    BLOCK,
    BagSource,
    ModelFactory,
    SourceFacts,
    damage_notes,
    read_report,
    time_base,
    truncation_note,
)
from singularity_monitor.offline.summary import RunStats

__all__ = ["Pass", "ReplayResult", "TABLE_FILES", "Trajectory", "bag_summary", "read_trajectory",
           "replay", "replay_chains", "run_config", "stream"]


@dataclass
class ReplayResult:
    summary: dict
    out_dir: Path
    files: list


#: the per-tick table's file name by format
TABLE_FILES = {"parquet": "margins.parquet", "csv": "margins.csv"}


@dataclass
class Pass:
    """What one streaming pass over a bag (or a chunk range of it) produced besides the table:
    the model, running stats, the decimated series (None when not kept), the clock and first
    tick time of the table's ``t`` column, and what the source saw."""

    model: MarginModel
    stats: RunStats
    series: Series | None
    clock: str
    t0: int | None
    facts: SourceFacts


def run_config(model: MarginModel, facts: SourceFacts, clock: str) -> dict:
    """The run's configuration, as stored with the per-tick table (Parquet schema metadata):
    every setting of a recorded configuration (:data:`~singularity_monitor.data.run_config.
    KEYS`), and where the data came from."""
    import singularity_monitor

    return {"bag": facts.bag, "robot": model.chain.robot_name,
            **run_config_settings(model), "joints": list(model.chain.names),
            "joint_states_topic": facts.topic, "urdf_source": facts.urdf_source or "--urdf",
            "time_base": _time_base_name(clock),
            "singularity_monitor": singularity_monitor.__version__}


def stream(src: BagSource, table_path: Path | None, keep_series: bool = True,
           clock: str | None = None, t0: int | None = None, check: bool = True,
           config: dict | None = None,
           observe: Callable[[BatchMargins], None] | None = None) -> Pass:
    """One pass of ``src`` through the batched core: each block of ticks is evaluated, written
    to the table at ``table_path`` (.csv or .parquet; None: no table) and folded into the
    stats. ``clock``/``t0``: the time base of ``t`` when known beforehand (a chunk range after
    the first), else taken from the first tick. ``check``: no tick at all is an error (a
    whole bag). ``config``: more entries for the table's stored configuration. ``observe``:
    called with each block's margins. The table is renamed into place only when the pass
    succeeds."""
    stats: RunStats | None = None
    series: Series | None = None
    sink: TableSink | None = None
    clock = clock or "log_ns"
    given_t0 = t0
    try:
        for blk in src.blocks():
            interrupt.check()  # a Ctrl-C or SIGTERM swallowed inside a compile stops here
            model = src.model
            assert model is not None, "a block comes only once the source has its model"
            if stats is None:
                stats = RunStats(model)
                series = Series(model.fields) if keep_series else None
            if blk.q.shape[0] == 0:
                continue
            if t0 is None:
                clock = time_base(blk.stamp_ns)
                t0 = int(getattr(blk, clock)[0])
            res = model.evaluate_batch(blk.q)
            t = (getattr(blk, clock) - t0) * 1e-9
            if sink is None and table_path is not None:
                cfg = dict(run_config(model, src.facts(), clock), **(config or {}))
                sink = TableSink(table_path, model, cfg)
            if sink is not None:
                sink.write_ticks(blk.stamp_ns, blk.log_ns, t, res)
            stats.add(blk.log_ns, blk.stamp_ns, res)
            if observe is not None:
                observe(res)
            if series is not None:
                series.add(t, res.values)
        model = src.model
        assert model is not None, "blocks() raises ReplayError when the bag gives no model"
        if stats is None:
            stats = RunStats(model)
        if check:
            src.check_ticks(stats.ticks)
        if sink is not None:
            finished = sink
            sink = None  # closed (or failed closing): not abandoned below
            finished.close()
    except BaseException:
        if sink is not None:
            sink.abandon()
        raise
    return Pass(model, stats, series, clock, t0 if given_t0 is None else given_t0,
                src.facts())


def replay(bag, out_dir, model_factory: ModelFactory, urdf_given: bool = False,
           joint_states_topic: str | None = None, progress: bool = False,
           plot_locations: list[str] | None = None, plots: bool = True,
           block: int = BLOCK, uncertainty: dict | None = None,
           table_format: str = "parquet") -> ReplayResult:
    """Replay ``bag`` into ``out_dir`` (margins.parquet or, with ``table_format="csv"``,
    margins.csv; summary.json; PNG plots; report.html). ``uncertainty``: the configured
    ``joint`` / ``translation`` / ``rotation`` errors (rad, m, rad; None: not configured), drawn
    on the margin plots and compared in the report.

    ``model_factory(urdf_text)`` builds the MarginModel: called with None when ``urdf_given``
    (the caller has its own URDF), else with the recorded robot_description text.

    The outputs are built in a hidden sibling of ``out_dir`` and swapped into place at the end
    (:class:`~singularity_monitor.data.outdir.StagedDir`): a stop (SIGINT, SIGTERM, even
    SIGKILL) or a failure at any point leaves an earlier run's outputs whole, never this run's
    table beside that run's summary; an existing ``out_dir`` that is not ours is refused."""
    bag, out_dir = Path(bag), Path(out_dir)
    with StagedDir(out_dir) as stage:
        result = _replay_into(bag, stage.path, model_factory, urdf_given, joint_states_topic,
                              progress, plot_locations, plots, block, uncertainty,
                              table_format)
        stage.commit()
    return ReplayResult(result.summary, out_dir, result.files)


def replay_chains(bag, out_dir, factories: dict[str, ModelFactory], urdf_given: bool = False,
                  **options) -> dict[str, ReplayResult]:
    """:func:`replay` of several chains of one bag (a dual-arm robot's joint_states): one
    output set per chain in ``out_dir/<chain>/``, each exactly what :func:`replay` writes for
    that chain alone (the same merge, evaluation and summary: each chain's pass is one
    single-chain replay, so the bag is read once per chain). The whole ``out_dir`` is staged
    and swapped in at the end, as :func:`replay` does: a stop leaves every chain's earlier
    outputs whole. ``out_dir/report.html`` leads with every chain's verdict and links to each
    chain's page. ``options``: :func:`replay`'s keyword arguments."""
    bag, out_dir = Path(bag), Path(out_dir)
    args: dict[str, Any] = dict(joint_states_topic=None, progress=False, plot_locations=None,
                                plots=True, block=BLOCK, uncertainty=None,
                                table_format="parquet")
    unknown = set(options) - set(args)
    if unknown:
        raise TypeError(f"unknown replay option(s): {', '.join(sorted(unknown))}")
    args.update(options)
    out = {}
    with StagedDir(out_dir) as stage:
        for chain, factory in factories.items():
            (stage.path / chain).mkdir()
            r = _replay_into(bag, stage.path / chain, factory, urdf_given, **args)
            out[chain] = ReplayResult(r.summary, out_dir / chain, r.files)
        from singularity_monitor.offline.report import chains_report

        chains_report(stage.path, "replay", str(bag), {c: r.summary for c, r in out.items()})
        stage.commit()
    return out


def _replay_into(bag: Path, out_dir: Path, model_factory: ModelFactory, urdf_given: bool,
                 joint_states_topic: str | None, progress: bool,
                 plot_locations: list[str] | None, plots: bool, block: int,
                 uncertainty: dict | None, table_format: str) -> ReplayResult:
    """:func:`replay` writing into the staging directory ``out_dir``."""
    if plot_locations:
        model_factory = _checking_plot_locations(model_factory, plot_locations)
    src = BagSource(bag, model_factory, urdf_given, joint_states_topic, block, progress)
    name = TABLE_FILES[table_format]
    run = stream(src, out_dir / name)
    summary = bag_summary(run)
    files = [name, "summary.json"]
    if uncertainty is None:
        uncertainty = stated_uncertainty(run.model)
    if plots:
        from singularity_monitor.offline.plots import replay_plots

        locs = plot_locations or _default_plot_locations(run.model, summary)
        try:
            files += replay_plots(out_dir, run.model, run.series, locs, uncertainty, summary)
        except OSError as exc:
            raise ReplayError(f"cannot write plots to {out_dir}: {exc.strerror or exc}") from None
    from singularity_monitor.offline.report import replay_report

    summary["uncertainty"] = dict(uncertainty)
    files.append(replay_report(out_dir, summary, run.model, run.series, files, uncertainty))
    summary["files"] = files
    summary["plot_decimation"] = int(run.series.stride) if run.series else 1
    write_json(out_dir / "summary.json", summary)
    return ReplayResult(summary, out_dir, files)


def _checking_plot_locations(factory: ModelFactory, wanted: list[str]) -> ModelFactory:
    """``factory``, refusing a model that has no geometry error at a location of ``wanted``
    (the user's --plot-location: one line as soon as the model is known, not a plot quietly
    left out after the whole bag was read)."""
    def make(urdf_text, recorded=None):
        model = factory(urdf_text, recorded)
        have = list(dict.fromkeys(e.location for e in model.virtual_elements
                                  if e.location is not None))  # every virtual element has one
        bad = [loc for loc in wanted if loc not in have]
        if bad:
            raise ReplayError(f"--plot-location {bad[0]}: no geometry errors there (locations: "
                              f"{', '.join(have) or 'none, see --locations'})")
        return model

    return make


def _time_base_name(clock: str) -> str:
    return "header.stamp" if clock == "stamp_ns" else "log_time"


def _default_plot_locations(model: MarginModel, summary: dict) -> list[str]:
    b = summary.get("bottleneck_virtual_joint")
    location = (model.elements[[e.key for e in model.elements].index(b["name"])].location
                if b else None)  # a virtual joint's element: always at a location
    return [location] if location is not None else list(model.locations[:1])


def bag_summary(run: Pass) -> dict:
    """summary.json of a pass (without ``files``): every section but the plots'."""
    model, src, stats, clock, t0 = run.model, run.facts, run.stats, run.clock, run.t0
    st = model.settings
    rep = read_report(src.report)
    expected = src.expected
    notes = list(src.notes)
    rep["joint_states_expected"] = expected  # from metadata.yaml, when the bag has one
    rep["joint_states_missing"] = max(expected - src.messages, 0) if expected else None
    if rep["truncated"]:
        if expected:
            notes.append(f"{rep['joint_states_missing']} of {expected} {src.topic} "
                         "messages listed in metadata.yaml are missing")
        notes.append(truncation_note(rep))
    notes.extend(damage_notes(rep))  # damaged/recovered chunks, metadata.yaml remarks
    sections = stats.sections(clock, t0)
    sections["gaps"]["recorder_lost"] = src.recorder_loss  # record's loss.json, if any
    if stats.ticks and stats.singular_ticks > 0.9 * stats.ticks:
        notes.append(f"{100 * stats.singular_ticks / stats.ticks:.0f}% of the ticks are inside "
                     f"the singular region: lambda_0 = {st.lambda_0:g} may not suit this arm's "
                     "size or units (see length_scale, docs/core.md)")
    return {
        "bag": str(src.bag),
        "robot": model.chain.robot_name,
        "urdf_source": src.urdf_source or "--urdf",
        "base_link": model.chain.base_link,
        "tip_link": model.chain.tip_link,
        "lambda_0": float(st.lambda_0),
        "reference": st.reference,
        "rows": st.rows,
        "length_scale": float(st.length_scale),
        "locations": list(model.locations),
        "joint_states_topic": src.topic,
        "messages": src.messages,
        "ticks": sections.pop("ticks"),
        "skipped": src.skipped_summary(),
        "ignored_joints": sorted(src.extra),
        "duration_s": sections.pop("duration_s"),
        "time_base": _time_base_name(clock),
        **sections,
        "read": rep,
        "fields": [{"name": f.name, "scope": f.scope.value, "unit": f.unit,
                    "description": f.description} for f in model.fields],
        "units": "margins in rad (revolute joints, r* axes) or m (prismatic joints, t* axes), "
                 "per element under 'unit'; null = unbounded; t in s from the first tick "
                 "(time_base: the joint_states header stamp, or the log time when the "
                 "messages are not stamped)",
        "notes": list(model.notes) + notes,
    }


@dataclass
class Trajectory:
    model: MarginModel
    log_ns: np.ndarray
    stamp_ns: np.ndarray
    q: np.ndarray
    info: dict

    @property
    def t(self) -> np.ndarray:
        """Seconds from the first tick on the bag's clock (see :func:`time_base`)."""
        ns = getattr(self, time_base(self.stamp_ns))
        return (ns - ns[0]) * 1e-9


def read_trajectory(bag, model_factory: ModelFactory, urdf_given: bool = False,
                    joint_states_topic: str | None = None) -> Trajectory:
    """Every tick of ``bag`` as arrays (merged exactly as :func:`replay` merges them)."""
    src = BagSource(Path(bag), model_factory, urdf_given, joint_states_topic)
    blocks = list(src.blocks())
    ticks = sum(b.q.shape[0] for b in blocks)
    src.check_ticks(ticks)
    log_ns = np.concatenate([b.log_ns for b in blocks])
    stamp_ns = np.concatenate([b.stamp_ns for b in blocks])
    gaps = StampGaps()
    gaps.see_all(stamp_ns)
    info = {"bag": str(src.bag), "messages": src.messages, "ticks": ticks,
            "gaps": dict(gaps.to_dict(), recorder_lost=src.facts().recorder_loss),
            "urdf_source": src.urdf_source or "--urdf", "joint_states_topic": src.topic,
            "skipped": src.skipped_summary(),
            "read": read_report(src.report)}
    assert src.model is not None, "blocks() raises ReplayError when the bag gives no model"
    return Trajectory(src.model, log_ns, stamp_ns, np.concatenate([b.q for b in blocks]), info)

