"""The fleet summary: one row per bag, from that bag's summary.json, written as
``fleet_summary.parquet`` and ``fleet_summary.csv``.

Every number comes from the bag's summary
(:meth:`~singularity_monitor.offline.summary.RunStats.sections`: the smallest lambda_min and
when, ticks in the singular region, the bottleneck joint and virtual joint by the schema's
primary summary field, the uncertainty box's outcome counts and smallest certified scale);
the margin columns are named after that field
(``bottleneck_joint_margin``...). ``error`` is empty, or why the bag could not be read
(its other columns are then empty).
"""
from __future__ import annotations

import csv
import io
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from singularity_monitor.core.schema import FIELDS, Scope
from singularity_monitor.data.outdir import open_new
from singularity_monitor.errors import ReplayError

__all__ = ["columns", "error_row", "primary_field", "ranked", "summary_row", "write_summary"]

#: the bottleneck groups: (row prefix, summary.json key)
GROUPS = (("bottleneck_joint", "bottleneck_joint"),
          ("bottleneck_geometry", "bottleneck_virtual_joint"))


def primary_field() -> str:
    """The schema's primary summary field (the one bottlenecks are sought on)."""
    return next(f.name for f in FIELDS if f.summary and f.scope is Scope.ELEMENT)


def columns() -> list[tuple[str, str, str]]:
    """(name, type, description) of every column of the fleet summary, in order."""
    p = primary_field()
    cols = [("bag", "string", "the bag as given (path or URL)"),
            ("bag_id", "string", "the bag's output name: margins/bag=<bag_id>/, bags/<bag_id>/"),
            ("robot", "string", "robot name in the URDF"),
            ("base_link", "string", "chain base link"), ("tip_link", "string", "chain tip link"),
            ("ticks", "int64", "joint_states ticks evaluated"),
            ("duration_s", "float64", "time from the first to the last tick (s)"),
            ("lambda_min", "float64", "smallest lambda_min over every tick"),
            ("lambda_min_t", "float64", "when (s from the first tick)"),
            ("lambda_min_stamp_ns", "int64", "when (stamp of that tick, ns)"),
            ("lambda_0", "float64", "singular-region threshold"),
            ("singular_ticks", "int64", "ticks inside the singular region (lambda_min < lambda_0)"),
            ("singular_fraction", "float64", "fraction of the ticks inside the singular region "
             "(of the time, at a steady joint_states rate)")]
    for prefix, _key in GROUPS:
        what = "joint" if prefix == "bottleneck_joint" else "virtual joint (geometry error)"
        cols += [(prefix, "string", f"bottleneck {what}: smallest {p} outside the region"),
                 (f"{prefix}_{p}", "float64", f"its {p}"),
                 (f"{prefix}_unit", "string", f"unit of its {p}"),
                 (f"{prefix}_t", "float64", "when (s from the first tick)")]
    cols += [("box_certified_ticks", "int64", "ticks whose uncertainty box (the stated "
              "uncertainties, all at once) is certified outside the region (scale >= 1)"),
             ("box_not_certified_ticks", "int64", "ticks whose box is not certified"),
             ("box_unsafe_ticks", "int64", "ticks inside the region (every box is unsafe)"),
             ("min_certified_scale", "float64", "smallest certified box scale; empty: "
              "unbounded (no uncertainty stated) or no certificate at some tick"),
             ("min_certified_scale_t", "float64", "when (s from the first tick)")]
    cols += [("gaps", "int64", "gaps in the ticks' header.stamp order (a step over "
              "GAP_FACTOR typical periods, data/loss.py)"),
             ("largest_dt_s", "float64", "largest step between consecutive tick stamps (s)"),
             ("recorder_lost", "int64", "messages record counted lost before the bag "
              "(its loss.json); empty: not known")]
    cols += [("truncated", "bool", "the bag ended early; replayed up to its last complete chunk"),
             ("chunks_damaged", "int64", "chunks that could not be read and were skipped "
              "(summary.json's read.damaged says where and what they held)"),
             ("error", "string", "empty, or why the bag could not be read")]
    return cols


