"""The fleet's Dask tasks: plain functions of their arguments, run on any worker.

* :func:`plan_bag` (one per bag): the fingerprint; if the bag's output is complete and current
  (:mod:`.resume`), nothing more. Otherwise how to read it: whole, or, when it has more
  joint_states messages than ``max_ticks`` and an intact chunk index, as chunk ranges cut at
  clean boundaries (with what every range needs beforehand: the recorded URDF and the first
  tick's clock, which ``t`` counts from).
* :func:`run_range` (one per range, or one for a whole bag): the replay pass of that range
  (:func:`~singularity_monitor.offline.replay.stream`) into its own Parquet part file; a range
  first recovers the configuration known at its start from the chunks before it.
* :func:`finish_bag` (one per bag, after its ranges): merges the ranges (:mod:`.merge`),
  writes the bag's summary.json (the one replay writes) and, last, its manifest; returns the
  bag's summary row. A range that met a damaged chunk makes the bag be read whole instead, as
  does damage between the chunks (found when planning: every record but the chunks' contents
  walked as a whole read walks it), so a damaged bag gives exactly what a single replay gives.

Every deliberate error (a damaged or foreign bag, a robot without a chain...) becomes the bag's
``error``; the run goes on.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from singularity_monitor.data.bag import clean_boundaries
from singularity_monitor.data.bag.mcap_storage import McapStorage
from singularity_monitor.data.outdir import make_dir, remove_tree
from singularity_monitor.errors import ReplayError, SingularityMonitorError, one_line
from singularity_monitor.offline.fleet.bags import bag_id, fingerprint, local_bag
from singularity_monitor.offline.fleet.merge import (
    lambda_histogram,
    merge_histograms,
    merge_passes,
)
from singularity_monitor.offline.fleet.resume import Layout, config_hash, file_entry, read_current
from singularity_monitor.offline.fleet.summary import error_row, summary_row
from singularity_monitor.offline.outputs import write_json
from singularity_monitor.offline.plots import stated_uncertainty
from singularity_monitor.offline.replay import Pass, bag_summary, stream
from singularity_monitor.offline.source import (
    BagSource,
    ModelFactory,
    robot_description_text,
    state_before,
    time_base,
)

__all__ = ["FleetOptions", "Plan", "RangeResult", "finish_bag", "plan_bag", "run_range"]

#: bins of the fleet's per-tick lambda_min histogram: log10 from -8 to 1, plus an underflow
#: (lambda_min below 1e-8, zero included) and an overflow bin


@dataclass
class FleetOptions:
    """What every bag of a fleet run is replayed with.

    ``model_factory``/``urdf_given``/``joint_states_topic`` as for replay; ``max_ticks``: a bag
    with more joint_states messages is split into chunk ranges of about that many; ``options``:
    the replay options as JSON-able values (with a digest of a given URDF), which with the
    schema and the version make the configuration a bag's output is current for."""

    model_factory: ModelFactory
    urdf_given: bool = False
    joint_states_topic: str | None = None
    max_ticks: int = 1_000_000
    options: dict = field(default_factory=dict)

    @property
    def config(self) -> str:
        return config_hash(dict(self.options, joint_states=self.joint_states_topic,
                                urdf_given=self.urdf_given))


@dataclass
class Plan:
    """How one bag is read (see the module doc)."""

    url: str
    bag_id: str
    config: str
    fingerprint: str | None = None
    manifest: dict | None = None  # set when the output is complete and current: skipped
    error: str | None = None
    ranges: list | None = None    # [(first chunk, stop chunk)], None: read whole
    boundaries: list = field(default_factory=list)
    urdf_text: str | None = None
    urdf_source: str = ""
    clock: str = "log_ns"
    t0: int | None = None
    expected: int | None = None
    bytes_total: int = 0
    chunks_total: int = 0
    read_expected: dict = field(default_factory=dict)
    read_notes: list = field(default_factory=list)


@dataclass
class RangeResult:
    k: int
    run: Pass | None = None
    part: str | None = None  # the part file's name, when the range had ticks
    hist: np.ndarray | None = None
    damaged: str | None = None  # a chunk range could not be read: read the bag whole
    error: str | None = None


def _message(exc: BaseException, bag, url: str) -> str:
    """One line, naming the bag as the user named it (not a worker's local copy)."""
    return one_line(exc).replace(str(bag), url) if bag is not None else one_line(exc)


