"""data/joint_state_cdr.py and joint_state_merge.py: the CDR fast decoder against rclpy's, and the
merge rules (one implementation for replay's batched path and the monitor's single-message path).

Expected merge outcomes below are written from the rules (module docs of joint_state_merge.py and
live/monitor_state.py), not read off the code.
"""
from __future__ import annotations

import array
import math

import numpy as np
import pytest
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import JointState

from singularity_monitor.data import joint_state_cdr
from singularity_monitor.data.joint_state_cdr import NameCache, decode_joint_state
from singularity_monitor.data.joint_state_merge import (
    INCOMPLETE,
    MALFORMED,
    NO_CHAIN_JOINT,
    NONFINITE,
    TICK,
    JointStateMerger,
    merge_joint_states,
)


def _msg(names, pos, sec=12, nsec=345, frame_id="", vel=None, eff=None) -> bytes:
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec = sec, nsec
    m.header.frame_id = frame_id
    m.name = list(names)
    m.position = [float(v) for v in pos]
    if vel is not None:
        m.velocity = [float(v) for v in vel]
    if eff is not None:
        m.effort = [float(v) for v in eff]
    return serialize_message(m)


def _check_against_rclpy(raw: bytes, cache) -> None:
    ref = deserialize_message(raw, JointState)
    stamp, names, pos = decode_joint_state(raw, cache)
    assert stamp == ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec
    assert names == tuple(ref.name)
    np.testing.assert_array_equal(pos, np.array(ref.position, dtype=float))
    assert joint_state_cdr.read_stamp(raw) == (ref.header.stamp.sec, ref.header.stamp.nanosec)


VARIED = [
    ([], []),
    ([], [1.0]),                      # no names, one position (malformed, still decodable)
    (["a"], []),                      # names without positions
    (["a"], [0.5]),
    (["épaule", "肘", "poignet_ü"], [1.0, -2.0, 3.5]),  # multibyte UTF-8
    (["j" * k for k in range(1, 9)], np.linspace(-1, 1, 8)),
    ([f"n{k}" for k in range(256)], np.arange(256.0)),  # count's low byte is 0
]


@pytest.mark.parametrize("flen", range(8))
@pytest.mark.parametrize("names, pos", VARIED)
def test_decoder_matches_rclpy(names, pos, flen):
    frame = "f" * flen
    for vel, eff in ((None, None), ([0.0] * len(pos), None), (None, [1.0] * len(pos))):
        raw = _msg(names, pos, sec=-3 if flen == 5 else 1_700_000_000, nsec=999_999_999,
                   frame_id=frame, vel=vel, eff=eff)
        _check_against_rclpy(raw, None)  # fresh cache each time
        _check_against_rclpy(raw, NameCache())


def test_decoder_cache_over_a_varied_stream():
    """One cache across changing name lists (the last-hit shortcut must never mis-hit)."""
    cache = NameCache()
    rng = np.random.default_rng(3)
    lists = [names for names, _ in VARIED] + [["a", "b"], ["a", "b", "c"], ["b"]]
    for k in range(300):
        names = lists[int(rng.integers(len(lists)))]
        raw = _msg(names, rng.standard_normal(len(names)), sec=k,
                   frame_id="x" * int(rng.integers(8)))
        _check_against_rclpy(raw, cache)


def test_empty_name_list_on_a_fresh_cache_is_a_result_not_an_error():
    raw = _msg([], [])
    stamp, names, pos = decode_joint_state(raw, NameCache())
    assert (stamp, names, pos.shape) == (12 * 10**9 + 345, (), (0,))
    qs, status = merge_joint_states(["a"], [raw])
    assert status.tolist() == [MALFORMED] and qs.shape == (0, 1)


@pytest.mark.parametrize("raw", [b"", b"\x00\x01\x00\x00" + bytes(10),
                                 b"\x00\x00\x00\x00" + bytes(40),  # big-endian CDR
                                 _msg(["a", "b"], [1.0, 2.0])[:-20]])  # truncated
def test_decoder_refuses_non_joint_states(raw):
    with pytest.raises(joint_state_cdr.DECODE_ERRORS):
        decode_joint_state(raw)
    assert merge_joint_states(["a"], [raw])[1].tolist() == [MALFORMED]


# --------------------------------------------------------------------------------------------
# Merge rules: chain (a, b, c); x, y are joints of something else
# --------------------------------------------------------------------------------------------

