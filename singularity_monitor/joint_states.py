"""sensor_msgs/JointState: the CDR fast decoder and the one merge-by-name implementation.

ROS-free (no rclpy). Shared by the offline replay (:mod:`singularity_monitor.replay`, batched)
and the live monitor (:class:`singularity_monitor.monitor_core.MonitorState`, one message at a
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

Merging
-------
:class:`JointStateMerger` keeps the running configuration of a chain's joints. A message
updates the chain joints it names, in any order; joints outside the chain are ignored (their
values too, NaN included). Per message, in this order:

* MALFORMED: undecodable, no names, a name given twice, or #positions != #names (nothing
  merged);
* NO_CHAIN_JOINT: names none of the chain's joints (nothing changes, no tick);
* NONFINITE: a chain joint's position is NaN/inf (rejected whole, nothing merged);
* TICK when, after merging, every chain joint is known; else INCOMPLETE.

:meth:`JointStateMerger.merge_arrays` merges a block of decoded messages (replay);
:meth:`JointStateMerger.merge_one` merges one message given as names + positions (monitor) as a
block of one through the same kernel, with a human-readable reason for a rejection.
"""
from __future__ import annotations

import array
import struct
from dataclasses import dataclass
from typing import Optional, Sequence

import numba as nb
import numpy as np

__all__ = [
    "TICK", "INCOMPLETE", "NONFINITE", "NO_CHAIN_JOINT", "MALFORMED", "STATUS_NAMES",
    "NameCache", "Decoded", "BatchDecoder", "JointStateMerger", "Skipped",
    "decode", "decode_joint_state", "parse_names", "read_stamp", "merge_joint_states", "warm_up",
]

HEAD = struct.Struct("<iII")  # stamp.sec, stamp.nanosec, frame_id length (at byte 4)
_U32 = struct.Struct("<I")
DECODE_ERRORS = (ValueError, struct.error)  # UnicodeDecodeError is a ValueError

TICK, INCOMPLETE, NONFINITE, NO_CHAIN_JOINT, MALFORMED = 0, 1, 2, 3, 4
STATUS_NAMES = ("tick", "incomplete", "nonfinite", "no_chain_joint", "malformed")


# --------------------------------------------------------------------------------------------
# Decoding
# --------------------------------------------------------------------------------------------

class NameCache:
    """Distinct name lists seen so far, each with an id (its index in :attr:`names`).

    ``ids``: names-region bytes -> id (the decoder's key; the last hit is tried first);
    ``by_names``: names tuple -> id (for messages that arrive already decoded)."""

    def __init__(self) -> None:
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
    if count > (len(data) - p) // 5:
        raise ValueError("name count exceeds the message size")
    q = p + 4
    out = []
    for _ in range(count):
        q = (q + 3) & ~3
        length = _U32.unpack_from(data, q)[0]
        if length == 0 or q + 4 + length > len(data):
            raise ValueError("name string runs past the message end")
        out.append(data[q + 4:q + 3 + length].decode("utf-8"))
        q += 4 + length
    return tuple(out), (q + 3) & ~3


def decode(data: bytes, cache: NameCache) -> tuple[int, int, bytes]:
    """(name list id in ``cache``, stamp ns, positions as raw little-endian float64 bytes).
    ValueError / struct.error (:data:`DECODE_ERRORS`) for bytes that are not a JointState."""
    if len(data) < 24 or data[1] != 1:
        raise ValueError("not a little-endian CDR JointState" if len(data) >= 24
                         else "message too short for a JointState")
    sec, nsec, flen = HEAD.unpack_from(data, 4)
    p = (16 + flen + 3) & ~3
    key = cache.last
    if cache.last_id >= 0 and data.startswith(key, p):
        lid, q = cache.last_id, p + len(key)
    else:
        names, q = parse_names(data, p)
        key = data[p:q]
        lid = cache.ids.get(key)
        if lid is None:
            lid = cache.add(names)
            cache.ids[key] = lid
        cache.last, cache.last_id = key, lid
    count = _U32.unpack_from(data, q)[0]
    q += 4
    if count:
        q = 4 + ((q - 4 + 7) & ~7)
    if q + 8 * count > len(data):
        raise ValueError("position array runs past the message end")
    return lid, sec * 1_000_000_000 + nsec, data[q:q + 8 * count]


