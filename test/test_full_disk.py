"""Issue 10 item 2 (and the fsync policy of item 13): a full file system, reproduced with a real
1 MiB tmpfs (root only; skipped elsewhere).

* BagWriter: the write that fails raises BagError, not OSError; the bag is finished from
  what is on disk (summary + footer + metadata.yaml), so the ``mcap`` library and rosbags
  read every message of every chunk written before the failure;
* the tracer node recording at 1 kHz: no exception escapes the executor, the recorder logs
  one ERROR, its status says ``failed`` with the cause, an ERROR status appears on
  /diagnostics and joint_states go on being published;
* validate / replay --out on a full file system: exit 2, one line, no partial PNG or CSV.
"""
from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from rosbags.rosbag2 import Reader

from singularity_monitor.commands.main import main

pytestmark = [pytest.mark.ros, pytest.mark.slow]


@pytest.fixture
def tiny_fs(tmp_path):
    """A 1 MiB tmpfs mounted in tmp_path (unmounted after the test)."""
    mnt = tmp_path / "tmpfs"
    mnt.mkdir()
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)],
                          capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def fill(path: Path, leave: int) -> None:
    """Fill the file system of ``path`` until about ``leave`` bytes are free."""
    st = os.statvfs(path)
    free = st.f_bavail * st.f_frsize
    with open(path / "filler", "wb") as f:
        f.write(b"\0" * max(free - leave, 0))


def js(i: int) -> bytes:
    from singularity_monitor.data.bag import encode

    return encode("sensor_msgs/msg/JointState", {
        "header": {"stamp": {"sec": 1000 + i // 1000, "nanosec": (i % 1000) * 10**6},
                   "frame_id": "base"},
        "name": [f"joint_{k}" for k in range(7)],
        "position": [i * 1e-3 + 0.37 * k for k in range(7)],
        "velocity": [0.5 * k + i * 1e-4 for k in range(7)],
        "effort": [0.25 * k for k in range(7)]})


def read_all(bag: Path) -> tuple[list, list, dict]:
    """(messages by the mcap library, by rosbags, metadata.yaml counts)."""
    (mcap_file,) = bag.glob("*.mcap")
    with open(mcap_file, "rb") as f:
        by_mcap = [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]
    with Reader(bag) as r:
        by_rosbags = [(c.topic, t, bytes(d)) for c, t, d in r.messages()]
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    return by_mcap, by_rosbags, counts


def test_writer_on_a_full_disk_stops_cleanly_and_keeps_every_chunk(tiny_fs):
    from singularity_monitor.data.bag import BagError, BagReader, BagWriter

    bag = tiny_fs / "bag"
    w = BagWriter(bag, chunk_size=32 * 1024)
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    written = []
    # Before: OSError [Errno 28] from write(), and a second one from close().
    with pytest.raises(BagError) as info:
        for i in range(200_000):
            data = js(i)
            w.write("/joint_states", data, 10**18 + i * 10**6)
            written.append((10**18 + i * 10**6, data))
    assert "No space left on device" in str(info.value) and "\n" not in str(info.value)
    assert w.failed and w.failure == str(info.value)
    with pytest.raises(BagError):
        w.write("/joint_states", js(0), 1)
    assert w.dropped == 1
    w.close()  # nothing left to fail
    kept = w.counts["/joint_states"]
    assert 0 < kept <= len(written)
    by_mcap, by_rosbags, counts = read_all(bag)
    assert counts == {"/joint_states": kept}
    # every message of the chunks written before the failure, in order, byte for byte
    assert by_mcap == [("/joint_states", t, d) for t, d in written[:kept]]
    assert by_rosbags == by_mcap
    r = BagReader(bag)
    assert len(list(r.messages())) == kept and r.report.complete
    assert sorted(p.name for p in bag.iterdir()) == ["bag_0.mcap", "metadata.yaml"]


def test_no_room_for_the_summary_leaves_the_chunks_readable(tiny_fs):
    """The reserve file holds the room the summary needs; without it (reserve=False) and
    with the disk full to the byte, the file still ends on a complete chunk."""
    from singularity_monitor.data.bag import BagError, BagReader, BagWriter

    bag = tiny_fs / "bag"
    w = BagWriter(bag, chunk_size=16 * 1024, reserve=False)
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    with pytest.raises(BagError):
        for i in range(200_000):
            w.write("/joint_states", js(i), 10**18 + i)
            if i == 100:
                fill(tiny_fs, 0)
    w.close()
    r = BagReader(bag)
    got = list(r.messages())
    assert r.report.error is None or "truncated" in r.report.error
    assert len(got) == w.counts["/joint_states"]


def test_fsync_policies(tmp_path):
    from singularity_monitor.data.bag import BagError, BagReader, BagWriter

    for policy in ("none", "chunk", "close"):
        with BagWriter(tmp_path / policy, chunk_size=4096, fsync=policy) as w:
            w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
            for i in range(200):
                w.write("/joint_states", js(i), 10**18 + i)
        assert len(list(BagReader(tmp_path / policy).messages())) == 200
        assert not list((tmp_path / policy).glob(".*reserve"))
    with pytest.raises(BagError, match="fsync"):
        BagWriter(tmp_path / "x", fsync="sometimes")


def _spin_until(ex, cond, timeout):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.01)
    return cond()


