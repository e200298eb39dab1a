"""replay: bags written with real rclpy-serialised messages, checked against rosbags' decoder and
Pinocchio (lambda_min) with central finite differences (margins); bad input; truncation; the
live monitor's recorded numbers in the reference bag."""
from __future__ import annotations

import csv
import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from cli_checks import bad_usage
from robots import PinArm, insert_virtual_chain, pin_lambda_min, pr2_arm_text

pytestmark = pytest.mark.slow

PR2_JOINTS = ["l_shoulder_pan_joint", "l_shoulder_lift_joint", "l_upper_arm_roll_joint",
              "l_elbow_flex_joint", "l_forearm_roll_joint", "l_wrist_flex_joint",
              "l_wrist_roll_joint"]
BASE, TIP = "torso_lift_link", "l_gripper_tool_frame"
T0 = 1_700_000_000_000_000_000
LAMBDA_0 = 0.01
REFERENCE = Path(__file__).resolve().parent.parent / "bags" / "reference"
NEEDS_REFERENCE = pytest.mark.skipif(not (REFERENCE / "metadata.yaml").is_file(),
                                     reason="no reference bag")


def _q(k: int) -> list[float]:
    s = k / 40
    return [0.4 * math.sin(s), 0.3 + 0.2 * math.cos(0.7 * s), 0.5 * math.sin(0.3 * s),
            -1.5 + 0.6 * math.sin(0.5 * s), 0.2, -0.9 + 0.5 * math.cos(0.4 * s), 0.1]


def _js(names, positions, k, stamped=True):
    from sensor_msgs.msg import JointState

    m = JointState(name=list(names), position=[float(v) for v in positions],
                   velocity=[0.0] * len(names), effort=[0.0] * len(names))
    if stamped:  # 20 ms of robot time per message, logged every 10 ms (faster than real time)
        m.header.stamp.sec = 1_700_000_000 + k // 50
        m.header.stamp.nanosec = (k % 50) * 20_000_000
    m.header.frame_id = "f" * (k % 5)
    return m


def write_bag(path: Path, n: int = 160, urdf: str | None = "default", specials: bool = True,
              names=PR2_JOINTS, chunk_size: int = 768 * 1024, stamped: bool = True,
              qfun=None) -> Path:
    """A PR2 joint_states bag. specials: a partial message, a message of another publisher, a
    NaN message, shuffled name order and an extra joint."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from singularity_monitor.data.bag import BagWriter

    w = BagWriter(path, chunk_size=chunk_size)
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    if urdf is not None:
        w.add_topic("/robot_description", "std_msgs/msg/String",
                    {"durability": "transient_local", "depth": 1})
        w.write("/robot_description",
                serialize_message(String(data=pr2_arm_text() if urdf == "default" else urdf)), T0)
    for k in range(n):
        q = (qfun or _q)(k)
        msg_names, pos = list(names), list(q)
        if specials and k % 3 == 1:
            order = [6, 2, 0, 5, 1, 4, 3]
            msg_names = [names[i] for i in order] + ["r_gripper_joint"]
            pos = [q[i] for i in order] + [0.05]
        if specials and k == 0:           # partial: configuration not complete yet
            msg_names, pos = msg_names[:3], pos[:3]
        if specials and k in (50, 51):     # another publisher: no chain joint
            msg_names, pos = ["head_pan_joint"], [0.3]
        if specials and k == 70:          # NaN: skipped, not merged
            pos = list(pos)
            pos[3] = float("nan")
        if specials and k == 90:          # partial update of two joints
            msg_names, pos = msg_names[:2], [p + 0.01 for p in pos[:2]]
        w.write("/joint_states", serialize_message(_js(msg_names, pos, k, stamped)),
                T0 + k * 10_000_000)
    w.close()
    return path


def rosbags_ticks(path: Path, names=PR2_JOINTS):
    """Independent decode (rosbags) + merge by name: [(stamp_ns, log_ns, q)], nonfinite count."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    state: dict[str, float] = {}
    ticks, nonfinite = [], 0
    with Reader(path) as r:
        conns = [c for c in r.connections if c.topic == "/joint_states"]
        for conn, log_ns, raw in r.messages(connections=conns):
            m = ts.deserialize_cdr(raw, conn.msgtype)
            vals = {n: float(p) for n, p in zip(m.name, m.position) if n in names}
            if not vals:
                continue
            if not all(math.isfinite(v) for v in vals.values()):
                nonfinite += 1
                continue
            state.update(vals)
            if len(state) == len(names):
                ticks.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec, log_ns,
                              np.array([state[n] for n in names])))
    return ticks, nonfinite


