"""sensor_msgs/JointState: the CDR fast decoder (ROS-free).

ROS-free (no rclpy). Shared by the offline replay (:mod:`singularity_monitor.offline.replay`,
batched)
and the live monitor (:class:`singularity_monitor.live.monitor_state.MonitorState`, one message at a
time): both go through :func:`_merge_kernel`, so they accept, reject and tick on exactly the
same messages.

Decoding
--------
:func:`decode_joint_state` reads header.stamp, name and position straight from the serialised
bytes of a *little-endian* CDR (XCDR1, ROS 2 default) ``sensor_msgs/msg/JointState``::

    byte 0..3   encapsulation header (byte 1 == 1: CDR_LE); alignment is relative to byte 4
    int32       header.stamp.sec
    uint32      header.stamp.nanosec
    string      header.frame_id   (uint32 length incl. the NUL, bytes, NUL)
    seq<string> name              (uint32 count, then per name: align 4, uint32 length, bytes)
    seq<f64>    position          (align 4, uint32 count, align 8 when count > 0, float64s)
    velocity / effort are not read.

Names are cached per distinct names-region bytes (:class:`NameCache`): while publishers repeat
their name list, a message costs one ``bytes.startswith`` and a slice. :class:`BatchDecoder`
decodes a range of a bag's message batch in one compiled call (:func:`_decode_kernel`) while
the name lists are known ones, and the rest through :func:`decode`. The reference decoders are
rclpy's ``deserialize_message`` and rosbags' ``deserialize_cdr``: test_joint_states.py and
test_replay.py check this decoder against them.
"""
from __future__ import annotations

import struct
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from singularity_monitor.data.typed_jit import njit
from singularity_monitor.errors import JointStateError

if TYPE_CHECKING:
    from singularity_monitor.data.bag.batch import MessageBatch

__all__ = ["BatchDecoder", "DECODE_ERRORS", "Decoded", "MAX_NAMES", "NameCache", "NoWantedName",
           "TooManyNames", "decode", "decode_joint_state", "parse_names", "read_stamp"]

HEAD = struct.Struct("<iII")  # stamp.sec, stamp.nanosec, frame_id length (at byte 4)
_U32 = struct.Struct("<I")
DECODE_ERRORS = (ValueError, struct.error)  # JointStateError, UnicodeDecodeError: ValueErrors
#: Most joint names a message may carry (a humanoid has ~60): more is refused as malformed.
MAX_NAMES = 1024


class TooManyNames(JointStateError):
    """A well-formed message with more than :data:`MAX_NAMES` names (refused, not misread)."""


class NoWantedName(JointStateError):
    """The message names none of the cache's wanted joints (skipped without being parsed)."""



# --------------------------------------------------------------------------------------------
# Decoding
# --------------------------------------------------------------------------------------------

class NameCache:
    """Distinct name lists seen so far, each with an id (its index in :attr:`names`).

    ``ids``: names-region bytes -> id (the decoder's key; the last hit is tried first);
    ``by_names``: names tuple -> id (for messages that arrive already decoded).
    ``wanted``: when given (the monitor: its chain's joint names), a message whose name list is
    not cached and whose bytes contain none of these names is not parsed at all:
    :func:`decode` raises :class:`NoWantedName` (names outside the chain cost nothing to
    skip; a name rclpy would read as a wanted one always contains its bytes)."""

    def __init__(self, wanted: Sequence[str] = ()) -> None:
        self.wanted_names = tuple(wanted)
        self.wanted = tuple(name.encode("utf-8") for name in wanted)
        self.ids: dict[bytes, int] = {}
        self.names: list[tuple[str, ...]] = []
        self.by_names: dict[tuple[str, ...], int] = {}
        self.last: bytes = b""
        self.last_id = -1

    def __len__(self) -> int:
        return len(self.names)

    def add(self, names: tuple[str, ...]) -> int:
        """The id of ``names`` (a tuple), registering it when new."""
        lid = self.by_names.get(names)
        if lid is None:
            lid = len(self.names)
            self.names.append(names)
            self.by_names[names] = lid
        return lid


