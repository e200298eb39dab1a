"""Fast CSV text for large numeric tables (the replay's margins.csv).

:func:`format_rows` turns an int64 block and a float64 block (same number of rows) into the bytes
of CSV lines, compiled with numba (~35 ns per float); :func:`write_rows` writes them to a file in
~4 MB pieces formatted into one reused buffer (no copies).
Floats are written with 10 significant digits, the shortest of positional or scientific form like
``%.10g`` (trailing zeros dropped), ``inf``/``-inf``/``nan`` for non-finite values; Python's
``float()`` reads every value back within 5e-10 relative.

The kernel releases the GIL: :class:`CsvWriter` formats and writes in a background thread
while the caller goes on decoding and computing. The header holds joint names, which may hold
``,``, ``"`` or a newline: it is quoted per RFC 4180 (:func:`header_line`; Python's ``csv``
module reads it back); the numeric rows never need quoting.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import BinaryIO

import numpy as np

from singularity_monitor.data.background import BackgroundWriter
from singularity_monitor.data.typed_jit import njit

__all__ = ["CsvWriter", "format_rows", "header_line", "write_rows", "SIGNIFICANT_DIGITS"]

SIGNIFICANT_DIGITS = 10
_INT_WIDTH = 21   # '-' + 19 digits + ','
_FLOAT_WIDTH = 18  # '-' + '1.' + 9 digits + 'e-308' + ','
_BLOCK_BYTES = 4 << 20
_PAIRS = np.frombuffer("".join(f"{k:02d}" for k in range(100)).encode(), dtype=np.uint8).copy()
_POW10 = np.array([float(f"1e{k}") for k in range(-330, 309)])  # correctly rounded


@njit(cache=True, nogil=True)
def _decompose(x: float) -> tuple[np.int64, int]:
    """|x| (finite, > 0) -> (10-digit integer r, decimal exponent e): |x| ~ r * 10**(e - 9).
    Scalars only (no arrays cross the call: no reference counting in the inner loop)."""
    shift = 0
    if x < 1e-290:  # subnormal range: scale up so the exponent table stays exact
        x *= 1e100
        shift = -100
    e = int(math.floor((math.frexp(x)[1] - 1) * 0.30102999566398120))
    r, e = _round10(x, e)
    return r, e + shift


@njit(cache=True, nogil=True, inline="always")
def _round10(x: float, e: int) -> tuple[np.int64, int]:
    """x > 0 and its decimal exponent, exact or one too low -> (10-digit r, exponent e)."""
    if x >= _POW10[e + 331]:
        e += 1
    m = x / _POW10[e + 330]
    if e >= 308:  # rounding up could overflow the largest double: truncate instead
        m -= 5e-10
    r = np.int64(m * 1e9 + 0.5)
    if r >= 10_000_000_000:
        r = (r + 5) // 10
        e += 1
    elif r < 1_000_000_000:
        r = np.int64(m * 1e10 + 0.5)
        e -= 1
        if r >= 10_000_000_000:  # pragma: no cover - rounding edge
            r = (r + 5) // 10
            e += 1
    return r, e


# floor(log10(2**k)) for every biased binary exponent k of a normal double, computed exactly as
# _decompose does (frexp exponent - 1 == biased exponent - 1023).
_E10 = np.array([int(math.floor((k - 1023) * 0.30102999566398120)) for k in range(2048)],
                dtype=np.int64)


@njit(cache=True, nogil=True, inline="always")
def _put_uint(out: np.ndarray, p: int, v: np.uint64) -> int:
    """Decimal digits of v (uint64) at out[p:], returns the new p."""
    n = 1
    t = v
    ten = np.uint64(10)
    while t >= ten:
        t //= ten
        n += 1
    for i in range(n - 1, -1, -1):
        out[p + i] = 48 + v % ten
        v //= ten
    return p + n


@njit(cache=True, nogil=True)
def _format(ints: np.ndarray, floats: np.ndarray, out: np.ndarray) -> int:
    """CSV text of the rows into ``out`` (large enough for the widest rows); returns its length.
    Floats: same digits as :func:`_decompose` (the 10-digit rounding), the normal-range exponent
    read from the bits instead of frexp/floor; the digits come from 32-bit integer arithmetic."""
    n, a = ints.shape
    b = floats.shape[1]
    bits = floats.view(np.int64)
    dig = np.empty(16, dtype=np.uint8)
    p = 0
    for row in range(n):
        for j in range(a):
            v = ints[row, j]
            if v < 0:
                out[p] = 45
                p += 1
                u = np.uint64(-(v + 1)) + np.uint64(1)
            else:
                u = np.uint64(v)
            p = _put_uint(out, p, u)
            out[p] = 44
            p += 1
        for j in range(b):
            x = floats[row, j]
            bx = bits[row, j]
            ex = (bx >> 52) & 0x7FF
            if ex == 0x7FF:
                if x != x:
                    out[p] = 110
                    out[p + 1] = 97
                    out[p + 2] = 110
                    p += 3
                else:
                    if x < 0:
                        out[p] = 45
                        p += 1
                    out[p] = 105
                    out[p + 1] = 110
                    out[p + 2] = 102
                    p += 3
                out[p] = 44
                p += 1
                continue
            if x == 0.0:
                out[p] = 48
                out[p + 1] = 44
                p += 2
                continue
            if x < 0:
                out[p] = 45
                p += 1
                x = -x
            if ex == 0:
                r, e = _decompose(x)
            else:
                r, e = _round10(x, _E10[ex])
            # 10 digits: r = hi * 100000 + lo, each half in 32-bit arithmetic
            hi = np.uint32(r // 100000)
            lo = np.uint32(r - np.int64(hi) * 100000)
            nd = 10
            if lo == 0:
                nd = 5
                while hi % np.uint32(10) == 0:
                    hi //= np.uint32(10)
                    nd -= 1
                for i in range(nd - 1, -1, -1):
                    dig[i] = 48 + hi % np.uint32(10)
                    hi //= np.uint32(10)
            else:
                while lo % np.uint32(10) == 0:
                    lo //= np.uint32(10)
                    nd -= 1
                for i in range(nd - 1, 4, -1):
                    dig[i] = 48 + lo % np.uint32(10)
                    lo //= np.uint32(10)
                for i in range(4, -1, -1):
                    dig[i] = 48 + hi % np.uint32(10)
                    hi //= np.uint32(10)
            if -5 <= e < 10:
                if e >= 0:
                    for i in range(e + 1):
                        out[p] = dig[i] if i < nd else 48
                        p += 1
                    if nd > e + 1:
                        out[p] = 46
                        p += 1
                        for i in range(e + 1, nd):
                            out[p] = dig[i]
                            p += 1
                else:
                    out[p] = 48
                    out[p + 1] = 46
                    p += 2
                    for _ in range(-e - 1):
                        out[p] = 48
                        p += 1
                    for i in range(nd):
                        out[p] = dig[i]
                        p += 1
            else:
                out[p] = dig[0]
                p += 1
                if nd > 1:
                    out[p] = 46
                    p += 1
                    for i in range(1, nd):
                        out[p] = dig[i]
                        p += 1
                out[p] = 101
                out[p + 1] = 45 if e < 0 else 43
                p += 2
                if e < 0:
                    e = -e
                out[p] = 48 + e // 100
                p += 1 if e >= 100 else 0
                out[p] = 48 + (e // 10) % 10
                out[p + 1] = 48 + e % 10
                p += 2
            out[p] = 44
            p += 1
        out[p - 1] = 10  # the last comma becomes the newline
    return p


def _row_width(ints: np.ndarray, floats: np.ndarray) -> int:
    return ints.shape[1] * _INT_WIDTH + floats.shape[1] * _FLOAT_WIDTH + 1


def _check(ints: np.ndarray, floats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ints = np.ascontiguousarray(ints, dtype=np.int64)
    floats = np.ascontiguousarray(floats, dtype=np.float64)
    if ints.ndim != 2 or floats.ndim != 2 or ints.shape[0] != floats.shape[0]:
        raise ValueError("format_rows: expected 2-D blocks with the same number of rows")
    if ints.shape[0] and ints.shape[1] + floats.shape[1] == 0:
        raise ValueError("format_rows: no columns")
    return ints, floats


def format_rows(ints: np.ndarray, floats: np.ndarray) -> bytes:
    """CSV lines (``\\n``-terminated) of ``ints`` (N, a) followed by ``floats`` (N, b)."""
    ints, floats = _check(ints, floats)
    if ints.shape[0] == 0:
        return b""
    out = np.empty(ints.shape[0] * _row_width(ints, floats), dtype=np.uint8)
    return out[:_format(ints, floats, out)].tobytes()


def write_rows(fh: BinaryIO, ints: np.ndarray, floats: np.ndarray, buf: np.ndarray | None = None
               ) -> np.ndarray:
    """Write the CSV lines of the rows to ``fh`` piece by piece (about 4 MB each, formatted
    into ``buf``, reused: the text stays in cache and nothing is copied); returns the buffer."""
    ints, floats = _check(ints, floats)
    width = _row_width(ints, floats)
    block = max(1, _BLOCK_BYTES // width)
    if buf is None or buf.shape[0] < block * width:
        buf = np.empty(block * width, dtype=np.uint8)
    for k in range(0, ints.shape[0], block):
        length = _format(ints[k:k + block], floats[k:k + block], buf)
        fh.write(buf[:length].data)  # a memoryview of the formatted bytes, no copy
    return buf


def header_line(names: Sequence[str]) -> str:
    """The header line of ``names``, each quoted per RFC 4180 (2.6, 2.7) when it holds a
    ``,``, a ``"``, CR or LF, with the rows' line ending. Written out, not with ``csv.writer``:
    its minimal quoting leaves a bare CR unquoted when the line ending is LF."""
    def field(name: str) -> str:
        if any(c in name for c in ',"\r\n'):
            return '"' + name.replace('"', '""') + '"'
        return name

    return ",".join(field(n) for n in names) + "\n"


class CsvWriter:
    """Writes blocks of rows to a binary file from a background thread (bounded queue of 2
    blocks, so memory stays flat). ``close()`` waits and re-raises a write error (OSError)."""

    def __init__(self, fh: BinaryIO, header: Sequence[str]) -> None:
        if isinstance(header, str):  # a pre-joined header cannot be quoted any more
            raise TypeError("CsvWriter takes the column names, not a joined header")
        self._fh = fh
        self._buf: np.ndarray | None = None
        fh.write(header_line(header).encode())
        self._bg = BackgroundWriter(self._write_block, "csv_writer")

    def _write_block(self, item: tuple[np.ndarray, np.ndarray]) -> None:
        self._buf = write_rows(self._fh, *item, buf=self._buf)

    def write(self, ints: np.ndarray, floats: np.ndarray) -> None:
        if self._bg.error is not None:
            raise self._bg.error
        self._bg.put((ints, floats))

    def close(self) -> None:
        self._bg.finish()
        if self._bg.error is not None:
            raise self._bg.error