def read_table(path: Path) -> tuple[list[str], np.ndarray]:
    """(header, float table) of margins.parquet (read with pyarrow) or margins.csv (Python's
    csv and float()); stamp_ns and log_time_ns are also in read_stamps (exact ints)."""
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        t = pq.read_table(path)
        return t.column_names, np.column_stack([c.to_numpy().astype(float) for c in t.columns])
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return rows[0], np.array([[float(v) for v in r] for r in rows[1:]])


def read_stamps(path: Path) -> np.ndarray:
    if path.suffix == ".parquet":
        import pyarrow.parquet as pq

        t = pq.read_table(path, columns=["stamp_ns", "log_time_ns"])
        return np.column_stack([c.to_numpy() for c in t.columns]).astype(np.int64)
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    return np.array([[int(r[0]), int(r[1])] for r in rows[1:]], dtype=np.int64)


@pytest.fixture(scope="module")
def pin_arm():
    return PinArm(pr2_arm_text(), BASE, TIP, PR2_JOINTS)


def fd_margins(lam_fn, x: np.ndarray, coords, h=1e-6) -> tuple[float, np.ndarray, np.ndarray]:
    lam = lam_fn(x)
    d = []
    for c in coords:
        e = np.zeros_like(x)
        e[c] = h
        d.append((lam_fn(x + e) - lam_fn(x - e)) / (2 * h))
    d = np.array(d)
    with np.errstate(divide="ignore"):
        margin = np.where(lam < LAMBDA_0, 0.0, np.abs((LAMBDA_0 - lam) / np.abs(d)))
    return lam, d, margin


def test_decoder_matches_rosbags(rng):
    from rclpy.serialization import serialize_message
    from rosbags.typesys import Stores, get_typestore

    from singularity_monitor.data.joint_state_cdr import NameCache, decode_joint_state

    ts = get_typestore(Stores.ROS2_JAZZY)
    cache = NameCache()
    for k in range(60):
        # empty arrays: rosbags rejects rclpy padding (docs/bag_format.md)
        n = int(rng.integers(1, 9))
        names = [("j" * int(rng.integers(1, 7))) + str(i) for i in range(n)]
        pos = rng.standard_normal(n)
        raw = serialize_message(_js(names, pos, k))
        ref = ts.deserialize_cdr(raw, "sensor_msgs/msg/JointState")
        for c in (cache, None):
            stamp, got_names, got_pos = decode_joint_state(raw, c)
            assert stamp == ref.header.stamp.sec * 10**9 + ref.header.stamp.nanosec
            assert list(got_names) == list(ref.name)
            np.testing.assert_array_equal(got_pos, ref.position)


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    from singularity_monitor.commands.main import main

    d = tmp_path_factory.mktemp("replay")
    bag = write_bag(d / "bag")
    assert main(["replay", str(bag), "--out", str(d / "out"), "--plot-location",
                 "l_upper_arm_roll_joint"]) == 0
    return bag, d / "out"


