"""sensor_msgs/JointState: the one merge-by-name implementation (ROS-free).

Shared by the offline replay (batched) and the live monitor (one message at a time): both go
through :func:`_merge_kernel`, so they accept, reject and tick on exactly the same messages.
Decoding is :mod:`singularity_monitor.data.joint_state_cdr`.

Merging
-------
:class:`JointStateMerger` keeps the running configuration of a chain's joints. A message
updates the chain joints it names, in any order; joints outside the chain are ignored (their
values too, NaN included). Per message, in this order:

* MALFORMED: undecodable, no names, a name given twice, or #positions != #names (nothing
  merged);
* NO_CHAIN_JOINT: names none of the chain's joints (nothing changes, no tick);
* NONFINITE: a chain joint's position is NaN/inf or beyond :data:`MAX_POSITION` in magnitude
  (not a physical joint position: rejected whole, nothing merged);
* TICK when, after merging, every chain joint is known; else INCOMPLETE.

:meth:`JointStateMerger.merge_arrays` merges a block of decoded messages (replay);
:meth:`JointStateMerger.merge_one` merges one message given as names + positions (monitor) as a
block of one through the same kernel, with a human-readable reason for a rejection.

Cost and memory are bounded whatever the publishers send: a new name list costs one pass over
its names (its map to chain joints is built once, then reused), the remembered name lists are
bounded (``max_lists``), and so are the sets of names reported as seen or ignored
(:data:`NAMES_REPORTED`).
"""
from __future__ import annotations

import array
from collections import Counter
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from singularity_monitor.data.joint_state_cdr import DECODE_ERRORS, NameCache, decode
from singularity_monitor.data.typed_jit import njit

__all__ = ["INCOMPLETE", "MALFORMED", "NONFINITE", "NO_CHAIN_JOINT", "STATUS_NAMES", "TICK",
           "JointStateMerger", "Skipped", "merge_joint_states", "warm_up"]

TICK, INCOMPLETE, NONFINITE, NO_CHAIN_JOINT, MALFORMED = 0, 1, 2, 3, 4
STATUS_NAMES = ("tick", "incomplete", "nonfinite", "no_chain_joint", "malformed")
#: Largest |position| (rad or m) taken as a joint position; beyond it a value is not physical.
MAX_POSITION = 1e6
#: How many distinct chain / other joint names :class:`JointStateMerger` remembers for reports.
NAMES_REPORTED = 256


# --------------------------------------------------------------------------------------------
# Merging by name (compiled: the per-message work of a block runs in one call)
# --------------------------------------------------------------------------------------------

@njit(cache=True)
def _merge_kernel(lids: np.ndarray, starts: np.ndarray, counts: np.ndarray, flat: np.ndarray,
                  maps: np.ndarray, map_start: np.ndarray, map_len: np.ndarray,
                  state: np.ndarray, known: np.ndarray, n_known: np.ndarray, out_q: np.ndarray,
                  status: np.ndarray) -> int:
    """Merge a block of messages. Message i names list ``lids[i]`` whose map to chain joints
    is ``maps[map_start[lid]:map_start[lid] + map_len[lid]]`` (-1: not a chain joint; map_len
    -1 marks a list that is malformed by itself); its positions are
    ``flat[starts[i]:starts[i] + counts[i]]``. Writes the status of every message and the
    configuration of every tick; returns the number of ticks."""
    n = state.shape[0]
    rows = 0
    for i in range(lids.shape[0]):
        lid = lids[i]
        if lid < 0 or counts[i] != map_len[lid]:
            status[i] = MALFORMED
            continue
        s = starts[i]
        m0 = map_start[lid]
        touched = False
        bad = False
        for k in range(counts[i]):
            j = maps[m0 + k]
            if j >= 0:
                touched = True
                v = flat[s + k]
                if not np.isfinite(v) or abs(v) > MAX_POSITION:
                    bad = True
        if not touched:
            status[i] = NO_CHAIN_JOINT
            continue
        if bad:
            status[i] = NONFINITE
            continue
        for k in range(counts[i]):
            j = maps[m0 + k]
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


class _BoundedNames:
    """Distinct names in first-seen order, at most ``cap`` kept; the rest only counted."""

    def __init__(self, cap: int = NAMES_REPORTED):
        self.cap = cap
        self.names: dict[str, None] = {}
        self.more = 0  # distinct names not kept (counted once each while kept names are few)

    def add(self, name: str) -> None:
        if name in self.names:
            return
        if len(self.names) < self.cap:
            self.names[name] = None
        else:
            self.more += 1

    def __contains__(self, name: str) -> bool:
        return name in self.names

    def __iter__(self) -> Iterator[str]:
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)