def parse_names(data: bytes, p: int) -> tuple[tuple[str, ...], int]:
    """The string sequence at byte ``p`` of ``data`` and the (4-aligned) offset after it.
    ValueError when it runs past the end or is not UTF-8."""
    count = _U32.unpack_from(data, p)[0]
    if count > MAX_NAMES:  # refused before any name is read: a flood costs O(1) per message
        raise TooManyNames(f"{count} joint names, over the limit of {MAX_NAMES}")
    if count > (len(data) - p) // 5:
        raise JointStateError("name count exceeds the message size")
    q = p + 4
    out = []
    for _ in range(count):
        q = (q + 3) & ~3
        length = _U32.unpack_from(data, q)[0]
        if length == 0 or q + 4 + length > len(data):
            raise JointStateError("name string runs past the message end")
        # As rclpy reads a string: up to its first NUL (the terminator, or an embedded one),
        # invalid UTF-8 replaced; so both read the same names, and a damaged length or
        # terminator never turns a foreign name into a chain joint's or the other way round.
        text = data[q + 4:q + 4 + length]
        nul = text.find(0)
        out.append((text if nul < 0 else text[:nul]).decode("utf-8", errors="replace"))
        q += 4 + length
    return tuple(out), (q + 3) & ~3


def decode(data: bytes, cache: NameCache) -> tuple[int, int, bytes]:
    """(name list id in ``cache``, stamp ns, positions as raw little-endian float64 bytes).
    ValueError / struct.error (:data:`DECODE_ERRORS`) for bytes that are not a JointState."""
    if len(data) < 24 or data[0] != 0 or data[1] != 1:  # encapsulation CDR_LE = 0x0001
        raise ValueError("not a little-endian CDR JointState" if len(data) >= 24
                         else "message too short for a JointState")
    sec, nsec, flen = HEAD.unpack_from(data, 4)
    p = (16 + flen + 3) & ~3
    key = cache.last
    if cache.last_id >= 0 and data.startswith(key, p):
        lid, q = cache.last_id, p + len(key)
    else:
        if cache.wanted:
            count = _U32.unpack_from(data, p)[0]
            if count > MAX_NAMES:
                raise TooManyNames(f"{count} joint names, over the limit of {MAX_NAMES}")
            if count and not any(w in data for w in cache.wanted):
                raise NoWantedName("names none of the wanted joints")
        names, q = parse_names(data, p)
        key = data[p:q]
        known_lid = cache.ids.get(key)
        if known_lid is None:
            known_lid = cache.add(names)
            cache.ids[key] = known_lid
        lid = known_lid
        cache.last, cache.last_id = key, lid
    count = _U32.unpack_from(data, q)[0]
    q += 4
    if count:
        q = 4 + ((q - 4 + 7) & ~7)
    if q + 8 * count > len(data):
        raise JointStateError("position array runs past the message end")
    if not _tail_fits(data, q + 8 * count, len(data)):
        raise JointStateError("velocity or effort array runs past the message end")
    return lid, sec * 1_000_000_000 + nsec, data[q:q + 8 * count]


@njit(cache=True, nogil=True)
def _tail_fits(buf: np.ndarray | bytes, q: int | np.int64, end: int) -> bool:
    """The velocity and effort sequences after the positions (offset q) fit before ``end``:
    the message is whole, as a strict CDR reader (rclpy's) requires."""
    for _ in range(2):
        q = (q + 3) & ~3
        if q + 4 > end:
            return False
        count = np.int64(buf[q]) | (np.int64(buf[q + 1]) << 8) | (np.int64(buf[q + 2]) << 16) \
            | (np.int64(buf[q + 3]) << 24)
        q += 4
        if count:
            q = 4 + ((q - 4 + 7) & ~7)
        if q + 8 * count > end:
            return False
        q += 8 * count
    return True


