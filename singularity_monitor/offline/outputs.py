"""Output directories and files of the offline commands: written whole or not at all.

Every file is written to ``<name>.part`` first (created ``O_EXCL|O_NOFOLLOW``:
:func:`~singularity_monitor.data.outdir.open_new`, so a planted link is never written
through) and renamed into place, so a full disk or an interruption never leaves a partial file
under the final name; failures raise ReplayError with one line. Where outputs may go and what
may be deleted: :mod:`singularity_monitor.data.outdir`.
"""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import TYPE_CHECKING, BinaryIO, Protocol

import numpy as np

from singularity_monitor.data.outdir import make_dir, open_new, write_bytes, write_marker
from singularity_monitor.errors import ReplayError

if TYPE_CHECKING:
    from singularity_monitor.data.parquet import ParquetWriter


class TableWriter(Protocol):
    """The role the per-tick table writers share (:class:`~singularity_monitor.data.fastcsv.
    CsvWriter`, :class:`~singularity_monitor.data.parquet.ParquetWriter`): blocks of rows in a
    background thread, ``close()`` waits and re-raises a write error."""

    def write(self, ints: np.ndarray, floats: np.ndarray) -> None: ...

    def close(self) -> None: ...

__all__ = ["TableSink", "prepare_out", "write_json"]


def prepare_out(out_dir: Path) -> None:
    """Create ``out_dir``, check it can be written and mark it as ours (ReplayError with one
    line)."""
    make_dir(out_dir)
    write_marker(out_dir)


def write_json(path: Path, data: dict) -> None:
    """Write ``data`` as JSON atomically (``.part`` created ``O_EXCL|O_NOFOLLOW``, then
    rename)."""
    try:
        write_bytes(path, (json.dumps(data, indent=2, allow_nan=False) + "\n").encode())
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
        self.tmp: Path
        self._fh: BinaryIO | None = None  # the CSV's file (pyarrow opens the Parquet's)
        self._parquet: ParquetWriter | None = None  # also writes columns, and abandons itself
        self._writer: TableWriter
        try:
            if self.path.suffix == ".csv":
                from singularity_monitor.data.fastcsv import CsvWriter

                self.tmp = self.path.with_name(self.path.name + ".part")
                self._fh = os.fdopen(open_new(self.tmp), "wb")
                self._writer = CsvWriter(self._fh, table.header(model))  # quoted there
            else:
                from singularity_monitor.data.parquet import ParquetWriter

                # a fresh regular file of ours at the .part name before pyarrow opens it
                os.close(open_new(self.path.with_name(self.path.name + ".part")))
                self._writer = self._parquet = ParquetWriter(self.path,
                                                             table.column_specs(model), config)
                self.tmp = self._parquet.tmp
        except OSError as exc:
            raise ReplayError(f"cannot write {self.path}: {exc.strerror or exc}") from None
        except BaseException:  # a stop while the file was being opened: nobody can abandon it
            tmp = getattr(self, "tmp", None) or self.path.with_name(self.path.name + ".part")
            if self._fh is not None:
                self._fh.close()
            tmp.unlink(missing_ok=True)
            raise

    def write_ticks(self, stamp_ns, log_ns, t, res) -> None:
        """One block of ticks: their times, ``t`` and their margins (BatchMargins)."""
        from singularity_monitor.offline import table

        try:
            if self._parquet is not None:
                self._parquet.write_columns([stamp_ns, log_ns], table.float_columns(t, res))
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
            if self._parquet is not None:
                self._parquet.abandon()
            else:
                try:
                    self._writer.close()
                except OSError:
                    pass
                if self._fh is not None:
                    self._fh.close()
        finally:
            self.tmp.unlink(missing_ok=True)
