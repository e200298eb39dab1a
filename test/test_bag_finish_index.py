"""A full disk that cuts the last chunk's message index (issue 16 "Bags every reader sees",
issue 19 item 4): the finished bag must show every reader the same messages.

The mcap library's seeking reader finds messages through the chunk indexes, rosbags through
the chunks' *message index* records. When the disk filled up after the last chunk but before
or among its message index records, the finisher used to write a chunk index without them:
the mcap library then read every message and rosbags lost the last chunk's (9278 against
8714 in the issue). These tests build that file exactly as a full disk leaves it (a complete
bag written by BagWriter, cut at the end of its last chunk, or inside the index records
after it), finish it with finish_file, and read it with the mcap library, rosbags and the
package.
"""
from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from singularity_monitor.data.bag import BagReader, BagWriter, encode
from singularity_monitor.data.bag.finish import finish_file


def _js(i: int) -> bytes:
    return encode("sensor_msgs/msg/JointState", {
        "header": {"stamp": {"sec": 1000 + i // 1000, "nanosec": (i % 1000) * 10**6},
                   "frame_id": "base"},
        "name": [f"joint_{k}" for k in range(7)],
        "position": [i * 1e-3 + 0.37 * k for k in range(7)],
        "velocity": [], "effort": []})


@pytest.fixture(scope="module")
def complete_bag(tmp_path_factory) -> Path:
    """A bag of two topics over several chunks, closed normally."""
    bag = tmp_path_factory.mktemp("complete") / "bag"
    with BagWriter(bag, chunk_size=8 * 1024) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        w.add_topic("/other", "sensor_msgs/msg/JointState")
        for i in range(1500):
            w.write("/joint_states" if i % 3 else "/other", _js(i), 10**18 + i * 10**6)
    return bag


def _layout(mcap_file: Path):
    with open(mcap_file, "rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    last = max(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    return summary, last


def _read(bag: Path) -> tuple[list, list, list]:
    (mcap_file,) = bag.glob("*.mcap")
    with open(mcap_file, "rb") as f:
        by_mcap = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]
    with Reader(bag) as r:
        by_rosbags = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
    by_package = [(topic, t, bytes(d)) for topic, _, t, d in BagReader(bag).messages()]
    return by_mcap, by_rosbags, by_package


@pytest.mark.parametrize("cut", ["at_chunk_end", "inside_first_index", "after_first_index"])
def test_every_reader_sees_the_last_chunk(complete_bag, tmp_path, cut):
    bag = tmp_path / "bag"
    shutil.copytree(complete_bag, bag)
    (mcap_file,) = bag.glob("*.mcap")
    summary, last = _layout(mcap_file)
    end = last.chunk_start_offset + last.chunk_length
    assert len(last.message_index_offsets) == 2 and last.message_index_length > 40
    first_index = min(last.message_index_offsets.values())
    second_index = max(last.message_index_offsets.values())
    limit = {"at_chunk_end": end, "inside_first_index": first_index + 20,
             "after_first_index": second_index + 5}[cut]
    expected, _, _ = _read(complete_bag)
    fd = os.open(mcap_file, os.O_RDWR)
    try:
        os.ftruncate(fd, limit)  # what the full disk left
        scan = finish_file(fd, limit, list(summary.schemas.values()),
                           list(summary.channels.values()))
    finally:
        os.close(fd)
    assert scan.message_count == len(expected)
    by_mcap, by_rosbags, by_package = _read(bag)
    # Before: rosbags read none of the last chunk's messages (or only one channel's).
    assert by_mcap == expected
    assert by_rosbags == expected
    assert sorted(by_package) == sorted(expected)


def test_a_complete_index_is_left_as_it_is(complete_bag, tmp_path):
    """Cut after the last index record: nothing to rewrite, the bytes up to it unchanged."""
    bag = tmp_path / "bag"
    shutil.copytree(complete_bag, bag)
    (mcap_file,) = bag.glob("*.mcap")
    summary, last = _layout(mcap_file)
    limit = last.chunk_start_offset + last.chunk_length + last.message_index_length
    before = mcap_file.read_bytes()[:limit]
    fd = os.open(mcap_file, os.O_RDWR)
    try:
        os.ftruncate(fd, limit)
        finish_file(fd, limit, list(summary.schemas.values()), list(summary.channels.values()))
    finally:
        os.close(fd)
    assert mcap_file.read_bytes()[:limit] == before
    expected, _, _ = _read(complete_bag)
    assert _read(bag)[1] == expected