def decode_joint_state(data: bytes, cache: Optional[NameCache] = None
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


@nb.njit(cache=True, nogil=True)
def _decode_kernel(buf, offset, length, keys, key_start, key_len, key_lid, lids, stamps, counts,
                   flat):
    """:func:`decode` of many messages (byte ranges of ``buf``) whose name list is one of the
    known ones (``keys``: the names-region bytes of each, back to back). Writes name list id,
    stamp, position count and the positions (back to back in ``flat``); a message that does not
    match a known name list or is odd in any way gets lid -2 (decoded in Python instead).
    Returns the number of positions written."""
    flat_u = flat.view(np.uint64)
    w = 0
    last = 0
    nk = key_len.shape[0]
    for i in range(offset.shape[0]):
        o = offset[i]
        n = length[i]
        lids[i] = -2
        if n < 24 or buf[o + 1] != 1:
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

    def __init__(self, log, stamp, lid, count, flat):
        self.log, self.stamp, self.lid, self.count, self.flat = log, stamp, lid, count, flat

    def __len__(self) -> int:
        return self.lid.shape[0]

    def split(self, k: int) -> tuple["Decoded", "Decoded"]:
        f = int(self.count[:k].sum())
        return (Decoded(self.log[:k], self.stamp[:k], self.lid[:k], self.count[:k],
                        self.flat[:f]),
                Decoded(self.log[k:], self.stamp[k:], self.lid[k:], self.count[k:],
                        self.flat[f:]))

    @staticmethod
    def of(logs, stamps, lids, raws) -> "Decoded":
        return Decoded(np.array(logs, dtype=np.int64), np.array(stamps, dtype=np.int64),
                       np.array(lids, dtype=np.int64),
                       np.array([len(r) >> 3 for r in raws], dtype=np.int64),
                       np.frombuffer(b"".join(raws), dtype="<f8") if raws else np.zeros(0))

    @staticmethod
    def join(parts: list) -> "Decoded":
        if len(parts) == 1:
            return parts[0]
        return Decoded(*(np.concatenate([getattr(p, a) for p in parts])
                         for a in Decoded.__slots__))


class BatchDecoder:
    """:func:`decode` over a :class:`~singularity_monitor.bag.MessageBatch` range in one
    compiled call while the name lists repeat; anything else goes through :func:`decode`."""

    def __init__(self, cache: NameCache):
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

    def decode(self, batch, a: int, b: int) -> Decoded:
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
        raws = [None] * n
        for i in odd.tolist():
            try:
                lids[i], stamps[i], raw = decode(batch.data(a + i), self.cache)
            except DECODE_ERRORS:
                lids[i], stamps[i], raw = -1, 0, b""
            raws[i] = np.frombuffer(raw, dtype="<f8")
            counts[i] = raws[i].shape[0]
        for i in range(n):
            if raws[i] is None:
                raws[i] = flat[starts[i]:starts[i] + counts[i]]
        self._keys()
        return Decoded(log, stamps, lids, counts, np.concatenate(raws) if n else np.zeros(0))


# --------------------------------------------------------------------------------------------
# Merging by name (compiled: the per-message work of a block runs in one call)
# --------------------------------------------------------------------------------------------

@nb.njit(cache=True)
def _merge_kernel(lids, starts, counts, flat, maps, map_len, state, known, n_known, out_q,
                  status):
    n = state.shape[0]
    rows = 0
    for i in range(lids.shape[0]):
        lid = lids[i]
        if lid < 0 or counts[i] != map_len[lid]:
            status[i] = MALFORMED
            continue
        s = starts[i]
        touched = False
        bad = False
        for k in range(counts[i]):
            j = maps[lid, k]
            if j >= 0:
                touched = True
                v = flat[s + k]
                if not np.isfinite(v):
                    bad = True
        if not touched:
            status[i] = NO_CHAIN_JOINT
            continue
        if bad:
            status[i] = NONFINITE
            continue
        for k in range(counts[i]):
            j = maps[lid, k]
            if j >= 0:
                state[j] = flat[s + k]
                if not known[j]:
                    known[j] = True
                    n_known[0] += 1
        if n_known[0] == n:
            out_q[rows, :] = state
            rows += 1
            status[i] = TICK
        else:
            status[i] = INCOMPLETE
    return rows


def _as_float64(positions) -> np.ndarray:
    if type(positions) is np.ndarray and positions.dtype == np.float64 and positions.ndim == 1:
        return positions
    if isinstance(positions, array.array) and positions.typecode == "d":
        return np.frombuffer(positions, dtype=np.float64)  # no copy (rclpy's float64[])
    return np.asarray(positions, dtype=np.float64).reshape(-1)


class JointStateMerger:
    """The running configuration of ``joint_names`` (chain order) merged from joint_states
    messages by name (rules: module doc).

    ``state`` (float64, chain order) and ``known`` (bool) are the merged configuration; they
    are updated in place. ``cache`` holds the name lists (ids) the messages refer to: pass the
    decoder's cache when merging decoded ids (:meth:`merge_arrays`); :meth:`merge_one` registers
    names itself, and with ``max_lists`` restarts its cache when a new list would exceed that
    many (bounds memory when a publisher keeps changing its list; a merger whose cache is shared
    with a decoder must leave it None). ``seen`` / ``extra``: chain joints / other joints named
    by some message."""

    def __init__(self, joint_names: Sequence[str], cache: Optional[NameCache] = None,
                 max_lists: Optional[int] = None):
        self.max_lists = max_lists
        self.joint_names = list(joint_names)
        self.index = {name: k for k, name in enumerate(self.joint_names)}
        self.cache = cache if cache is not None else NameCache()
        self.n = len(self.joint_names)
        self.maps = np.full((0, 0), -1, dtype=np.int64)
        self.map_len = np.zeros(0, dtype=np.int64)
        self.state = np.zeros(self.n)
        self.known = np.zeros(self.n, dtype=np.bool_)
        self.n_known = np.zeros(1, dtype=np.int64)
        self.extra: set[str] = set()
        self.seen: set[str] = set()
        # buffers of merge_one (a block of one message)
        self._lid1 = np.zeros(1, dtype=np.int64)
        self._start1 = np.zeros(1, dtype=np.int64)
        self._count1 = np.zeros(1, dtype=np.int64)
        self._out1 = np.empty((1, self.n))
        self._status1 = np.zeros(1, dtype=np.int64)
        self._last_names: object = None
        self._last_lid = -1

    # -- state -------------------------------------------------------------------------------
    def seed(self, positions_by_name: dict) -> None:
        """Mark the chain joints in ``positions_by_name`` known at those positions."""
        for name, value in positions_by_name.items():
            j = self.index.get(name)
            if j is not None:
                self.state[j] = value
                self.known[j] = True
        self.n_known[0] = int(self.known.sum())

    def known_by_name(self) -> dict[str, float]:
        """Positions of the chain joints known so far, by name."""
        return {self.joint_names[k]: float(self.state[k]) for k in np.flatnonzero(self.known)}

    @property
    def complete(self) -> bool:
        return int(self.n_known[0]) == self.n

    def reset_names(self) -> None:
        """Forget the cached name lists (only for a merger that owns its cache)."""
        self.cache = NameCache()
        self.maps = np.full((0, 0), -1, dtype=np.int64)
        self.map_len = np.zeros(0, dtype=np.int64)
        self._last_names, self._last_lid = None, -1

    def _sync_maps(self) -> None:
        lists = self.cache.names
        if len(lists) == len(self.map_len):
            return
        width = max(len(n) for n in lists) if lists else 0
        maps = np.full((len(lists), max(width, 1)), -1, dtype=np.int64)
        for lid, names in enumerate(lists):
            for k, name in enumerate(names):
                j = self.index.get(name, -1)
                maps[lid, k] = j
                (self.seen if j >= 0 else self.extra).add(name)
        # An empty name list or a name given twice makes the message malformed:
        # map_len -1 never equals a message's position count.
        self.maps = maps
        self.map_len = np.array([len(n) if n and len(set(n)) == len(n) else -1 for n in lists],
                                dtype=np.int64)

    # -- batched (replay) --------------------------------------------------------------------
    def merge(self, lids: np.ndarray, raws: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
        """(configurations of the ticks (T, n), status per message)."""
        counts = np.array([len(r) >> 3 for r in raws], dtype=np.int64)
        flat = np.frombuffer(b"".join(raws), dtype="<f8") if raws else np.zeros(0)
        return self.merge_arrays(lids, counts, flat)

    def merge_arrays(self, lids: np.ndarray, counts: np.ndarray, flat: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`merge` with the positions back to back in ``flat`` (``counts`` per message;
        ``lids`` index ``self.cache``, -1 for an undecodable message)."""
        self._sync_maps()
        starts = np.zeros(len(lids), dtype=np.int64)
        np.cumsum(counts[:-1], out=starts[1:])
        out = np.empty((len(lids), self.n))
        status = np.empty(len(lids), dtype=np.int64)
        rows = _merge_kernel(lids, starts, counts, flat, self.maps, self.map_len, self.state,
                             self.known, self.n_known, out, status)
        return out[:rows], status

    # -- one message (monitor) ---------------------------------------------------------------
    def merge_one(self, names: Sequence[str], positions) -> tuple[int, Optional[str]]:
        """Merge one message: (status, reason). ``reason`` is None unless the message is
        rejected (MALFORMED, NONFINITE): then it says why, e.g. "2 names but 3 positions".
        ``positions``: a float64 numpy array, an ``array.array('d')`` (rclpy) or a sequence.
        After TICK, :attr:`state` is the complete configuration."""
        if names is self._last_names:
            lid = self._last_lid
        else:
            if type(names) is not tuple:
                names = tuple(names)
            lid = self.cache.by_names.get(names)
            if lid is None:
                if self.max_lists is not None and len(self.cache.names) >= self.max_lists:
                    self.reset_names()
                lid = self.cache.add(names)
            if lid >= len(self.map_len):
                self._sync_maps()
            self._last_names, self._last_lid = names, lid
        pos = _as_float64(positions)
        self._lid1[0] = lid
        self._count1[0] = pos.shape[0]
        _merge_kernel(self._lid1, self._start1, self._count1, pos, self.maps, self.map_len,
                      self.state, self.known, self.n_known, self._out1, self._status1)
        status = int(self._status1[0])
        if status == MALFORMED or status == NONFINITE:
            return status, self._reason(status, self.cache.names[lid], pos)
        return status, None

    def _reason(self, status: int, names: tuple, pos: np.ndarray) -> str:
        if status == NONFINITE:
            bad = [n for n, v in zip(names, pos.tolist())
                   if n in self.index and not np.isfinite(v)]
            return f"non-finite position for {', '.join(bad)}"
        if not names:
            return "empty message (no joint names)"
        if len(names) != pos.shape[0]:
            return f"{len(names)} names but {pos.shape[0]} positions"
        seen: set[str] = set()
        dup = sorted({n for n in names if n in seen or seen.add(n)})
        if dup:
            return f"duplicate joint name(s) {', '.join(dup)}"
        return "malformed message"


def warm_up() -> None:
    """Compile (or load from numba's cache) :func:`_merge_kernel` for the position arrays the
    monitor passes (writable and read-only float64), so the first live message is not delayed."""
    m = JointStateMerger(["a"])
    m.merge_one(("a",), np.zeros(1))
    m.merge_one(("a",), np.frombuffer(bytes(8), dtype="<f8"))


def merge_joint_states(joint_names: list[str], messages: list[bytes]
                       ) -> tuple[np.ndarray, np.ndarray]:
    """Convenience: merge CDR JointState messages -> (tick configurations, status per message:
    0 tick, 1 incomplete, 2 non-finite, 3 no chain joint, 4 malformed)."""
    cache = NameCache()
    merger = JointStateMerger(joint_names, cache)
    lids, raws = [], []
    for data in messages:
        try:
            lid, _, raw = decode(data, cache)
        except DECODE_ERRORS:
            lid, raw = -1, b""
        lids.append(lid)
        raws.append(raw)
    return merger.merge(np.array(lids, dtype=np.int64), raws)


@dataclass
class Skipped:
    """Messages that did not make a tick, by reason."""
    incomplete: int = 0       # before every chain joint was known
    nonfinite: int = 0        # a chain joint's position was NaN or inf (tick skipped)
    no_chain_joint: int = 0   # named none of the chain's joints (another publisher)
    malformed: int = 0        # undecodable, no names, a name twice, or #positions != #names

    def add(self, status: np.ndarray) -> None:
        c = np.bincount(status, minlength=5)
        self.incomplete += int(c[INCOMPLETE])
        self.nonfinite += int(c[NONFINITE])
        self.no_chain_joint += int(c[NO_CHAIN_JOINT])
        self.malformed += int(c[MALFORMED])
