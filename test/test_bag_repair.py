"""`repair` (issue 16: "under `ulimit -f 512` the bag has no summary, and rosbags and mcap's
indexed reader cannot open it ... say what a user does then").

A recorder stopped by a real file-size limit (a subprocess under ``ulimit -f``: Python ignores
SIGXFSZ, so the write fails with EFBIG and the writer's finisher cannot append the summary
either) leaves an MCAP file without summary.
After `repair`, rosbags and the mcap library's indexed reader read exactly the messages the
mcap library's stream reader finds in the file before the repair (every complete chunk).
"""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader
from rosbags.rosbag2 import Reader

from singularity_monitor.commands.main import main

RECORD = r"""
import sys
from singularity_monitor.data.bag import BagWriter, encode
w = BagWriter(sys.argv[1], chunk_size=16 * 1024, reserve=False)
w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
w.add_topic("/other", "sensor_msgs/msg/JointState")
for i in range(200_000):
    data = encode("sensor_msgs/msg/JointState", {
        "header": {"stamp": {"sec": i // 1000, "nanosec": (i % 1000) * 10**6}, "frame_id": "b"},
        "name": [f"j{k}" for k in range(7)], "position": [i * 1e-3 + k for k in range(7)],
        "velocity": [], "effort": []})
    w.write("/joint_states" if i % 4 else "/other", data, 10**18 + i * 10**6)
"""


def _stream_messages(path: Path) -> list:
    """(topic, log time, bytes) of every message the stream reader reaches, up to the
    first record it cannot read."""
    out, topics = [], {}
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f).records:
                if isinstance(rec, Channel):
                    topics[rec.id] = rec.topic
                elif isinstance(rec, Message):
                    out.append((topics[rec.channel_id], rec.log_time, rec.data))
        except Exception:  # noqa: BLE001 - the truncated end
            pass
    return out


@pytest.fixture(scope="module")
def limited_bag(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("ulimit") / "bag"
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).resolve().parents[1]))
    proc = subprocess.run(["bash", "-c", f'ulimit -f 512; exec "{sys.executable}" -c "$0" "$1"',
                           RECORD, str(bag)], env=env, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode != 0, "the file-size limit did not stop the writer"
    (mcap_file,) = bag.glob("*.mcap")
    assert mcap_file.stat().st_size <= 512 * 1024
    assert "File too large" in proc.stderr
    return bag


def test_a_size_limited_bag_is_unreadable_by_indexed_readers_before(limited_bag):
    (mcap_file,) = limited_bag.glob("*.mcap")
    with open(mcap_file, "rb") as f, pytest.raises(Exception):  # noqa: B017
        list(make_reader(f).iter_messages())


def test_repair_makes_every_reader_see_every_complete_chunk(limited_bag, tmp_path, capsys):
    bag = tmp_path / "bag"
    shutil.copytree(limited_bag, bag)
    (mcap_file,) = bag.glob("*.mcap")
    expected = _stream_messages(mcap_file)
    assert len(expected) > 1000
    assert main(["repair", str(bag)]) == 0
    out = capsys.readouterr().out
    assert f"finished: {len(expected)} messages" in out
    with open(mcap_file, "rb") as f:
        by_mcap = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]
    with Reader(bag) as r:
        by_rosbags = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
    assert by_mcap == expected
    assert by_rosbags == expected
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert counts == {t: sum(1 for e in expected if e[0] == t) for t in ("/joint_states", "/other")}
    assert {t["topic_metadata"]["type"] for t in info["topics_with_message_count"]} == \
        {"sensor_msgs/msg/JointState"}
    # a second run finds it complete and writes nothing
    before = mcap_file.read_bytes()
    assert main(["repair", str(bag)]) == 0
    assert "already complete" in capsys.readouterr().out
    assert mcap_file.read_bytes() == before


def test_repair_of_something_that_is_not_a_bag_is_one_line(tmp_path, capsys):
    assert main(["repair", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "not a bag directory" in err