def test_replay_matches_pinocchio_and_fd(replayed, pin_arm):
    bag, out = replayed
    header, data = read_table(out / "margins.parquet")
    ticks, nonfinite = rosbags_ticks(bag)
    assert len(data) == len(ticks)
    col = {c: i for i, c in enumerate(header)}
    stamps = read_stamps(out / "margins.parquet")
    np.testing.assert_array_equal(stamps[:, 0], [t[0] for t in ticks])
    np.testing.assert_array_equal(stamps[:, 1], [t[1] for t in ticks])
    rows = [0, 1, 2, 3, 4, 5]

    def lam_joint(q):
        return pin_lambda_min(pin_arm, q, "spatial", rows)

    for k in (0, 17, 48, 49, 88, 89, len(ticks) - 1):
        q = ticks[k][2]
        lam, d, margin = fd_margins(lam_joint, q, range(7))
        assert data[k, col["lambda_min"]] == pytest.approx(lam, rel=1e-7, abs=1e-12)
        for j, name in enumerate(PR2_JOINTS):
            assert data[k, col[f"dlambda/{name}"]] == pytest.approx(d[j], rel=1e-4, abs=1e-7)
            if abs(d[j]) > 1e-4:
                assert data[k, col[f"margin/{name}"]] == pytest.approx(margin[j], rel=1e-4)

    # geometry errors after l_upper_arm_roll_joint: Pinocchio on a URDF with the virtual chain
    text, tip, vn = insert_virtual_chain(pr2_arm_text(), "l_upper_arm_roll_link", TIP)
    names = PR2_JOINTS[:3] + vn + PR2_JOINTS[3:]
    arm_v = PinArm(text, BASE, tip, names)
    real = [i for i, n in enumerate(names) if not n.startswith("virt_")]

    def lam_virtual(x):
        return pin_lambda_min(arm_v, x, "spatial", rows, columns=real)

    for k in (5, 60):
        x = np.concatenate([ticks[k][2][:3], np.zeros(6), ticks[k][2][3:]])
        lam, d, margin = fd_margins(lam_virtual, x, range(3, 9))
        for a, axis in enumerate(("tx", "ty", "tz", "rx", "ry", "rz")):
            key = f"l_upper_arm_roll_joint/{axis}"
            assert data[k, col[f"dlambda/{key}"]] == pytest.approx(d[a], rel=1e-4, abs=1e-7)
            if abs(d[a]) > 1e-4:
                assert data[k, col[f"margin/{key}"]] == pytest.approx(margin[a], rel=1e-4)


def test_summary_fields(replayed, pin_arm):
    bag, out = replayed
    s = json.loads((out / "summary.json").read_text())
    ticks, nonfinite = rosbags_ticks(bag)
    assert s["ticks"] == len(ticks) and s["messages"] == 160
    assert s["skipped"]["nonfinite_ticks"] == nonfinite == 1
    assert s["skipped"]["no_chain_joint"] == 2 and s["skipped"]["before_complete"] == 1
    assert s["ignored_joints"] == ["head_pan_joint", "r_gripper_joint"]
    assert s["urdf_source"].startswith("/robot_description") and s["read"]["truncated"] is False
    lams = np.array([pin_lambda_min(pin_arm, t[2], "spatial", list(range(6))) for t in ticks])
    k = int(np.argmin(lams))
    assert s["lambda_min"]["min"] == pytest.approx(lams[k], rel=1e-7)
    assert s["lambda_min"]["tick"] == k and s["lambda_min"]["stamp_ns"] == ticks[k][0]
    # t is on the robot's clock (header stamps), not the recorder's
    assert s["time_base"] == "header.stamp"
    assert s["lambda_min"]["t"] == pytest.approx((ticks[k][0] - ticks[0][0]) * 1e-9)
    # bottleneck joint from FD margins over every tick
    fd = np.array([fd_margins(lambda q: pin_lambda_min(pin_arm, q, "spatial", list(range(6))),
                              t[2], range(6))[2] for t in ticks])
    kk, jj = np.unravel_index(np.argmin(fd), fd.shape)
    assert s["bottleneck_joint"]["name"] == PR2_JOINTS[jj]
    assert s["bottleneck_joint"]["margin"] == pytest.approx(fd[kk, jj], rel=1e-4)
    assert s["joints"]["l_wrist_roll_joint"]["min_margin"] is None  # lambda'_7 = 0 (spatial J)
    assert len(s["virtual_joints"]) == 6 * 8 and s["bottleneck_virtual_joint"]["name"]


def test_plots_exist_and_are_not_blank(replayed):
    import matplotlib.image as mpimg

    _, out = replayed
    s = json.loads((out / "summary.json").read_text())
    pngs = [f for f in s["files"] if f.endswith(".png")]
    assert {"lambda_min.png", "joint_dlambda.png", "joint_margins.png",
            "geometry_l_upper_arm_roll_joint.png"} <= set(pngs)
    for f in pngs:
        img = mpimg.imread(out / f)
        assert img.shape[0] > 300 and img.shape[1] > 600
        assert img[..., :3].std() > 0.05, f  # not a blank canvas
        assert len(np.unique(img[..., :3].reshape(-1, 3), axis=0)) > 50, f


