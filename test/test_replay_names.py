"""A hostile bag whose every joint_states message names a new list (the chain's joints plus
one name never seen before): the name lists replay remembers stay bounded, and the ticks are
still exactly those of rosbags' decode merged by name (test_replay.rosbags_ticks)."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from robots import pr2_arm_text
from test_replay import PR2_JOINTS, rosbags_ticks

T0 = 1_700_000_000_000_000_000
N = 12_000
BOUND = 8192


def hostile_bag(path: Path) -> Path:
    from singularity_monitor.data.bag import BagWriter, encode

    w = BagWriter(path)
    w.add_topic("/robot_description", "std_msgs/msg/String",
                {"durability": "transient_local", "depth": 1})
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    w.write("/robot_description", encode("std_msgs/msg/String", {"data": pr2_arm_text()}), T0)
    for k in range(N):
        t = T0 + 1 + k * 1_000_000
        q = [0.3 * math.sin(k / 500 + j) - (1.2 if j == 3 else 0.0) for j in range(7)]
        names = PR2_JOINTS[k % 7:] + [f"noise_{k}"] + PR2_JOINTS[:k % 7]  # a new list each
        w.write("/joint_states", encode("sensor_msgs/msg/JointState", {
            "header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": ""},
            "name": names, "position": q[k % 7:] + [1.0] + q[:k % 7], "velocity": [],
            "effort": []}), t)
    w.close()
    return path


def test_a_new_name_list_per_message_keeps_the_cache_bounded(tmp_path):
    # Before: one cached list (decoder key, merger map) per message, never forgotten: memory
    # grew with the bag and the decoder rebuilt all its keys for every batch.
    from singularity_monitor.commands.main import build_parser
    from singularity_monitor.commands.replay import model_factory
    from singularity_monitor.offline.source import BagSource

    bag = hostile_bag(tmp_path / "bag")
    args = build_parser().parse_args(["replay", str(bag)])
    block = 500
    src = BagSource(bag, model_factory(args), urdf_given=False, block=block)
    sizes, got = [], []
    for blk in src.blocks():
        sizes.append(len(src.cache))
        got += [(int(s), int(lg), row) for s, lg, row in zip(blk.stamp_ns, blk.log_ns, blk.q)]
    # the bound: 4096 lists (source.NAME_LISTS_MAX), plus those of the messages held for the
    # next block and of one batch of the reader (a chunk: ~1000 of these messages); without
    # it, all N
    assert max(sizes) < BOUND < N, max(sizes)
    assert len(src.merger.map_len) <= 2 * BOUND
    want, nonfinite = rosbags_ticks(bag)
    assert nonfinite == 0 and len(got) == len(want) == N
    for (s, lg, q), (ws, wl, wq) in zip(got, want):
        assert (s, lg) == (ws, wl)
        np.testing.assert_array_equal(q, wq)
    assert "noise_0" in src.merger.extra and len(src.merger.extra) <= 256