CHAIN = ["a", "b", "c"]
NAN, INF = math.nan, math.inf
# (names, positions, expected status, expected configuration after a tick, reason substring)
SEQUENCE = [
    (["a", "x"], [1.0, 9.0], INCOMPLETE, None, None),            # partial + extra joint
    (["x", "y"], [NAN, 1.0], NO_CHAIN_JOINT, None, None),        # nothing of the chain
    (["b"], [NAN], NONFINITE, None, "non-finite position for b"),  # before complete: not merged
    (["c", "b"], [3.0, 2.0], TICK, [1.0, 2.0, 3.0], None),       # reordered, completes
    (["b", "x"], [5.0, NAN], TICK, [1.0, 5.0, 3.0], None),       # NaN of a non-chain joint
    (["a", "b"], [NAN, 4.0], NONFINITE, None, "non-finite position for a"),  # whole msg out
    (["c"], [INF], NONFINITE, None, "non-finite position for c"),
    (["b"], [6.0], TICK, [1.0, 6.0, 3.0], None),                 # b was not merged at NaN
    (["a", "a"], [0.0, 0.0], MALFORMED, None, "duplicate joint name(s) a"),
    (["x", "b", "x", "b"], [0.0] * 4, MALFORMED, None, "duplicate joint name(s) b, x"),
    (["x", "x"], [0.0, 0.0], MALFORMED, None, "duplicate joint name(s) x"),  # even non-chain
    (["a", "b"], [7.0], MALFORMED, None, "2 names but 1 positions"),
    (["a"], [7.0, 8.0], MALFORMED, None, "1 names but 2 positions"),
    ([], [], MALFORMED, None, "empty message (no joint names)"),
    (["y"], [2.0], NO_CHAIN_JOINT, None, None),
    (["c", "y", "a", "b"], [30.0, NAN, 10.0, 20.0], TICK, [10.0, 20.0, 30.0], None),
]


def _expected_ticks():
    return np.array([q for *_, st, q, _r in SEQUENCE if st == TICK])


def test_batched_path_follows_the_rules():
    raws = [_msg(n, p) for n, p, *_ in SEQUENCE]
    qs, status = merge_joint_states(CHAIN, raws)
    assert status.tolist() == [st for _n, _p, st, _q, _r in SEQUENCE]
    np.testing.assert_array_equal(qs, _expected_ticks())


def test_batched_path_in_several_blocks_equals_one_block():
    cache = NameCache()
    decoded = [joint_state_cdr.decode(_msg(n, p), cache) for n, p, *_ in SEQUENCE]
    merger = JointStateMerger(CHAIN, cache)
    qs_all, st_all = [], []
    for a, b in ((0, 3), (3, 4), (4, 11), (11, len(decoded))):
        lids = np.array([d[0] for d in decoded[a:b]], dtype=np.int64)
        q, st = merger.merge(lids, [d[2] for d in decoded[a:b]])
        qs_all.append(q)
        st_all += st.tolist()
    assert st_all == [st for _n, _p, st, _q, _r in SEQUENCE]
    np.testing.assert_array_equal(np.concatenate(qs_all), _expected_ticks())


@pytest.mark.parametrize("form", ["list+array.array", "tuple+ndarray", "decoded", "lists"])
def test_single_message_path_follows_the_same_rules(form):
    merger = JointStateMerger(CHAIN)
    cache = NameCache()
    for names, pos, want, q, reason in SEQUENCE:
        if form == "list+array.array":
            args = (list(names), array.array("d", pos))  # what rclpy gives
        elif form == "tuple+ndarray":
            args = (tuple(names), np.array(pos, dtype=float))
        elif form == "decoded":
            _stamp, n, p = decode_joint_state(_msg(names, pos), cache)  # the node's raw path
            args = (n, p)
        else:
            args = (list(names), list(pos))
        status, why = merger.merge_one(*args)
        assert status == want, (names, pos)
        if reason is None:
            assert why is None
        else:
            assert why == reason
        if want == TICK:
            np.testing.assert_array_equal(merger.state, q)
            assert merger.complete


def test_single_and_batched_paths_agree_on_random_streams():
    rng = np.random.default_rng(7)
    pool = CHAIN + ["x", "y"]
    msgs = []
    for _ in range(400):
        k = int(rng.integers(0, 6))
        names = list(rng.choice(pool, size=k, replace=bool(rng.random() < 0.1)))
        pos = rng.standard_normal(k + (1 if rng.random() < 0.05 else 0))
        if k and rng.random() < 0.1:
            pos[int(rng.integers(k))] = NAN
        msgs.append((names, pos))
    qs, status = merge_joint_states(CHAIN, [_msg(n, p) for n, p in msgs])
    one = JointStateMerger(CHAIN)
    got_status, got_q = [], []
    for n, p in msgs:
        st, _why = one.merge_one(n, p)
        got_status.append(st)
        if st == TICK:
            got_q.append(one.state.copy())
    assert got_status == status.tolist()
    np.testing.assert_array_equal(np.array(got_q).reshape(-1, 3), qs)


def test_seed_keeps_positions_by_name_and_name_cache_is_bounded():
    old = JointStateMerger(["a", "b", "c"])
    old.merge_one(["b", "c", "x"], [2.0, 3.0, 0.0])
    new = JointStateMerger(["c", "b", "d"], max_lists=4)
    new.seed(old.known_by_name())
    assert new.known.tolist() == [True, True, False]
    assert new.merge_one(["d"], [4.0]) == (TICK, None)
    np.testing.assert_array_equal(new.state, [3.0, 2.0, 4.0])
    for k in range(20):  # a publisher that keeps changing its list
        assert new.merge_one(["d", f"extra{k}"], [5.0, 0.0]) == (TICK, None)
        assert len(new.cache) <= 4