def test_truncated_bag_replayed_to_last_complete_chunk(tmp_path):
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader

    from singularity_monitor.commands.main import main

    bag = write_bag(tmp_path / "bag", n=400, specials=False, chunk_size=4096)
    mcap = next(bag.glob("*.mcap"))
    data = mcap.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[:int(len(data) * 0.6)])
    # independent count: mcap's own stream reader up to where it fails
    channels, count = {}, 0
    try:
        with open(cut, "rb") as f:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Message) and channels.get(rec.channel_id) == "/joint_states":
                    count += 1
    except (McapError, EOFError, ValueError, Exception):  # noqa: BLE001 - stops at the cut
        pass
    assert 0 < count < 400
    assert main(["replay", str(cut), "--out", str(tmp_path / "out"), "--no-plots"]) == 0
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert s["read"]["truncated"] is True
    assert s["ticks"] == count
    size = int(len(data) * 0.6)
    assert s["read"]["bytes_total"] == size
    assert s["read"]["bytes_missing"] == size - s["read"]["bytes_read"] > 0
    assert any("truncated" in n for n in s["notes"])
    # cut in place inside the bag directory: metadata.yaml says how many messages are missing
    mcap.write_bytes(data[:size])
    assert main(["replay", str(bag), "--out", str(tmp_path / "out2"), "--no-plots"]) == 0
    s = json.loads((tmp_path / "out2" / "summary.json").read_text())
    assert s["ticks"] == count and s["read"]["joint_states_missing"] == 400 - count
    assert any(f"{400 - count} of 400" in n for n in s["notes"])


def test_bad_input(tmp_path, capsys):
    from singularity_monitor.data.bag import BagWriter

    out = str(tmp_path / "out")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all" * 10)
    assert "not an MCAP" in bad_usage(capsys, ["replay", str(junk), "--out", out])
    assert "no such bag" in bad_usage(capsys, ["replay", str(tmp_path / "missing"), "--out", out])

    empty = BagWriter(tmp_path / "empty")
    empty.close()
    assert "JointState" in bad_usage(capsys, ["replay", str(tmp_path / "empty"), "--out", out])

    nourdf = write_bag(tmp_path / "nourdf", n=5, urdf=None)
    assert "--urdf" in bad_usage(capsys, ["replay", str(nourdf), "--out", out])

    other = write_bag(tmp_path / "other", n=5, specials=False,
                      names=[f"joint{i}" for i in range(7)])
    err = bad_usage(capsys, ["replay", str(other), "--out", out])
    assert "names none of the chain's joints" in err and "joint0" in err

    partial = write_bag(tmp_path / "partial", n=5, specials=False, names=PR2_JOINTS[:6] + ["x"])
    assert "l_wrist_roll_joint" in bad_usage(capsys, ["replay", str(partial), "--out", out])

    good = write_bag(tmp_path / "good", n=5, specials=False)
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert "cannot write" in bad_usage(capsys, ["replay", str(good), "--out", str(blocker / "o")])

    err = bad_usage(capsys, ["replay", str(good), "--out", out, "--urdf", str(junk), "--base", "a",
                             "--tip", "b"])
    assert "Traceback" not in err
    # a bag from another robot needs --base/--tip
    robot = write_bag(tmp_path / "robot", n=3, specials=False,
                      urdf=pr2_arm_text().replace('name="pr2_left_arm"', 'name="other"'))
    assert "--base and --tip" in bad_usage(capsys, ["replay", str(robot), "--out", out])


def test_single_mcap_and_urdf_option(tmp_path):
    from singularity_monitor import resources
    from singularity_monitor.commands.main import main

    bag = write_bag(tmp_path / "bag", n=20, urdf=None, specials=False)
    single = tmp_path / "one.mcap"
    shutil.copy(next(bag.glob("*.mcap")), single)
    assert main(["replay", str(single), "--out", str(tmp_path / "o"), "--no-plots",
                 "--urdf", str(resources.pr2_urdf()), "--base", BASE, "--tip", TIP,
                 "--locations", "none"]) == 0
    header, data = read_table(tmp_path / "o" / "margins.parquet")
    # stamp, log time, t, lambda_min, repeated, certified_scale, box_outcome, then dlambda,
    # margin and certified per joint
    assert data.shape == (20, 7 + 3 * 7) and not any("/tx" in h for h in header)


