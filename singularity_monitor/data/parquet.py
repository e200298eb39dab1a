"""Streaming Parquet for large numeric tables (replay's margins.parquet, the fleet's dataset).

:class:`ParquetWriter` writes one row group per block of rows (int64 columns, then float64
columns, as the caller declares them with :class:`ColumnSpec`), zstd-compressed, with each
column's unit and description in its field metadata and the table's units and the run's
configuration as JSON in the schema metadata (:data:`UNITS_KEY`, :data:`CONFIG_KEY`). The file
is written to ``<name>.part`` and renamed into place by :meth:`ParquetWriter.close`, so a full
disk or an interruption never leaves a partial file under the final name.

Encodings: int64 columns (nanosecond times, evenly spaced) are delta-encoded; float64 columns
use BYTE_STREAM_SPLIT, which lets zstd squeeze the slowly changing sign/exponent bytes of a
smooth signal (the low mantissa bytes of float64 margins are noise and stay ~6 bytes a value:
docs/scale.md). Conversion and compression run on a background thread (pyarrow releases the
GIL) while the caller decodes and computes the next block.
"""
from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from singularity_monitor.data.background import BackgroundWriter

if TYPE_CHECKING:  # pyarrow loads when a table is written
    import pyarrow as pa

__all__ = ["CONFIG_KEY", "ColumnSpec", "ParquetWriter", "UNITS_KEY"]

UNITS_KEY = b"singularity_monitor.units"
CONFIG_KEY = b"singularity_monitor.config"
COMPRESSION = "zstd"
COMPRESSION_LEVEL = 1  # higher levels gain < 1 % on margins and cost 2x the time


@dataclass(frozen=True)
class ColumnSpec:
    """One column: name, unit, description and type (``"int64"`` or ``"float64"``)."""

    name: str
    unit: str
    description: str
    dtype: str = "float64"


def _schema(columns: Sequence[ColumnSpec], metadata: dict[str, Any]) -> pa.Schema:
    import pyarrow as pa

    fields = [pa.field(c.name, pa.int64() if c.dtype == "int64" else pa.float64(),
                       nullable=False,
                       metadata={b"unit": c.unit.encode(), b"description": c.description.encode()})
              for c in columns]
    meta = {UNITS_KEY: json.dumps({c.name: c.unit for c in columns}).encode(),
            CONFIG_KEY: json.dumps(metadata, sort_keys=True, allow_nan=False).encode()}
    return pa.schema(fields, metadata=meta)


class ParquetWriter:
    """Writes blocks of rows (``write(ints, floats)``: (T, n_int) int64 and (T, n_float)
    float64, columns in the declared order) to ``path`` as one row group per block.
    ``close()`` finishes the file and renames it into place; ``abandon()`` removes it. Write
    errors surface as OSError from ``write`` or ``close``."""

    def __init__(self, path: str | os.PathLike[str], columns: Sequence[ColumnSpec],
                 metadata: dict[str, Any]) -> None:
        import pyarrow.parquet as pq

        self.path = Path(path)
        self.tmp = self.path.with_name(self.path.name + ".part")
        ints = [c for c in columns if c.dtype == "int64"]
        if [c.dtype for c in columns] != ["int64"] * len(ints) + ["float64"] * (
                len(columns) - len(ints)):
            raise ValueError("int64 columns must come first")
        self.n_int = len(ints)
        self.schema = _schema(columns, metadata)
        encoding = {c.name: "DELTA_BINARY_PACKED" if c.dtype == "int64" else "BYTE_STREAM_SPLIT"
                    for c in columns}
        try:
            self._writer = pq.ParquetWriter(
                str(self.tmp), self.schema, compression=COMPRESSION,
                compression_level=COMPRESSION_LEVEL, use_dictionary=False,
                column_encoding=encoding, write_statistics=True)
        except Exception as exc:  # noqa: BLE001 - pyarrow's I/O errors are not all OSError
            raise _os_error(exc) from None
        self.rows = 0
        self._bg = BackgroundWriter(self._write_block, "parquet_writer")

    def _write_block(self, cols: list[np.ndarray]) -> None:
        import pyarrow as pa

        arrays = [pa.array(c) for c in cols]
        self._writer.write_batch(pa.RecordBatch.from_arrays(arrays, schema=self.schema))

    def write(self, ints: np.ndarray, floats: np.ndarray) -> None:
        """A block given as an int64 (T, n_int) and a float64 (T, n_float) matrix."""
        ints = np.asarray(ints, dtype=np.int64).reshape(len(floats), self.n_int)
        by_column = np.ascontiguousarray(np.asarray(floats, dtype=np.float64).T)
        self.write_columns(list(ints.T), list(by_column))

    def write_columns(self, ints: Sequence[np.ndarray], floats: Sequence[np.ndarray]) -> None:
        """A block given column by column (1-D arrays of one length, in declared order)."""
        if self._bg.error is not None:
            raise _os_error(self._bg.error)
        cols = [np.ascontiguousarray(c, dtype=np.int64) for c in ints] + \
            [np.ascontiguousarray(c, dtype=np.float64) for c in floats]
        if len(cols) != len(self.schema) or len(ints) != self.n_int:
            raise ValueError(f"expected {len(self.schema)} columns ({self.n_int} int64), got "
                             f"{len(cols)} ({len(ints)} int64)")
        self.rows += len(cols[0])
        self._bg.put(cols)

    def _finish(self) -> None:
        self._bg.finish()
        try:
            self._writer.close()
        except Exception as exc:  # noqa: BLE001
            if self._bg.error is None:
                self._bg.error = exc

    def close(self) -> None:
        """Finish the file and rename it into place (OSError on a write error)."""
        self._finish()
        if self._bg.error is not None:
            self.tmp.unlink(missing_ok=True)
            raise _os_error(self._bg.error)
        self.tmp.replace(self.path)

    def abandon(self) -> None:
        """Stop and remove the partial file (never raises)."""
        try:
            if self._bg.running:
                self._finish()
        finally:
            self.tmp.unlink(missing_ok=True)


def _os_error(exc: BaseException) -> OSError:
    if isinstance(exc, OSError):
        return exc
    return OSError(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
