"""Compiled helpers for :class:`~singularity_monitor.data.bag.BagReader` (imported on first read, so
bag writers do not pay for numba): the records of a decompressed MCAP chunk found in one call
instead of one Python object per message."""
from __future__ import annotations

import numpy as np

from singularity_monitor.data.typed_jit import njit

MESSAGE, SCHEMA, CHANNEL = 0x05, 0x03, 0x04


@njit(cache=True, nogil=True)
def scan_records(buf: np.ndarray, opcode: np.ndarray, start: np.ndarray, length: np.ndarray,
                 channel: np.ndarray, log_time: np.ndarray) -> int:
    """Records of a chunk's uncompressed data ``buf`` (uint8): per record opcode, body start and
    length, and for messages (opcode 5) channel id and log time (data = body[22:]). Returns the
    number of records, or -1 when a record is cut off or a message body is shorter than its
    fixed fields (the caller then takes the general path, which reports the damage)."""
    n = buf.shape[0]
    p = 0
    k = 0
    while p < n:
        if p + 9 > n or k >= opcode.shape[0]:
            return -1
        op = buf[p]
        ln = np.int64(0)
        for i in range(8):
            ln |= np.int64(buf[p + 1 + i]) << (8 * i)
        body = p + 9
        if ln < 0 or ln > n - body:
            return -1
        opcode[k] = op
        start[k] = body
        length[k] = ln
        if op == MESSAGE:
            if ln < 22:
                return -1
            channel[k] = np.int64(buf[body]) | (np.int64(buf[body + 1]) << 8)
            t = np.uint64(0)
            for i in range(8):
                t |= np.uint64(buf[body + 6 + i]) << np.uint64(8 * i)
            log_time[k] = np.int64(t)
        k += 1
        p = body + int(ln)
    return k


@njit(cache=True, nogil=True)
def gather(buf: np.ndarray, offset: np.ndarray, length: np.ndarray, out: np.ndarray
           ) -> np.ndarray:
    """Copies the byte ranges ``buf[offset[i]:offset[i] + length[i]]`` back to back into
    ``out``; returns their new offsets."""
    new = np.empty(offset.shape[0], dtype=np.int64)
    q = 0
    for i in range(offset.shape[0]):
        new[i] = q
        o = offset[i]
        for k in range(length[i]):
            out[q + k] = buf[o + k]
        q += length[i]
    return new