def test_parquet_is_typed_with_units_and_config_and_agrees_with_csv(replayed, tmp_path):
    """margins.parquet: int64 time columns, float64 for the rest, each column's unit (field
    metadata and the schema's units map), the run's configuration, zstd; and the same numbers
    as --csv's margins.csv (to its 10 significant digits), read with pyarrow and csv."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from singularity_monitor.commands.main import main

    bag, out = replayed
    schema = pq.read_schema(out / "margins.parquet")
    assert schema.field("stamp_ns").type == pa.int64() == schema.field("log_time_ns").type
    assert all(f.type == pa.float64() for f in schema if f.name not in ("stamp_ns",
                                                                         "log_time_ns"))
    units = json.loads(schema.metadata[b"singularity_monitor.units"])
    config = json.loads(schema.metadata[b"singularity_monitor.config"])
    assert units["t"] == "s" and units["margin/l_elbow_flex_joint"] == "rad"
    assert units["margin/l_elbow_flex_joint/tz"] == "m" and units["dlambda/base/tx"] == "1/m"
    assert schema.field("margin/base/tx").metadata[b"unit"] == b"m"
    assert config["robot"] == "pr2_left_arm" and config["lambda_0"] == LAMBDA_0
    assert config["base_link"] == BASE and config["time_base"] == "header.stamp"
    meta = pq.ParquetFile(out / "margins.parquet").metadata
    assert meta.row_group(0).column(5).compression == "ZSTD"
    assert main(["replay", str(bag), "--out", str(tmp_path / "csv"), "--no-plots", "--csv",
                 "--plot-location", "l_upper_arm_roll_joint"]) == 0
    assert not (tmp_path / "csv" / "margins.parquet").exists()
    h1, d1 = read_table(out / "margins.parquet")
    h2, d2 = read_table(tmp_path / "csv" / "margins.csv")
    assert h1 == h2 and list(units) == h1
    np.testing.assert_allclose(d2, d1, rtol=5e-10, atol=0)
    np.testing.assert_array_equal(read_stamps(out / "margins.parquet"),
                                  read_stamps(tmp_path / "csv" / "margins.csv"))
    s1 = json.loads((out / "summary.json").read_text())
    s2 = json.loads((tmp_path / "csv" / "summary.json").read_text())
    f1, f2 = s1.pop("files"), s2.pop("files")
    assert f1[:2] == ["margins.parquet", "summary.json"]
    assert f2[:2] == ["margins.csv", "summary.json"]
    s1.pop("plot_decimation"), s2.pop("plot_decimation")
    assert s1 == s2


def test_parquet_config_holds_every_setting(tmp_path):
    """The configuration stored with margins.parquet names every setting a recorded monitor
    configuration carries (run_config.KEYS): before, length_scale, the three uncertainties
    and translation_range were missing, so the table did not say how it was computed."""
    import pyarrow.parquet as pq

    from singularity_monitor.commands.main import main
    from singularity_monitor.data.run_config import KEYS

    bag = write_bag(tmp_path / "bag", n=40, specials=False)
    joint = [0.001, 0.002, 0.003, 0.004, 0.005, 0.006, 0.007]
    assert main(["replay", str(bag), "--out", str(tmp_path / "o"), "--no-plots",
                 "--length-scale", "0.7", "--joint-uncertainty", ",".join(map(str, joint)),
                 "--translation-uncertainty", "0.003", "--rotation-uncertainty", "0.004",
                 "--translation-range", "0.5", "--locations", "base",
                 "--reference", "end_effector"]) == 0
    config = json.loads(pq.read_schema(tmp_path / "o" / "margins.parquet")
                        .metadata[b"singularity_monitor.config"])
    assert set(KEYS) <= set(config)
    assert config["length_scale"] == 0.7 and config["joint_uncertainty"] == joint
    assert config["translation_uncertainty"] == 0.003
    assert config["rotation_uncertainty"] == 0.004 and config["translation_range"] == 0.5
    assert config["locations"] == ["base"] and config["reference"] == "end_effector"
    assert config["rows"] == "full" and config["lambda_0"] == LAMBDA_0
    assert (config["base_link"], config["tip_link"]) == (BASE, TIP)


def match_margin_messages(msgs, data, col, by_stamp, rel: float) -> list[int]:
    """Compare per-tick margin messages (JointState: name, position = margin, velocity =
    dlambda) with replay's CSV rows found by the source stamp; the matched row of each."""
    rows = []
    for m in msgs:
        k = by_stamp.get(m.header.stamp.sec * 10**9 + m.header.stamp.nanosec)
        assert k is not None, "a per-tick message whose stamp is no replayed tick"
        rows.append(k)
        for name, margin, d in zip(m.name, m.position, m.velocity):
            assert data[k, col[f"dlambda/{name}"]] == pytest.approx(d, rel=rel, abs=1e-12)
            ours = data[k, col[f"margin/{name}"]]
            assert (math.isinf(ours) and math.isinf(margin)) or \
                ours == pytest.approx(margin, rel=rel, abs=1e-12)
    return rows