def decode_joint_state(data: bytes, cache: NameCache | None = None
                       ) -> tuple[int, tuple[str, ...], np.ndarray]:
    """(header stamp in ns, names, positions) of a CDR-encoded sensor_msgs/JointState.

    ``names`` is the cached tuple (the same object while the list repeats), ``positions`` a
    read-only float64 view on ``data``; a message without names gives ``()``. Raises
    ValueError (or struct.error) for bytes that are not a little-endian JointState."""
    cache = cache if cache is not None else NameCache()
    lid, stamp, raw = decode(data, cache)
    return stamp, cache.names[lid], np.frombuffer(raw, dtype="<f8")


def read_stamp(data: bytes) -> tuple[int, int]:
    """(header.stamp.sec, header.stamp.nanosec) of a little-endian CDR JointState."""
    sec, nsec, _ = HEAD.unpack_from(data, 4)
    return sec, nsec


@njit(cache=True, nogil=True)
def _decode_kernel(buf: np.ndarray, offset: np.ndarray, length: np.ndarray, keys: np.ndarray,
                   key_start: np.ndarray, key_len: np.ndarray, key_lid: np.ndarray,
                   lids: np.ndarray, stamps: np.ndarray, counts: np.ndarray, flat: np.ndarray
                   ) -> np.int64:
    """:func:`decode` of many messages (byte ranges of ``buf``) whose name list is one of the
    known ones (``keys``: the names-region bytes of each, back to back). Writes name list id,
    stamp, position count and the positions (back to back in ``flat``); a message that does not
    match a known name list or is odd in any way gets lid -2 (decoded in Python instead).
    Returns the number of positions written."""
    flat_u = flat.view(np.uint64)
    w = np.int64(0)  # numba types it int64 either way; spelled out so mypy agrees
    last = 0
    nk = key_len.shape[0]
    for i in range(offset.shape[0]):
        o = offset[i]
        n = length[i]
        lids[i] = -2
        if n < 24 or buf[o] != 0 or buf[o + 1] != 1:
            continue
        sec = np.int64(0)
        nsec = np.int64(0)
        flen = np.int64(0)
        for b in range(4):
            sec |= np.int64(buf[o + 4 + b]) << (8 * b)
            nsec |= np.int64(buf[o + 8 + b]) << (8 * b)
            flen |= np.int64(buf[o + 12 + b]) << (8 * b)
        if sec >= 2147483648:
            sec -= 4294967296
        p = (16 + flen + 3) & ~3
        found = -1
        for t in range(nk):
            kk = (last + t) % nk
            kl = key_len[kk]
            if p + kl > n:
                continue
            ks = key_start[kk]
            same = True
            for b in range(kl):
                if buf[o + p + b] != keys[ks + b]:
                    same = False
                    break
            if same:
                found = kk
                break
        if found < 0:
            continue
        last = found
        q = p + key_len[found]
        if q + 4 > n:
            continue
        count = np.int64(0)
        for b in range(4):
            count |= np.int64(buf[o + q + b]) << (8 * b)
        q += 4
        if count:
            q = 4 + ((q - 4 + 7) & ~7)
        if q + 8 * count > n:
            continue
        if not _tail_fits(buf[o:o + n], q + 8 * count, n):
            continue
        for k in range(count):
            v = np.uint64(0)
            base = o + q + 8 * k
            for b in range(8):
                v |= np.uint64(buf[base + b]) << np.uint64(8 * b)
            flat_u[w + k] = v
        w += count
        lids[i] = key_lid[found]
        stamps[i] = sec * 1_000_000_000 + nsec
        counts[i] = count
    return w