def summary_row(summary: dict, bag_id: str) -> dict[str, Any]:
    """The fleet-summary row of one bag's summary.json."""
    p = primary_field()
    lam = summary["lambda_min"]
    ticks = summary["ticks"]
    row = {"bag": summary["bag"], "bag_id": bag_id, "robot": summary["robot"],
           "base_link": summary["base_link"], "tip_link": summary["tip_link"], "ticks": ticks,
           "duration_s": summary["duration_s"], "lambda_min": lam["min"],
           "lambda_min_t": lam["t"], "lambda_min_stamp_ns": lam["stamp_ns"],
           "lambda_0": summary["lambda_0"], "singular_ticks": lam["singular_ticks"],
           "singular_fraction": lam["singular_ticks"] / ticks if ticks else None}
    for prefix, key in GROUPS:
        b = summary.get(key) or {}
        row.update({prefix: b.get("name"), f"{prefix}_{p}": b.get(p),
                    f"{prefix}_unit": b.get("unit"), f"{prefix}_t": b.get("t")})
    box = summary.get("box") or {}
    counts = box.get("outcome_counts") or {}
    row.update({"box_certified_ticks": counts.get("certified"),
                "box_not_certified_ticks": counts.get("not_certified"),
                "box_unsafe_ticks": counts.get("unsafe"),
                "min_certified_scale": box.get("min_certified_scale"),
                "min_certified_scale_t": box.get("min_at_t")})
    gaps = summary.get("gaps") or {}
    row.update({"gaps": gaps.get("gaps"), "largest_dt_s": gaps.get("largest_dt_s"),
                "recorder_lost": gaps.get("recorder_lost")})
    read = summary["read"]
    row.update({"truncated": bool(read["truncated"]),
                "chunks_damaged": int(read.get("chunks_damaged", 0)), "error": ""})
    return row


def error_row(url: str, bag_id: str, error: str) -> dict[str, Any]:
    row: dict[str, Any] = {name: None for name, _t, _d in columns()}
    row.update({"bag": url, "bag_id": bag_id, "error": error})
    return row


def _csv_value(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("inf" if v > 0 else "-inf" if v < 0 else "nan")
    return str(v)


def write_summary(out: Path, rows: Sequence[dict[str, Any]]) -> list[str]:
    """fleet_summary.parquet (typed, column descriptions in the field metadata) and
    fleet_summary.csv, each written whole or not at all; the file names."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    cols = columns()
    types = {"string": pa.string(), "int64": pa.int64(), "float64": pa.float64(),
             "bool": pa.bool_()}
    schema = pa.schema([pa.field(n, types[t], metadata={b"description": d.encode()})
                        for n, t, d in cols])
    table = pa.Table.from_pylist([{n: r.get(n) for n, _t, _d in cols} for r in rows],
                                 schema=schema)
    text = io.StringIO()
    w = csv.writer(text, lineterminator="\n")
    w.writerow([n for n, _t, _d in cols])
    for r in rows:
        w.writerow([_csv_value(r.get(n)) for n, _t, _d in cols])
    files = []
    for name, write in (("fleet_summary.parquet",
                         lambda p: pq.write_table(table, str(p), compression="zstd")),
                        ("fleet_summary.csv", lambda p: p.write_text(text.getvalue()))):
        path = out / name
        tmp = path.with_name(name + ".part")
        try:
            os.close(open_new(tmp))  # a fresh file of ours: a planted link is not written through
            write(tmp)
            tmp.replace(path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise ReplayError(f"cannot write {path}: {exc.strerror or exc}") from None
        files.append(name)
    return files


def ranked(rows: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """The bags that were read, worst first: smallest bottleneck-joint margin (unbounded or
    none last), then smallest lambda_min."""
    p = primary_field()

    def key(r: dict) -> tuple:
        m = r.get(f"bottleneck_joint_{p}")
        lam = r.get("lambda_min")
        return (math.inf if m is None else m, math.inf if lam is None else lam)

    return sorted([r for r in rows if not r.get("error")], key=key)