@NEEDS_REFERENCE
def test_reference_bag_matches_live_monitor_tick_for_tick(tmp_path):
    """The monitor's per-tick topics recorded in the reference bag (read with rosbags) against
    replay's CSV, matched by the source joint_states stamp."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from singularity_monitor.commands.main import main

    assert main(["replay", str(REFERENCE), "--out", str(tmp_path), "--no-plots"]) == 0
    header, data = read_table(tmp_path / "margins.parquet")
    col = {c: i for i, c in enumerate(header)}
    by_stamp = {int(s): i for i, s in enumerate(read_stamps(tmp_path / "margins.parquet")[:, 0])}
    ts = get_typestore(Stores.ROS2_JAZZY)
    lam, joint, geom = [], [], []
    with Reader(REFERENCE) as r:
        for conn, _t, raw in r.messages():
            if conn.topic.endswith("/lambda_min"):
                lam.append(ts.deserialize_cdr(raw, conn.msgtype).data)
            elif conn.topic.endswith("/joint_margins"):
                joint.append(ts.deserialize_cdr(raw, conn.msgtype))
            elif conn.topic.endswith("/geometry_margins"):
                geom.append(ts.deserialize_cdr(raw, conn.msgtype))
    assert joint and geom and lam
    rows = match_margin_messages(joint, data, col, by_stamp, rel=1e-8)
    assert len(rows) == len(joint) == len(data)  # the demo's monitor ticked on every message
    assert len(match_margin_messages(geom, data, col, by_stamp, rel=1e-8)) == len(geom)
    assert len(lam) == len(joint)  # Float64 has no stamp: same order as joint_margins
    np.testing.assert_allclose(data[rows, col["lambda_min"]], lam, rtol=1e-8, atol=1e-12)


@NEEDS_REFERENCE
def test_reference_bag_diagnostics_agree_with_replay(tmp_path):
    """Every /diagnostics array the live monitor recorded: its latest-tick values are replay's
    row for that tick (found by lambda_min), window_min is a replayed lambda_min no smaller than
    the trajectory's minimum, and the windows' tick counts add up to at most every tick."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from singularity_monitor.commands.main import main

    assert main(["replay", str(REFERENCE), "--out", str(tmp_path), "--no-plots"]) == 0
    header, data = read_table(tmp_path / "margins.parquet")
    col = {c: i for i, c in enumerate(header)}
    lam = data[:, col["lambda_min"]]
    ts = get_typestore(Stores.ROS2_JAZZY)
    arrays = []
    with Reader(REFERENCE) as r:
        conns = [c for c in r.connections if c.topic == "/diagnostics"]
        for conn, _t, raw in r.messages(connections=conns):
            arrays.append(ts.deserialize_cdr(raw, conn.msgtype))
    assert arrays
    checked, ticks = 0, 0
    for arr in arrays:
        st = {s.name.split(": ", 1)[1]: {kv.key: kv.value for kv in s.values} for s in arr.status}
        ticks += int(st["lambda_min"]["ticks"])
        if st["lambda_min"]["ticks"] == "0":
            continue
        latest = float(st["lambda_min"]["lambda_min"])
        k = int(np.argmin(np.abs(lam - latest)))
        assert lam[k] == pytest.approx(latest, rel=1e-9)
        window_min = float(st["lambda_min"]["window_min"])
        assert np.isclose(lam, window_min, rtol=1e-9).any() and window_min >= lam.min() * (1 - 1e-9)
        for task in ("joint margins", "geometry margins"):
            for key, value in st[task].items():
                ours = data[k, col[key if key.startswith("dlambda/") else f"margin/{key}"]]
                v = float(value)
                assert (math.isinf(ours) and math.isinf(v)) or \
                    ours == pytest.approx(v, rel=1e-8, abs=1e-12), (task, key)
        checked += 1
    assert checked >= 1 and ticks <= len(lam)