def _as_float64(positions: Sequence[float] | np.ndarray | array.array) -> np.ndarray:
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

    def __init__(self, joint_names: Sequence[str], cache: NameCache | None = None,
                 max_lists: int | None = None):
        self.max_lists = max_lists
        self.joint_names = list(joint_names)
        self.index = {name: k for k, name in enumerate(self.joint_names)}
        self.cache = cache if cache is not None else NameCache()
        self.n = len(self.joint_names)
        self._reset_maps()
        self.state = np.zeros(self.n)
        self.known = np.zeros(self.n, dtype=np.bool_)
        self.n_known = np.zeros(1, dtype=np.int64)
        #: other joints / chain joints named by some message (bounded, for reports)
        self.extra = _BoundedNames()
        self.seen = _BoundedNames()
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
        self.use_cache(NameCache())

    def use_cache(self, cache: NameCache) -> None:
        """Refer to the name lists of ``cache`` from now on, forgetting the maps of the old
        one (a decoder that shares its cache starts a fresh one: replay bounds its lists so;
        the merged configuration, and the names seen, stay)."""
        self.cache = cache
        self._reset_maps()
        self._last_names, self._last_lid = None, -1

    def _reset_maps(self) -> None:
        self.maps = np.full(16, -1, dtype=np.int64)  # the lists' maps back to back
        self.map_start = np.zeros(4, dtype=np.int64)
        self.map_len = np.zeros(4, dtype=np.int64)
        self._n_maps = 0
        self._maps_used = 0

    def _sync_maps(self) -> None:
        """Build the maps of the name lists added to the cache since the last call (each list
        once: one pass over its names; arrays grow by doubling)."""
        lists = self.cache.names
        for lid in range(self._n_maps, len(lists)):
            names = lists[lid]
            row = np.array([self.index.get(name, -1) for name in names], dtype=np.int64)
            for name, j in zip(names, row.tolist()):
                (self.seen if j >= 0 else self.extra).add(name)
            if self._maps_used + len(row) > len(self.maps):
                self.maps = np.resize(self.maps,
                                      max(2 * len(self.maps), self._maps_used + len(row)))
            if lid >= len(self.map_len):
                size = 2 * len(self.map_len)
                self.map_start, self.map_len = (np.resize(self.map_start, size),
                                                np.resize(self.map_len, size))
            self.maps[self._maps_used:self._maps_used + len(row)] = row
            self.map_start[lid] = self._maps_used
            # An empty name list or a name given twice makes the message malformed:
            # map_len -1 never equals a message's position count.
            self.map_len[lid] = len(names) if names and len(set(names)) == len(names) else -1
            self._maps_used += len(row)
        self._n_maps = len(lists)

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
        rows = _merge_kernel(lids, starts, counts, flat, self.maps, self.map_start, self.map_len,
                             self.state, self.known, self.n_known, out, status)
        return out[:rows], status

    # -- one message (monitor) ---------------------------------------------------------------
    def merge_one(self, names: Sequence[str], positions: Sequence[float] | np.ndarray
                  ) -> tuple[int, str | None]:
        """Merge one message: (status, reason). ``reason`` is None unless the message is
        rejected (MALFORMED, NONFINITE): then it says why, e.g. "2 names but 3 positions".
        ``positions``: a float64 numpy array, an ``array.array('d')`` (rclpy) or a sequence.
        After TICK, :attr:`state` is the complete configuration."""
        if names is self._last_names:
            lid = self._last_lid
        else:
            if type(names) is not tuple:
                names = tuple(names)
            known_lid = self.cache.by_names.get(names)
            if known_lid is None:
                if self.max_lists is not None and len(self.cache.names) >= self.max_lists:
                    self.reset_names()
                known_lid = self.cache.add(names)
            lid = known_lid
            if lid >= self._n_maps:
                self._sync_maps()
            self._last_names, self._last_lid = names, lid
        pos = _as_float64(positions)
        self._lid1[0] = lid
        self._count1[0] = pos.shape[0]
        _merge_kernel(self._lid1, self._start1, self._count1, pos, self.maps, self.map_start,
                      self.map_len, self.state, self.known, self.n_known, self._out1,
                      self._status1)
        status = int(self._status1[0])
        if status == MALFORMED or status == NONFINITE:
            return status, self._reason(status, self.cache.names[lid], pos)
        return status, None

    def _reason(self, status: int, names: tuple, pos: np.ndarray) -> str:
        if status == NONFINITE:
            mine = [(n, v) for n, v in zip(names, pos.tolist()) if n in self.index]
            bad = [n for n, v in mine if not np.isfinite(v)]
            if bad:
                return f"non-finite position for {', '.join(bad)}"
            huge = [n for n, v in mine if abs(v) > MAX_POSITION]
            return f"non-physical position (|q| > {MAX_POSITION:g}) for {', '.join(huge)}"
        if not names:
            return "empty message (no joint names)"
        if len(names) != pos.shape[0]:
            return f"{len(names)} names but {pos.shape[0]} positions"
        dup = sorted(n for n, count in Counter(names).items() if count > 1)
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
