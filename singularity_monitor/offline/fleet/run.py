"""A fleet run on a Dask cluster: plan every bag, replay what is not current, summarise.

The caller brings a ``distributed.Client`` (an embedded LocalCluster or an existing
scheduler: :mod:`singularity_monitor.commands.fleet`). Dask does all the scheduling: one
:func:`~.tasks.plan_bag` task per bag, then per bag to compute one
:func:`~.tasks.run_range` task per chunk range (one for a bag read whole) and a
:func:`~.tasks.finish_bag` task that depends on them. Dask retries a task whose worker died
and places work where it fits; a bag whose tasks fail anyway (a worker killed every time)
gets its error in its row. The client only gathers the small summary rows and writes
``fleet_summary.parquet``, ``fleet_summary.csv`` and ``fleet_report.html``.

``out`` must be visible at the same path to the client and every worker (one machine, or a
shared filesystem): the workers write each bag's part files, summary and manifest there. The
client holds an exclusive lock on ``out/.lock`` for the whole run
(:class:`~singularity_monitor.data.outdir.OutputLock`): two runs into one ``out`` would delete
each other's outputs, so the second is refused.
"""
from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from singularity_monitor.data.outdir import OutputLock, open_new
from singularity_monitor.errors import one_line
from singularity_monitor.offline.fleet.bags import bag_id, find_bags
from singularity_monitor.offline.fleet.merge import LAMBDA_BINS, merge_histograms
from singularity_monitor.offline.fleet.report import write_report
from singularity_monitor.offline.fleet.resume import Layout
from singularity_monitor.offline.fleet.summary import error_row, write_summary
from singularity_monitor.offline.fleet.tasks import (
    FleetOptions,
    finish_bag,
    plan_bag,
    run_range,
)
from singularity_monitor.offline.outputs import prepare_out

if TYPE_CHECKING:  # dask loads only when a fleet runs
    from distributed import Future

__all__ = ["FleetResult", "run_fleet"]


@dataclass
class FleetResult:
    """Rows in the order the bags were given; ``status`` per bag: computed, skipped (output
    already current) or failed; the files written under ``out``."""

    out: Path
    rows: list
    status: dict = field(default_factory=dict)
    files: list = field(default_factory=list)
    histogram: np.ndarray | None = None

    def count(self, status: str) -> int:
        return sum(1 for s in self.status.values() if s == status)


def _progress(futures, enabled: bool) -> None:
    """Dask's own progress bar (on stderr) until ``futures`` are done; else just wait."""
    from distributed import progress, wait

    if not futures:
        return
    if enabled:
        with contextlib.redirect_stdout(sys.stderr):
            progress(futures)
        sys.stderr.write("\n")
    wait(futures)


def run_fleet(patterns: Sequence[str], out, options: FleetOptions, client,
              progress: bool = False, found: bool = False) -> FleetResult:
    """Replay every bag of ``patterns`` into ``out`` on ``client``'s cluster (module doc).
    ``found``: ``patterns`` are already :func:`~.bags.find_bags`' bags (not globbed again)."""
    bags = list(patterns) if found else find_bags(patterns)
    layout = Layout(out)
    prepare_out(layout.out)  # (marks it as ours)
    with OutputLock(layout.out):  # a second run into the same --out: refused, one line
        return _run_locked(bags, layout, options, client, progress)


def _run_locked(bags: list[str], layout: Layout, options: FleetOptions, client,
                progress: bool) -> FleetResult:
    """:func:`run_fleet` once ``--out`` is locked."""
    dest = str(layout.out.resolve())
    plans = client.map(plan_bag, bags, out=dest, options=options, pure=False)
    _progress(plans, progress)
    rows: dict[str, dict] = {}
    hists: dict[str, object] = {}
    status: dict[str, str] = {}
    finishing: dict[str, Future] = {}  # the bag's finish_bag task
    tasks: list = []
    for url, fut in zip(bags, plans):
        try:
            plan = fut.result()
        except Exception as exc:  # noqa: BLE001 - a worker lost, a bug: that bag's row
            rows[url], status[url] = error_row(url, bag_id(url), one_line(exc)), "failed"
            continue
        if plan.error is not None:  # (an earlier output stays only when the bag could not
            # be fingerprinted: the error may pass; plan_bag removed any other)
            rows[url], status[url] = error_row(url, plan.bag_id, plan.error), "failed"
        elif plan.manifest is not None:
            rows[url], status[url] = plan.manifest["row"], "skipped"
            h = plan.manifest.get("lambda_histogram")
            hists[url] = np.array(h, dtype=np.int64) if h is not None else None
        else:
            n = len(plan.ranges) if plan.ranges is not None else 1
            ranges = [client.submit(run_range, plan, k, dest, options, pure=False)
                      for k in range(n)]
            finishing[url] = client.submit(finish_bag, plan, dest, options, *ranges, pure=False)
            tasks += ranges + [finishing[url]]
    del plans
    _progress(tasks, progress)
    for url, fut in finishing.items():
        try:
            res = fut.result()
        except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: that bag's row
            res = {"row": error_row(url, bag_id(url), one_line(exc)), "hist": None,
                   "status": "failed"}
        rows[url], hists[url], status[url] = res["row"], res["hist"], res["status"]
    ordered = [rows[u] for u in bags]
    result = FleetResult(layout.out, ordered, status)
    result.histogram = merge_histograms(hists.values())
    result.files = write_summary(layout.out, ordered)
    counts = {s: result.count(s) for s in ("computed", "skipped", "failed")}
    # the report's .part as a fresh file of ours (O_EXCL|O_NOFOLLOW): a link planted at that
    # name is removed, never written through, when the report module opens it
    os.close(open_new(layout.out / "fleet_report.html.part"))
    result.files.append(write_report(layout.out, ordered, result.histogram, counts,
                                     LAMBDA_BINS))
    return result
