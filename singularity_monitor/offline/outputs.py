"""Output directories and files of the offline commands: written whole or not at all.

Every file is written to ``<name>.part`` first and renamed into place, so a full disk or an
interruption never leaves a partial file under the final name; failures raise ReplayError
with one line.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from singularity_monitor.errors import ReplayError

__all__ = ["TableSink", "prepare_out", "write_json"]


def prepare_out(out_dir: Path) -> None:
    """Create ``out_dir`` and check it can be written (ReplayError with one line)."""
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        probe = out_dir / ".write_test"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ReplayError(f"cannot write to output directory {out_dir}: "
                          f"{exc.strerror or exc}") from None


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as JSON atomically (``.part`` then rename)."""
    try:
        tmp = path.with_suffix(".json.part")
        tmp.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
        tmp.replace(path)
    except OSError as exc:
        raise ReplayError(f"cannot write {path}: {exc.strerror or exc}") from None


class TableSink:
    """The per-tick table of one run, written whole or not at all: ``margins.csv``
    (:mod:`~singularity_monitor.data.fastcsv`, byte for byte what replay always wrote) or a
    Parquet file (:mod:`~singularity_monitor.data.parquet`, typed columns with their units and
    the run's ``config`` in the schema metadata). ``write_ticks`` per block of ticks, then
    ``close()`` (renames ``.part`` into place) or ``abandon()``; write errors raise
    ReplayError with one line."""

    def __init__(self, path: Path, model, config: dict):
        from singularity_monitor.offline import table

        self.path = Path(path)
        self.rows = 0
        try:
            if self.path.suffix == ".csv":
                from singularity_monitor.data.fastcsv import CsvWriter

                self.tmp = self.path.with_name(self.path.name + ".part")
                self._fh = open(self.tmp, "wb")
                self._writer = CsvWriter(self._fh, table.header(model))  # quoted there
            else:
                from singularity_monitor.data.parquet import ParquetWriter

                self._fh = None
                self._writer = ParquetWriter(self.path, table.column_specs(model), config)
                self.tmp = self._writer.tmp
        except OSError as exc:
            raise ReplayError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        except BaseException:  # a stop while the file was being opened: nobody can abandon it
            tmp = getattr(self, "tmp", None) or self.path.with_name(self.path.name + ".part")
            if getattr(self, "_fh", None) is not None:
                self._fh.close()
            tmp.unlink(missing_ok=True)
            raise

    def write_ticks(self, stamp_ns, log_ns, t, res) -> None:
        """One block of ticks: their times, ``t`` and their margins (BatchMargins)."""
        from singularity_monitor.offline import table

        try:
            if self._fh is None:
                self._writer.write_columns([stamp_ns, log_ns], table.float_columns(t, res))
            else:
                self._writer.write(np.column_stack([stamp_ns, log_ns]),
                                   table.float_block(t, res))
        except OSError as exc:
            self.abandon()
            raise ReplayError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        self.rows += len(t)

    def close(self) -> None:
        try:
            self._writer.close()
            if self._fh is not None:
                self._fh.close()
                self.tmp.replace(self.path)
        except OSError as exc:
            self.abandon()
            raise ReplayError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        except BaseException:  # a stop while the last blocks are written: no partial file
            self.abandon()
            raise

    def abandon(self) -> None:
        """Remove the partial file (never raises)."""
        try:
            if self._fh is None:
                self._writer.abandon()
            else:
                try:
                    self._writer.close()
                except OSError:
                    pass
                self._fh.close()
        finally:
            self.tmp.unlink(missing_ok=True)