class Decoded:
    """Decoded joint_states in arrival order: log (receive) / stamp ns, name list id (-1:
    undecodable), position count and the positions back to back."""

    __slots__ = ("log", "stamp", "lid", "count", "flat")

    def __init__(self, log: np.ndarray, stamp: np.ndarray, lid: np.ndarray, count: np.ndarray,
                 flat: np.ndarray) -> None:
        self.log, self.stamp, self.lid, self.count, self.flat = log, stamp, lid, count, flat

    def __len__(self) -> int:
        return self.lid.shape[0]

    def split(self, k: int) -> tuple[Decoded, Decoded]:
        f = int(self.count[:k].sum())
        return (Decoded(self.log[:k], self.stamp[:k], self.lid[:k], self.count[:k],
                        self.flat[:f]),
                Decoded(self.log[k:], self.stamp[k:], self.lid[k:], self.count[k:],
                        self.flat[f:]))

    @staticmethod
    def of(logs: Sequence[int], stamps: Sequence[int], lids: Sequence[int],
           raws: Sequence[bytes]) -> Decoded:
        return Decoded(np.array(logs, dtype=np.int64), np.array(stamps, dtype=np.int64),
                       np.array(lids, dtype=np.int64),
                       np.array([len(r) >> 3 for r in raws], dtype=np.int64),
                       np.frombuffer(b"".join(raws), dtype="<f8") if raws else np.zeros(0))

    @staticmethod
    def join(parts: list) -> Decoded:
        if len(parts) == 1:
            return parts[0]
        return Decoded(*(np.concatenate([getattr(p, a) for p in parts])
                         for a in Decoded.__slots__))


class BatchDecoder:
    """:func:`decode` over a :class:`~singularity_monitor.data.bag.MessageBatch` range in one
    compiled call while the name lists repeat; anything else goes through :func:`decode`."""

    def __init__(self, cache: NameCache):
        self.cache = cache
        self.nkeys = -1

    def use_cache(self, cache: NameCache) -> None:
        """Decode into ``cache`` from now on (its keys are rebuilt on the next batch)."""
        self.cache = cache
        self.nkeys = -1

    def _keys(self) -> None:
        ids = self.cache.ids
        if len(ids) == self.nkeys:
            return
        keys = list(ids)
        self.keys = np.frombuffer(b"".join(keys), dtype=np.uint8) if keys else \
            np.zeros(0, dtype=np.uint8)
        self.key_len = np.array([len(k) for k in keys], dtype=np.int64)
        self.key_start = np.zeros(len(keys), dtype=np.int64)
        np.cumsum(self.key_len[:-1], out=self.key_start[1:])
        self.key_lid = np.array([ids[k] for k in keys], dtype=np.int64)
        self.nkeys = len(keys)

    def decode(self, batch: MessageBatch, a: int, b: int) -> Decoded:
        self._keys()
        n = b - a
        off, ln = batch.offset[a:b], batch.length[a:b]
        lids = np.empty(n, dtype=np.int64)
        stamps = np.zeros(n, dtype=np.int64)
        counts = np.zeros(n, dtype=np.int64)
        flat = np.empty(int(ln.sum()) // 8 + 1)
        w = _decode_kernel(batch.buf, off, ln, self.keys, self.key_start, self.key_len,
                           self.key_lid, lids, stamps, counts, flat)
        odd = np.flatnonzero(lids == -2)
        log = batch.log_time[a:b]
        if not odd.shape[0]:
            return Decoded(log, stamps, lids, counts, flat[:w])
        starts = np.zeros(n, dtype=np.int64)
        np.cumsum(counts[:-1], out=starts[1:])
        raws: list[np.ndarray | None] = [None] * n
        for i in odd.tolist():
            try:
                lids[i], stamps[i], raw = decode(batch.data(a + i), self.cache)
            except DECODE_ERRORS:
                lids[i], stamps[i], raw = -1, 0, b""
            odd_raw = np.frombuffer(raw, dtype="<f8")
            raws[i] = odd_raw
            counts[i] = odd_raw.shape[0]
        pieces = [flat[starts[i]:starts[i] + counts[i]] if piece is None else piece
                  for i, piece in enumerate(raws)]
        self._keys()
        return Decoded(log, stamps, lids, counts, np.concatenate(pieces) if n else np.zeros(0))