def plan_bag(url: str, out: str, options: FleetOptions) -> Plan:
    """Task: the plan of one bag (module doc)."""
    plan = Plan(url, bag_id(url), options.config)
    bag = None
    try:
        plan.fingerprint = fingerprint(url)
        layout = Layout(out)
        plan.manifest = read_current(layout, plan.bag_id, plan.fingerprint, plan.config)
        if plan.manifest is not None:
            return plan
        # not current: the earlier output no longer stands. Remove it (manifest first) before
        # any range overwrites a part file, or a run killed after writing a part would leave
        # the old manifest naming parts that hold this run's ticks, and be skipped as current
        forget(layout, plan.bag_id)
        with local_bag(url) as bag:
            _split(plan, bag, options)
    except SingularityMonitorError as exc:
        plan.error = _message(exc, bag, url)
    return plan


def _split(plan: Plan, bag, options: FleetOptions) -> None:
    """Fill in the chunk ranges of a bag worth splitting (else leave it whole)."""
    src = BagSource(bag, options.model_factory, options.urdf_given, options.joint_states_topic)
    reader = src.open()
    chunks = reader.chunks()
    counts, counted_by = reader.expected_counts()
    if chunks is None or counts is None or counted_by != "summary":  # no index/statistics
        return
    total = sum(c.messages.get(src.topic, 0) for c in chunks)
    if total <= options.max_ticks:
        return
    clean = set(clean_boundaries(chunks))
    cuts, acc = [0], 0
    for i, c in enumerate(chunks):
        if i in clean and acc >= options.max_ticks:
            cuts.append(i)
            acc = 0
        acc += c.messages.get(src.topic, 0)
    if len(cuts) == 1:
        return
    if not _intact_between_chunks(reader.between_chunks()):
        return  # damage outside the chunks: the whole read reports it, as replay's does
    ranges = list(zip(cuts, cuts[1:] + [len(chunks)]))
    if not options.urdf_given:
        found = _first_robot_description(reader, chunks, src.rd_topics, bag)
        if found is None:  # the whole-bag pass says why, as replay does
            return
        plan.urdf_source, plan.urdf_text = found
    first = BagSource(bag, options.model_factory, options.urdf_given,
                      options.joint_states_topic, block=256, urdf_text=plan.urdf_text,
                      chunk_range=ranges[0])
    for blk in first.blocks():
        if blk.q.shape[0]:
            plan.clock = time_base(blk.stamp_ns)
            plan.t0 = int(getattr(blk, plan.clock)[0])
            break
    if plan.t0 is None:  # no tick in the first range: read whole
        plan.urdf_text, plan.urdf_source = None, ""
        return
    plan.ranges, plan.boundaries = ranges, sorted(clean)
    plan.expected = src.expected
    # what a whole-bag read of this intact bag reports (BagReader.batches): the summaries'
    # counts of the topics read, and the storage's and metadata.yaml's remarks
    wanted = {src.topic} | set(src.rd_topics)
    plan.read_expected = {t: n for t, n in counts.items()
                          if t in wanted or t.lstrip("/") in wanted}
    storage = reader.storage
    assert isinstance(storage, McapStorage), "only an MCAP storage has a chunk index"
    plan.read_notes = list(storage.notes) + reader.metadata_notes()
    plan.bytes_total = sum(f.stat().st_size for f in reader.files)
    plan.chunks_total = len(chunks)


def _intact_between_chunks(report) -> bool:
    """Nothing outside the chunks that a whole read would report (the ranges read only the
    chunks, and merge_passes reports the rest as intact)."""
    return (not report.truncated and not report.damaged and not report.recovered
            and not report.skipped_records and report.error is None and not report.notes
            and report.bytes_read_ok == report.bytes_total)


def _first_robot_description(reader, chunks, topics, bag) -> tuple[str, str] | None:
    """(source, URDF text) of the first robot_description message (the chunk index says
    which chunk holds one), or None."""
    for i, c in enumerate(chunks):
        if any(t in c.messages for t in topics):
            for batch in reader.chunk_batches(i, i + 1, topics=sorted(topics)):
                topic = batch.entries[batch.topic[0]][0]
                return f"{topic} (recorded)", robot_description_text(batch.data(0), bag)
    return None


