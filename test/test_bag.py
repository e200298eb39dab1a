"""singularity_monitor.data.bag against independent readers (rosbags, mcap's own reader) and rclpy's
serialiser; truncation and SIGKILL crash safety. Real files, no mocks."""
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped
from mcap.reader import make_reader
from mcap_chunks import chunk_table
from mcap_ros2.decoder import DecoderFactory
from rclpy.serialization import serialize_message
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, Float64MultiArray, MultiArrayDimension, String

from singularity_monitor.data.bag import (
    BagError,
    BagReader,
    BagWriter,
    encode,
    message_definition,
    normalize_qos,
    qos_profiles_yaml,
)

pytestmark = pytest.mark.ros

REPO = Path(__file__).resolve().parents[1]
JOINTS = [f"joint_{i}" for i in range(1, 8)]
TYPESTORE = get_typestore(Stores.ROS2_JAZZY)


def joint_state(i: int) -> JointState:
    m = JointState()
    m.header.stamp.sec = 1000 + i // 1000
    m.header.stamp.nanosec = (i % 1000) * 1_000_000
    m.header.frame_id = "base_link"
    m.name = JOINTS
    m.position = [0.001 * i + k for k in range(7)]
    m.velocity = [0.5 * k for k in range(7)]
    # Filled on purpose: rclpy's Fast CDR aligns to 8 before an *empty* float64[] and so
    # emits up to 8 bytes more than the CDR minimum, which rosbags' strict size check rejects
    # (see test_empty_arrays_from_rclpy_decode and docs/bag_format.md).
    m.effort = [0.25] * 7
    return m


def diagnostics() -> DiagnosticArray:
    d = DiagnosticArray()
    d.header.frame_id = "monitor"
    d.status = [DiagnosticStatus(level=DiagnosticStatus.WARN, name="singularity",
                                 message="near singular", hardware_id="arm",
                                 values=[KeyValue(key="lambda_min", value="0.0123")])]
    return d


def assert_cdr_equivalent(a: bytes, b: bytes, msg_type: str):
    """Equal CDR up to the bytes Fast CDR leaves uninitialised (alignment padding, slack at
    the end): both re-encode (zero padding) to the same canonical bytes, and every byte that
    differs from the canonical form is a zero (padding) byte there."""
    fac = DecoderFactory()

    def canon(x):
        from mcap.records import Schema
        s = Schema(id=1, name=msg_type, encoding="ros2msg",
                   data=message_definition(msg_type).encode())
        return encode(msg_type, fac.decoder_for("cdr", s)(x))

    ca, cb = canon(a), canon(b)
    assert ca == cb
    for x in (a, b):
        assert len(x) >= len(ca)
        assert all(x[i] == ca[i] or ca[i] == 0 for i in range(len(ca)))


# --------------------------------------------------------------------------------------------
# message definitions and CDR
# --------------------------------------------------------------------------------------------