def test_tracer_recording_to_a_full_disk_goes_on_publishing(tiny_fs, ros_context):
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState

    from singularity_monitor.ros.tracer import TracerNode

    bag = tiny_fs / "trace"
    node = TracerNode(context=ros_context, parameter_overrides=[
        Parameter("rate", value=1000.0), Parameter("record", value=str(bag)),
        Parameter("record_topics", value=["joint_states", "~/target", "robot_description"])])
    probe = __import__("rclpy").create_node("probe", context=ros_context)
    got: list[int] = []
    errors: list = []
    probe.create_subscription(JointState, "joint_states", lambda m: got.append(1),
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))

    def on_diag(arr):
        errors.extend(s for s in arr.status if s.name == "tracer: recorder"
                      and s.level == DiagnosticStatus.ERROR)

    probe.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    ex.add_node(probe)
    try:
        # Before: OSError from the recorder's callback escaped spin_once; joint_states stopped.
        assert _spin_until(ex, lambda: node.recorder_status()["state"] == "failed", 90.0), \
            node.recorder_status()
        status = node.recorder_status()
        assert "No space left on device" in status["error"]
        at_failure = len(got)
        assert _spin_until(ex, lambda: len(got) >= at_failure + 500 and errors, 30.0)
        assert "No space left on device" in errors[-1].message
        assert node.recorder_status()["dropped"] > 0
    finally:
        node.close()
        node.destroy_node()
        probe.destroy_node()
    recorded = node.recorder.counts
    by_mcap, by_rosbags, counts = read_all(bag)
    assert counts == {t: n for t, n in recorded.items()}
    assert len(by_mcap) == len(by_rosbags) == sum(recorded.values())
    assert recorded["/joint_states"] > 1000


@pytest.mark.parametrize("command", ["validate", "replay"])
def test_offline_outputs_on_a_full_disk(tiny_fs, capsys, command):
    out = tiny_fs / "out"
    fill(tiny_fs, 150 * 1024)  # room for a file or two, not for every plot
    extra = ["--exact-steps", "2"] if command == "validate" else []
    # Before (validate): a PIL traceback and a partial PNG.
    code = main([command, "--out", str(out), *extra] +
                ([] if command == "validate" else [str(Path(__file__).parents[1] / "bags" /
                                                       "reference")]))
    _, err = capsys.readouterr()
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "No space left on device" in lines[0], err
    assert "Traceback" not in err
    from PIL import Image

    # (replay/validate build --out in a hidden sibling: a failed run leaves neither)
    assert not [p for p in tiny_fs.iterdir() if ".sm-stage-" in p.name]
    for p in out.iterdir() if out.exists() else []:
        assert not p.name.endswith(".part"), p
        if p.suffix == ".png":
            with Image.open(p) as im:
                im.load()  # a whole image, never a partial one