def run_range(plan: Plan, k: int, out: str, options: FleetOptions) -> RangeResult:
    """Task: range ``k`` of the bag (or the whole bag) into its part file (module doc)."""
    import numba

    numba.set_num_threads(1)  # one worker process = one core; parallelism is across tasks
    layout = Layout(out)
    part: Path | str = f"margins/bag={plan.bag_id}/part-{k:05d}.parquet"  # checked in the try
    result = RangeResult(k)
    hists: list[np.ndarray] = []

    def observe(res) -> None:
        hists.append(lambda_histogram(res.lambda_min))

    extra = {"bag_id": plan.bag_id, "part": k, "bag": plan.url}
    bag = None
    try:
        part = layout.part(plan.bag_id, k)  # (again: a link planted since is not followed)
        make_dir(layout.out, part.parent.relative_to(layout.out))
        with local_bag(plan.url) as bag:
            if plan.ranges is None:
                src = BagSource(bag, options.model_factory, options.urdf_given,
                                options.joint_states_topic)
                run = stream(src, part, keep_series=False, config=extra, observe=observe)
            else:
                a, b = plan.ranges[k]
                state = state_before(bag, options.model_factory, options.urdf_given,
                                     plan.urdf_text, options.joint_states_topic,
                                     plan.boundaries, a) if a > 0 else None
                src = BagSource(bag, options.model_factory, options.urdf_given,
                                options.joint_states_topic, urdf_text=plan.urdf_text,
                                chunk_range=(a, b), start_state=state)
                src.urdf_source = plan.urdf_source
                run = stream(src, part, keep_series=False, clock=plan.clock, t0=plan.t0,
                             check=False, config=extra, observe=observe)
        run.facts.bag = plan.url
        result.run = run
        result.part = part.name if run.stats is not None and run.stats.ticks else None
        result.hist = merge_histograms(hists)
    except SingularityMonitorError as exc:
        if plan.ranges is not None:
            result.damaged = _message(exc, bag, plan.url)
        else:
            result.error = _message(exc, bag, plan.url)
    except OSError as exc:
        result.error = f"cannot write {part}: {exc.strerror or exc}"
    return result


def finish_bag(plan: Plan, out: str, options: FleetOptions, *results: RangeResult) -> dict:
    """Task: merge a bag's ranges, write its summary.json and manifest; its summary row (and
    tick histogram) for the fleet summary."""
    layout = Layout(out)
    range_results = list(results)
    try:
        if plan.ranges is not None and any(r.damaged for r in range_results):
            plan = replace(plan, ranges=None)
            range_results = [run_range(plan, 0, out, options)]
        error = next((r.error for r in range_results if r.error), None)
        if error is not None:
            raise ReplayError(error)
        # every range without an error has its pass
        run = merge_passes(plan, [r.run for r in range_results if r.run is not None])
        run.facts.check_ticks(run.model, run.stats.ticks)
        parts = [r.part for r in range_results if r.part]
        summary = bag_summary(run)
        summary["uncertainty"] = stated_uncertainty(run.model)  # as replay's summary.json
        summary["files"] = [f"{layout.part_dir(plan.bag_id).relative_to(layout.out)}/{p}"
                            for p in parts]
        summary["fleet"] = {"bag_id": plan.bag_id, "ranges": len(range_results),
                            "fingerprint": plan.fingerprint}
        part_dir = layout.part_dir(plan.bag_id)  # checked: not a link planted in --out
        for name in os.listdir(part_dir) if os.path.isdir(part_dir) else []:
            if name not in parts:  # a stale entry of the real directory: removed, not followed
                remove_tree(part_dir / name)
        make_dir(layout.out, layout.bag_dir(plan.bag_id).relative_to(layout.out))
        write_json(layout.summary(plan.bag_id), summary)
        row = summary_row(summary, plan.bag_id)
        hist = merge_histograms([r.hist for r in range_results])
        layout.write_manifest(plan.bag_id, {
            "bag": plan.url, "fingerprint": plan.fingerprint, "config": plan.config,
            "parts": [file_entry(layout.part(plan.bag_id, int(p[5:10]))) for p in parts],
            "summary": file_entry(layout.summary(plan.bag_id)), "row": row,
            "lambda_histogram": hist.tolist() if hist is not None else None})
        return {"row": row, "hist": hist, "status": "computed"}
    except SingularityMonitorError as exc:
        try:
            forget(layout, plan.bag_id)
        except SingularityMonitorError:
            pass  # a link planted in --out: left alone, the row says why
        return {"row": error_row(plan.url, plan.bag_id, one_line(exc)), "hist": None,
                "status": "failed"}
    except OSError as exc:
        forget(layout, plan.bag_id)
        return {"row": error_row(plan.url, plan.bag_id, f"cannot write the outputs: "
                                 f"{exc.strerror or exc}"), "hist": None, "status": "failed"}


def forget(layout: Layout, bid: str) -> None:
    """Remove whatever a bag's earlier runs left (its output no longer stands): the manifest
    first, so an interruption part-way leaves nothing that reads as current. Every path is
    checked first (:class:`~.resume.Layout`): a link planted in ``--out`` is refused
    (OutputRefused), never followed, so nothing outside ``--out`` is deleted."""
    paths = [layout.manifest(bid), layout.part_dir(bid), layout.bag_dir(bid)]
    for path in paths:
        try:
            remove_tree(path)
        except OSError as exc:
            raise ReplayError(f"cannot remove the earlier output {path}: "
                              f"{exc.strerror or exc}") from None