def test_fastcsv_round_trip(rng):
    """margins.csv text read back by Python's float()/int() (independent parser)."""
    from singularity_monitor.data.fastcsv import format_rows

    f = rng.standard_normal((500, 40)) * 10.0 ** rng.integers(-15, 15, (500, 40))
    f[0, :8] = [np.inf, -np.inf, np.nan, 0.0, 1.0, 1e10, 1e-5, 123456789.0]
    f[1, :3] = [5e-324, 1.7976931348623157e308, 0.1]
    ints = rng.integers(-2**62, 2**62, (500, 2))
    lines = format_rows(ints, f).decode().splitlines()
    assert len(lines) == 500
    for line, irow, frow in zip(lines, ints, f):
        parts = line.split(",")
        assert [int(v) for v in parts[:2]] == irow.tolist()
        got = np.array([float(v) for v in parts[2:]])
        same = np.isclose(got, frow, rtol=5e-10, atol=0) | (np.isnan(got) & np.isnan(frow))
        assert same.all(), (line, frow[~same])
    assert lines[0].split(",")[2:10] == ["inf", "-inf", "nan", "0", "1", "1e+10", "0.00001",
                                         "123456789"]


def test_robot_description_recorded_after_joint_states(tmp_path):
    """joint_states before the (late) robot_description are held back, not lost."""
    from rclpy.serialization import serialize_message
    from std_msgs.msg import String

    from singularity_monitor.commands.main import main
    from singularity_monitor.data.bag import BagWriter

    w = BagWriter(tmp_path / "late")
    w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
    w.add_topic("/robot_description", "std_msgs/msg/String")
    for k in range(30):
        if k == 20:
            w.write("/robot_description", serialize_message(String(data=pr2_arm_text())),
                    T0 + k * 10_000_000 - 1)
        w.write("/joint_states", serialize_message(_js(PR2_JOINTS, _q(k), k)),
                T0 + k * 10_000_000)
    w.close()
    assert main(["replay", str(tmp_path / "late"), "--out", str(tmp_path / "o"),
                 "--no-plots"]) == 0
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["ticks"] == 30 and s["messages"] == 30
    assert read_stamps(tmp_path / "o" / "margins.parquet")[0, 1] == T0


def test_unstamped_joint_states_use_log_time(tmp_path):
    from singularity_monitor.commands.main import main

    bag = write_bag(tmp_path / "bag", n=40, specials=False, stamped=False)
    assert main(["replay", str(bag), "--out", str(tmp_path / "out"), "--no-plots"]) == 0
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    ticks, _ = rosbags_ticks(bag)
    assert s["time_base"] == "log_time" and all(t[0] == 0 for t in ticks)
    k = s["lambda_min"]["tick"]
    assert s["lambda_min"]["t"] == pytest.approx((ticks[k][1] - ticks[0][1]) * 1e-9)
    assert s["duration_s"] == pytest.approx((ticks[-1][1] - ticks[0][1]) * 1e-9)


def test_bottleneck_is_sought_outside_the_singular_region(tmp_path, pin_arm):
    """A trajectory that dips into D: margins are 0 there, so the summary's smallest margins
    (and the bottleneck) come from the ticks outside it; both sides computed with Pinocchio."""
    from singularity_monitor.commands.main import main

    def q_dip(k):  # the elbow opens towards the straight-arm singularity and back
        q = _q(k)
        q[3] = -0.6 - 0.5 * (1 + math.cos(k / 15)) / 2
        return q

    bag = write_bag(tmp_path / "bag", n=120, specials=False, qfun=q_dip)
    assert main(["replay", str(bag), "--out", str(tmp_path / "out"), "--no-plots",
                 "--locations", "none"]) == 0
    s = json.loads((tmp_path / "out" / "summary.json").read_text())
    ticks, _ = rosbags_ticks(bag)
    lam_fn = lambda q: pin_lambda_min(pin_arm, q, "spatial", list(range(6)))
    lams = np.array([lam_fn(t[2]) for t in ticks])
    inside = lams < LAMBDA_0
    assert 0 < inside.sum() < len(ticks)  # the test trajectory does dip into D
    assert s["lambda_min"]["singular_ticks"] == int(inside.sum())
    fd = np.array([fd_margins(lam_fn, t[2], range(6))[2] for t, ins in zip(ticks, inside)
                   if not ins])
    kk, jj = np.unravel_index(np.argmin(fd), fd.shape)
    assert s["bottleneck_joint"]["name"] == PR2_JOINTS[jj]
    assert s["bottleneck_joint"]["margin"] == pytest.approx(fd[kk, jj], rel=1e-4)
    assert s["bottleneck_joint"]["margin"] > 0