def test_joint_state_definition_like_rosbag2():
    text = message_definition("sensor_msgs/msg/JointState")
    root = (REPO / ".venv/share/sensor_msgs/msg/JointState.msg").read_text() \
        if (REPO / ".venv/share/sensor_msgs/msg/JointState.msg").exists() else None
    sep = "\n" + "=" * 80 + "\n"
    sections = text.split(sep)
    if root is not None:
        assert sections[0] == root
    assert [s.split("\n", 1)[0] for s in sections[1:]] == [
        "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    # every section parses with rosbags' .msg parser into the type rosbags knows for Jazzy
    got = get_types_from_msg(sections[0], "sensor_msgs/msg/JointState")
    assert got["sensor_msgs/msg/JointState"] == TYPESTORE.fielddefs["sensor_msgs/msg/JointState"]
    for sec in sections[1:]:
        head, body = sec.split("\n", 1)
        name = head[len("MSG: "):]
        full = name.replace("/", "/msg/")
        assert get_types_from_msg(body, name)[full] == TYPESTORE.fielddefs[full]
    # same type set, same order as rosbags' generated ros2msg definition
    ref, _ = TYPESTORE.generate_msgdef("sensor_msgs/msg/JointState", ros_version=2)
    assert [s.split("\n", 1)[0] for s in ref.split(sep)[1:]] == \
        [s.split("\n", 1)[0] for s in sections[1:]]


def test_definitions_each_dependency_once_sorted():
    text = message_definition("diagnostic_msgs/msg/DiagnosticArray")
    heads = [line for line in text.splitlines() if line.startswith("MSG: ")]
    assert heads == ["MSG: diagnostic_msgs/DiagnosticStatus", "MSG: diagnostic_msgs/KeyValue",
                     "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]
    text = message_definition("std_msgs/msg/Float64MultiArray")
    assert [line for line in text.splitlines() if line.startswith("MSG: ")] == [
        "MSG: std_msgs/MultiArrayLayout", "MSG: std_msgs/MultiArrayDimension"]
    assert "MSG:" not in message_definition("std_msgs/String")
    assert message_definition("builtin_interfaces/msg/Time").startswith("# This message")


def test_definition_errors():
    with pytest.raises(BagError, match="no message definition"):
        message_definition("sensor_msgs/msg/NoSuchType")
    with pytest.raises(BagError, match="invalid message type"):
        message_definition("JointState")


@pytest.mark.parametrize("msg_type,msg", [
    ("sensor_msgs/msg/JointState", joint_state(12345)),
    ("sensor_msgs/msg/JointState", JointState()),
    ("std_msgs/msg/String", String(data="")),
    ("std_msgs/msg/String", String(data="<robot name='x'/>")),
    ("std_msgs/msg/Float64", Float64(data=-2.5)),
    ("std_msgs/msg/Float64MultiArray", Float64MultiArray(
        layout=Float64MultiArray().layout.__class__(
            dim=[MultiArrayDimension(label="joint", size=3, stride=3)], data_offset=0),
        data=[1.0, 2.0, 3.0])),
    ("geometry_msgs/msg/PointStamped", PointStamped()),
    ("diagnostic_msgs/msg/DiagnosticArray", diagnostics()),
])
def test_encode_matches_rclpy(msg_type, msg):
    assert_cdr_equivalent(encode(msg_type, msg), serialize_message(msg), msg_type)


def test_encode_from_dict_matches_rclpy_bytes():
    d = {"header": {"stamp": {"sec": 3, "nanosec": 4}, "frame_id": "base"},
         "name": JOINTS, "position": [0.1] * 7, "velocity": [], "effort": []}
    m = JointState()
    m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = 3, 4, "base"
    m.name, m.position = JOINTS, [0.1] * 7
    assert_cdr_equivalent(encode("sensor_msgs/JointState", d), serialize_message(m),
                          "sensor_msgs/msg/JointState")
    assert encode("std_msgs/String", {"data": "abc"}) == serialize_message(String(data="abc"))


def test_qos_yaml_like_rosbag2_jazzy():
    q = normalize_qos({"reliability": "best_effort", "durability": "transient_local",
                       "depth": 1, "deadline": 1_500_000_000})
    assert q["reliability"] == "best_effort" and q["durability"] == "transient_local"
    assert q["deadline"] == {"sec": 1, "nsec": 500_000_000}
    assert q["lifespan"] == {"sec": 9223372036, "nsec": 854775807}
    assert normalize_qos({"history": 1, "reliability": 2, "durability": 1}) == normalize_qos(
        {"history": "keep_last", "reliability": "best_effort", "durability": "transient_local"})
    text = qos_profiles_yaml([normalize_qos(None)])
    assert text.startswith("- history: keep_last\n  depth: 10\n  reliability: reliable\n")
    assert yaml.safe_load(text)[0]["liveliness_lease_duration"]["nsec"] == 854775807
    with pytest.raises(BagError):
        normalize_qos({"reliability": "sometimes"})
    with pytest.raises(BagError):
        normalize_qos({"relability": "reliable"})


# --------------------------------------------------------------------------------------------
# a bag, read back three ways
# --------------------------------------------------------------------------------------------

N_JS = 300


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags") / "demo"
    t0 = 1_700_000_000_000_000_000
    urdf = "<robot name='arm'>" + "<link name='l'/>" * 50 + "</robot>"
    raws = [serialize_message(joint_state(i)) for i in range(N_JS)]
    with BagWriter(d, chunk_size=8 * 1024) as w:
        w.add_topic("/robot_description", "std_msgs/msg/String",
                    {"durability": "transient_local", "depth": 1})
        w.add_topic("joint_states", "sensor_msgs/msg/JointState", {"depth": 1000})
        w.add_topic("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray")
        w.write("/robot_description", serialize_message(String(data=urdf)), t0)
        for i in range(N_JS):
            w.write("/joint_states", raws[i], t0 + (i + 1) * 1_000_000)
            if i % 100 == 99:
                w.write("/diagnostics", serialize_message(diagnostics()),
                        t0 + (i + 1) * 1_000_000 + 1)
        assert w.counts == {"/robot_description": 1, "/joint_states": N_JS, "/diagnostics": 3}
    return d, t0, urdf, raws


def test_layout_and_metadata(bag):
    d, t0, _, _ = bag
    assert sorted(p.name for p in d.iterdir()) == ["demo_0.mcap", "metadata.yaml"]
    info = yaml.safe_load((d / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["ros_distro"] == "jazzy" and info["custom_data"] == {}
    assert info["compression_format"] == "" and info["compression_mode"] == ""
    assert info["relative_file_paths"] == ["demo_0.mcap"]
    assert info["message_count"] == N_JS + 4
    assert info["starting_time"]["nanoseconds_since_epoch"] == t0
    assert info["duration"]["nanoseconds"] == N_JS * 1_000_000 + 1
    counts = {t["topic_metadata"]["name"]: t["message_count"]
              for t in info["topics_with_message_count"]}
    assert counts == {"/robot_description": 1, "/joint_states": N_JS, "/diagnostics": 3}
    for t in info["topics_with_message_count"]:
        md = t["topic_metadata"]
        # RIHS01 as rosbag2 Jazzy records it; rosbags computes it independently
        assert md["serialization_format"] == "cdr"
        assert md["type_description_hash"] == TYPESTORE.hash_rihs01(md["type"])
        assert set(md["offered_qos_profiles"][0]) == {
            "history", "depth", "reliability", "durability", "deadline", "lifespan",
            "liveliness", "liveliness_lease_duration", "avoid_ros_namespace_conventions"}
    (f,) = info["files"]
    assert f["path"] == "demo_0.mcap" and f["message_count"] == N_JS + 4


def test_read_with_rosbags(bag):
    d, t0, urdf, raws = bag
    info = yaml.safe_load((d / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    with Reader(d) as r:
        types = {c.topic: c.msgtype for c in r.connections}
        assert types == {"/robot_description": "std_msgs/msg/String",
                         "/joint_states": "sensor_msgs/msg/JointState",
                         "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}
        assert r.message_count == info["message_count"]
        qos = {c.topic: c.ext.offered_qos_profiles for c in r.connections}
        assert qos["/robot_description"][0].durability.name == "TRANSIENT_LOCAL"
        assert qos["/joint_states"][0].depth == 1000
        js = []
        for conn, ts, raw in r.messages():
            msg = TYPESTORE.deserialize_cdr(raw, conn.msgtype)
            if conn.topic == "/joint_states":
                js.append((ts, msg))
            elif conn.topic == "/robot_description":
                assert msg.data == urdf and ts == t0
            else:
                assert msg.status[0].values[0].key == "lambda_min"
                assert msg.status[0].level == DiagnosticStatus.WARN[0]
    assert len(js) == N_JS
    for i, (ts, msg) in enumerate(js):
        assert ts == t0 + (i + 1) * 1_000_000
        assert list(msg.name) == JOINTS
        assert list(msg.position) == joint_state(i).position.tolist()
        assert msg.header.stamp.sec == 1000 + i // 1000


def test_read_with_mcap_reader(bag):
    d, _, urdf, _ = bag
    with open(d / "demo_0.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        assert summary.statistics.message_count == N_JS + 4
        for ch in summary.channels.values():
            sch = summary.schemas[ch.schema_id]
            assert ch.message_encoding == "cdr" and sch.encoding == "ros2msg"
            assert sch.data.decode() == message_definition(sch.name)
            assert yaml.safe_load(ch.metadata["offered_qos_profiles"])[0]["history"] == "keep_last"
        n = 0
        for _schema, channel, _message, decoded in reader.iter_decoded_messages():
            if channel.topic == "/joint_states":
                assert list(decoded.position) == joint_state(n).position.tolist()
                n += 1
            elif channel.topic == "/robot_description":
                assert decoded.data == urdf
        assert n == N_JS
        assert any(m.name == "rosbag2" for m in reader.iter_metadata())


def test_read_with_bag_reader(bag):
    d, t0, urdf, raws = bag
    for path in (d, d / "demo_0.mcap"):
        r = BagReader(path)
        assert r.topics() == {"/robot_description": "std_msgs/msg/String",
                              "/joint_states": "sensor_msgs/msg/JointState",
                              "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray"}
        msgs = list(r.messages())
        assert len(msgs) == N_JS + 4
        assert [m[2] for m in msgs] == sorted(m[2] for m in msgs)
        assert r.report.truncated is False and r.report.error is None
        assert r.report.bytes_read_ok == r.report.bytes_total == (d / "demo_0.mcap").stat().st_size
        assert r.report.counts == {"/robot_description": 1, "/joint_states": N_JS,
                                   "/diagnostics": 3}
    js = list(r.messages(topics=["joint_states"]))
    assert [m[3] for m in js] == raws  # bytes exactly as written
    dec = {t: m for t, _, _, m in BagReader(d).decoded(topics=["/robot_description",
                                                               "/diagnostics"])}
    assert dec["/robot_description"].data == urdf
    assert dec["/diagnostics"].status[0].values[0].value == "0.0123"


def test_empty_arrays_from_rclpy_decode(tmp_path):
    m = JointState(name=JOINTS, position=[1.0] * 7)      # velocity, effort empty
    raw = serialize_message(m)
    assert len(raw) > len(encode("sensor_msgs/msg/JointState", m))  # Fast CDR slack
    with BagWriter(tmp_path / "b") as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        w.write("/joint_states", raw, 1)
    ((_, _, _, dec),) = BagReader(tmp_path / "b").decoded()
    assert list(dec.name) == JOINTS and list(dec.position) == [1.0] * 7 and dec.effort == []
    assert next(BagReader(tmp_path / "b").messages())[3] == raw  # stored as received


def test_log_time_order_across_chunks(tmp_path):
    # Out-of-order writes within and across chunks come back sorted.
    rnd = random.Random(3)
    times = [1_000 + 10 * i + rnd.randint(-25, 25) for i in range(2000)]
    with BagWriter(tmp_path / "b", chunk_size=2048, compression="lz4") as w:
        w.add_topic("/s", "std_msgs/msg/String")
        for i, t in enumerate(times):
            w.write("/s", encode("std_msgs/String", {"data": str(i)}), t)
    got = [m[2] for m in BagReader(tmp_path / "b").messages()]
    assert got == sorted(times)


# --------------------------------------------------------------------------------------------
# errors
# --------------------------------------------------------------------------------------------

def test_reader_errors(tmp_path):
    with pytest.raises(BagError, match="no such bag"):
        BagReader(tmp_path / "missing")
    (tmp_path / "emptydir").mkdir()
    with pytest.raises(BagError, match="no .mcap"):
        BagReader(tmp_path / "emptydir")
    (tmp_path / "x.mcap").write_bytes(b"not an mcap file at all")
    with pytest.raises(BagError, match="not an MCAP"):
        BagReader(tmp_path / "x.mcap")
    (tmp_path / "e.mcap").write_bytes(b"")
    with pytest.raises(BagError, match="empty"):
        BagReader(tmp_path / "e.mcap")


def test_writer_errors(tmp_path):
    with BagWriter(tmp_path / "b") as w:
        with pytest.raises(BagError, match="not added"):
            w.write("/nope", b"\x00\x01\x00\x00", 1)
        w.add_topic("/a", "std_msgs/msg/String")
        with pytest.raises(BagError, match="already added"):
            w.add_topic("/a", "std_msgs/msg/Float64")
    with pytest.raises(BagError, match="closed"):
        w.write("/a", b"\x00\x01\x00\x00", 1)
    with pytest.raises(BagError, match="already exists"):
        BagWriter(tmp_path / "b")
    with BagWriter(tmp_path / "b", overwrite=True) as w:
        w.add_topic("/c", "std_msgs/msg/Float64")
        w.write("/c", encode("std_msgs/msg/Float64", {"data": 1.0}), 5)
    assert BagReader(tmp_path / "b").topics() == {"/c": "std_msgs/msg/Float64"}
    with pytest.raises(BagError, match="compression"):
        BagWriter(tmp_path / "z", compression="gzip")


# --------------------------------------------------------------------------------------------
# truncation and corruption
# --------------------------------------------------------------------------------------------


def test_truncated_reads_complete_chunks(bag, tmp_path):
    src = bag[0] / "demo_0.mcap"
    data = src.read_bytes()
    chunks = chunk_table(src)
    assert len(chunks) >= 8
    rnd = random.Random(20240607)
    cuts = {int(len(data) * k / 10) for k in range(10)}
    cuts |= {rnd.randrange(0, len(data)) for _ in range(15)}
    cuts |= {end for _, end, _ in chunks[:3]} | {end - 1 for _, end, _ in chunks[:3]}
    cuts |= {1, 7, 8, 9, len(data) - 1}
    for cut in sorted(cuts):
        p = tmp_path / f"cut_{cut}.mcap"
        p.write_bytes(data[:cut])
        if cut == 0:
            with pytest.raises(BagError, match="empty"):
                BagReader(p)
            continue
        expected = sorted((m for _, end, ms in chunks if end <= cut for m in ms),
                          key=lambda m: m[1])
        r = BagReader(p)
        got = [(t, lt, d) for t, _, lt, d in r.messages()]
        assert got == expected, cut
        assert r.report.truncated is True and r.report.error
        assert r.report.messages == len(expected)
        assert r.report.bytes_total == cut and r.report.bytes_read_ok <= cut
        r.topics()  # a scan, never raises


def test_corrupt_chunk_is_skipped_and_reported(bag, tmp_path):
    """A damaged chunk in a file with an intact summary: every other chunk is read, the
    damaged one is reported with its byte range and log-time span (issue 10 item 6)."""
    src = bag[0] / "demo_0.mcap"
    data = bytearray(src.read_bytes())
    chunks = chunk_table(src)
    start, end, lost = chunks[4]
    data[(start + end) // 2] ^= 0xFF
    p = tmp_path / "bad.mcap"
    p.write_bytes(bytes(data))
    r = BagReader(p)
    got = [(t, lt, d) for t, _, lt, d in r.messages()]
    expected = sorted((m for k, (_, _, ms) in enumerate(chunks) if k != 4 for m in ms),
                      key=lambda m: m[1])
    assert got == expected
    assert not r.report.truncated and not r.report.complete
    (dmg,) = r.report.damaged
    assert (dmg["offset"], dmg["offset"] + dmg["length"]) == (start, end)
    assert (dmg["start_ns"], dmg["end_ns"]) == (min(m[1] for m in lost), max(m[1] for m in lost))
    assert "CRC" in dmg["error"] or "corrupt" in dmg["error"] or "cannot be read" in dmg["error"]
    assert sum(r.report.missing.values()) == len(lost)
    # Without the summary (cut inside the chunk after the damaged one): the damaged chunk is
    # reported (no time span: no index), the scan goes on to the end of the file.
    q = tmp_path / "bad_cut.mcap"
    q.write_bytes(bytes(data[:chunks[5][0] + 20]))
    r = BagReader(q)
    got = list(r.messages())
    assert len(got) == sum(len(ms) for _, _, ms in chunks[:4])
    assert r.report.truncated and "corrupt" in r.report.error
    (dmg,) = r.report.damaged
    assert dmg["offset"] == start and dmg["start_ns"] is None
    assert r.report.bytes_read_ok < start + (chunks[5][0] - end) + 20


# --------------------------------------------------------------------------------------------
# SIGKILL while writing
# --------------------------------------------------------------------------------------------

WRITER_SCRIPT = textwrap.dedent("""
    import sys, time
    from singularity_monitor.data.bag import BagWriter, encode
    w = BagWriter(sys.argv[1])
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState", {"depth": 1000})
    names = [f"joint_{k}" for k in range(1, 8)]
    payload = [encode("sensor_msgs/msg/JointState",
                      {"header": {"stamp": {"sec": i, "nanosec": 0}, "frame_id": "b"},
                       "name": names, "position": [float(i)] * 7}) for i in range(5000)]
    print("ready", flush=True)
    t0 = time.monotonic()
    for i in range(5000):
        w.write("/joint_states", payload[i], time.time_ns())
        delay = t0 + (i + 1) * 1e-3 - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    print("not killed", flush=True)
""")


def test_sigkill_leaves_readable_chunks(tmp_path):
    env = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    d = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, "-c", WRITER_SCRIPT, str(d)], stdout=subprocess.PIPE,
                            env=env, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        time.sleep(1.5)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL
    assert not (d / "metadata.yaml").exists()
    r = BagReader(d)  # no metadata.yaml: finds the .mcap itself
    got = list(r.decoded())
    assert r.report.truncated is True
    # ~1.5 s at 1 kHz with chunks closed every 1 s: the first chunk at least is complete
    assert len(got) >= 700, r.report
    assert r.report.chunks >= 1
    assert [m.header.stamp.sec for _, _, _, m in got] == list(range(len(got)))
    assert all(list(m.position) == [float(i)] * 7 for i, (_, _, _, m) in enumerate(got))
