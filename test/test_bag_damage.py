"""Issue 10 items 5, 6 and 7 (and issue 11 item 7): a damaged, hostile or foreign bag.

* one damaged byte no longer drops a chunk silently: a chunk whose header is damaged is read
  through the summary's chunk index, one whose body is damaged is reported (summary.json,
  stderr) and ``--strict`` exits 1; the ticks read are exactly the messages the ``mcap``
  library reads from the intact chunks, each with the undamaged bag's numbers;
* metadata.yaml is untrusted: paths must stay in the bag directory, counts are checked
  against the MCAP summary (a .db3 bag's against its rows), aliases/anchors and oversize
  files are refused;
* special files (FIFO, /dev/zero) are refused without blocking;
* a rosbag2 SQLite3 (.db3) bag replays like its MCAP original;

Real files: the committed reference bag, copies of it with bytes changed, rosbags' writer.
Commands run in-process through commands.main.main, or as subprocesses where a hang is the
old failure."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pace
import pytest
import yaml
from cli_checks import one_line
from mcap.reader import make_reader
from mcap_chunks import chunk_table
from paths import REPO

from singularity_monitor.commands.main import main

pytestmark = pytest.mark.ros

REF = REPO / "bags" / "reference"
REF_MCAP = REF / "reference_0.mcap"
JS = "/joint_states"


CHUNKS = chunk_table(REF_MCAP)
with open(REF_MCAP, "rb") as _f:
    _summary = make_reader(_f).get_summary()
    TYPES = {c.topic: _summary.schemas[c.schema_id].name for c in _summary.channels.values()}


def damaged_bag(tmp_path: Path, name: str, edit) -> Path:
    """A copy of the reference bag directory whose .mcap went through ``edit(bytearray)``."""
    d = tmp_path / name
    d.mkdir()
    data = bytearray(REF_MCAP.read_bytes())
    edit(data)
    (d / "reference_0.mcap").write_bytes(bytes(data))
    shutil.copy(REF / "metadata.yaml", d / "metadata.yaml")
    return d


def run(capsys, *args) -> tuple[int, str, str]:
    code = main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def margins(out: Path) -> dict[int, dict]:
    """margins.parquet rows (read with pyarrow) by stamp_ns."""
    import pyarrow.parquet as pq

    return {int(r["stamp_ns"]): r for r in pq.read_table(out / "margins.parquet").to_pylist()}


@pytest.fixture(scope="module")
def intact(tmp_path_factory):
    out = tmp_path_factory.mktemp("intact") / "out"
    assert main(["replay", str(REF), "--out", str(out), "--no-plots"]) == 0
    return margins(out)


def test_flipped_chunk_opcode_is_read_through_the_index(tmp_path, capsys, intact):
    # Before: replay exited 0 with 938 of 1200 ticks, truncated false, no note.
    start = CHUNKS[2][0]
    assert start == 443776
    bag = damaged_bag(tmp_path, "opcode", lambda d: d.__setitem__(start, d[start] ^ 0x40))
    code, out, err = run(capsys, "replay", bag, "--out", tmp_path / "o", "--no-plots", "--strict")
    assert code == 0, err  # nothing is missing: --strict has nothing to complain about
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["ticks"] == 1200 and s["read"]["chunks_recovered"] == 1
    assert s["read"]["chunks_damaged"] == 0 and s["read"]["complete"]
    assert any("recovered" in n and str(start) in n for n in s["notes"])
    assert "warning: recovered" in err
    assert margins(tmp_path / "o") == intact


def test_corrupt_chunk_length_is_read_through_the_index(tmp_path, capsys, intact):
    start = CHUNKS[1][0]
    bag = damaged_bag(tmp_path, "length", lambda d: d.__setitem__(start + 3, d[start + 3] ^ 0x08))
    code, _, err = run(capsys, "replay", bag, "--out", tmp_path / "o", "--no-plots")
    assert code == 0, err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["ticks"] == 1200 and s["read"]["chunks_recovered"] == 1
    assert margins(tmp_path / "o") == intact


def test_damaged_chunk_body_is_reported_and_strict_fails(tmp_path, capsys, intact):
    start, end, msgs = CHUNKS[2]
    bag = damaged_bag(tmp_path, "body", lambda d: d.__setitem__(start + 5000, d[start + 5000] ^ 1))
    lost = [lt for t, lt, _ in msgs if t == JS]
    readable = sorted(lt for s0, e0, ms in CHUNKS if s0 != start for t, lt, _ in ms if t == JS)
    code, _, err = run(capsys, "replay", bag, "--out", tmp_path / "o", "--no-plots")
    assert code == 0, err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    # exactly the messages of the intact chunks (the mcap library's view), none of chunk 2's
    assert s["ticks"] == len(readable) == 1200 - len(lost)
    assert s["read"]["truncated"] is False and s["read"]["complete"] is False
    (dmg,) = s["read"]["damaged"]
    assert (dmg["offset"], dmg["offset"] + dmg["length"]) == (start, end)
    assert "CRC" in dmg["error"]
    assert s["read"]["joint_states_missing"] == len(lost)
    assert s["read"]["messages_missing"][JS] == len(lost)
    assert any(n.startswith("damaged chunk not read") for n in s["notes"])
    assert "warning: damaged chunk not read" in err
    # every tick has the undamaged bag's numbers, for the same message
    got = margins(tmp_path / "o")
    log_times = {int(r["log_time_ns"]) for r in got.values()}
    assert log_times == set(readable)
    assert all(got[k] == intact[k] for k in got)
    code, _, err = run(capsys, "replay", bag, "--out", tmp_path / "o2", "--no-plots", "--strict")
    assert code == 1 and "--strict" in err
    code, _, err = run(capsys, "validate", bag, "--out", tmp_path / "v", "--no-plots",
                       "--exact-steps", "2", "--strict")
    assert code == 1 and "warning: damaged chunk" in err


def test_truncated_bag_under_strict_exits_1(tmp_path, capsys):
    d = tmp_path / "cut"
    d.mkdir()
    (d / "cut_0.mcap").write_bytes(REF_MCAP.read_bytes()[:CHUNKS[3][1] + 10])
    code, _, err = run(capsys, "replay", d, "--out", tmp_path / "o", "--no-plots")
    assert code == 0 and "warning: the bag is truncated" in err
    # one text: the warning is summary.json's note (before: two wordings of it)
    warning = next(line for line in err.splitlines() if "the bag is truncated" in line)
    notes = json.loads((tmp_path / "o" / "summary.json").read_text())["notes"]
    assert warning.removeprefix("warning: ") in notes
    code, _, _ = run(capsys, "replay", d, "--out", tmp_path / "o", "--no-plots", "--strict")
    assert code == 1


# ---------------------------------------------------------------------------------------------
# metadata.yaml


def bag_with_metadata(tmp_path: Path, name: str, text: str) -> Path:
    d = tmp_path / name
    d.mkdir()
    shutil.copy(REF_MCAP, d / "reference_0.mcap")
    (d / "metadata.yaml").write_text(text)
    return d


def ref_info() -> dict:
    return yaml.safe_load((REF / "metadata.yaml").read_text())


def test_metadata_paths_must_stay_inside_the_bag(tmp_path, capsys):
    # Before: replay read ../other/other_0.mcap, exit 0, no warning.
    other = tmp_path / "other"
    other.mkdir()
    shutil.copy(REF_MCAP, other / "other_0.mcap")
    for rel in ("../other/other_0.mcap", str(other / "other_0.mcap")):
        info = ref_info()
        info["rosbag2_bagfile_information"]["relative_file_paths"] = [rel]
        bag = bag_with_metadata(tmp_path, f"escape{len(rel)}", yaml.safe_dump(info))
        code, _, err = run(capsys, "replay", bag, "--out", tmp_path / "o", "--no-plots")
        one_line(code, err, "not a file inside the bag directory")
    link = tmp_path / "linked"
    link.mkdir()
    os.symlink(other / "other_0.mcap", link / "linked_0.mcap")
    info = ref_info()
    info["rosbag2_bagfile_information"]["relative_file_paths"] = ["linked_0.mcap"]
    (link / "metadata.yaml").write_text(yaml.safe_dump(info))
    code, _, err = run(capsys, "replay", link, "--out", tmp_path / "o", "--no-plots")
    one_line(code, err, "leads outside the bag directory")


def test_inflated_metadata_counts_are_checked_against_the_data(tmp_path, capsys):
    # Before: joint_states_missing 998799 on an intact bag whose metadata.yaml was edited.
    info = ref_info()
    for t in info["rosbag2_bagfile_information"]["topics_with_message_count"]:
        t["message_count"] *= 1000
    bag = bag_with_metadata(tmp_path, "inflated", yaml.safe_dump(info))
    code, _, err = run(capsys, "replay", bag, "--out", tmp_path / "o", "--no-plots", "--strict")
    assert code == 0, err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["ticks"] == 1200
    assert s["read"]["joint_states_expected"] == 1200
    assert s["read"]["joint_states_missing"] == 0
    assert any("metadata.yaml's message counts disagree" in n for n in s["notes"])


def test_inflated_metadata_counts_of_a_db3_bag_are_checked_against_its_rows(tmp_path, capsys):
    # Before: a .db3 bag's counts were metadata.yaml's (rosbags' Reader copies them), taken
    # as checked: joint_states_expected 1200000, joint_states_missing 1198800, no note.
    db3 = tmp_path / "inflated_db3"
    write_db3(db3)
    meta = db3 / "metadata.yaml"
    info = yaml.safe_load(meta.read_text())
    for t in info["rosbag2_bagfile_information"]["topics_with_message_count"]:
        t["message_count"] *= 1000
    meta.write_text(yaml.safe_dump(info))
    code, _, err = run(capsys, "replay", db3, "--out", tmp_path / "o", "--no-plots", "--strict")
    assert code == 0, err
    s = json.loads((tmp_path / "o" / "summary.json").read_text())
    assert s["ticks"] == 1200
    assert s["read"]["joint_states_expected"] == 1200
    assert s["read"]["joint_states_missing"] == 0
    assert any("metadata.yaml's message counts disagree with the SQLite3 messages table" in n
               for n in s["notes"]), s["notes"]


ALIAS_BOMB = "rosbag2_bagfile_information:\n  a0: &a0 [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
    f"  a{k}: &a{k} [{', '.join([f'*a{k - 1}'] * 10)}]\n" for k in range(1, 7)) + \
    "  storage_identifier: mcap\n  relative_file_paths: *a6\n"


def test_metadata_alias_bomb_is_refused_at_once(tmp_path):
    # Before: the 10^7 leaves behind relative_file_paths were expanded and walked (an alias
    # bomb of 10^8 took 81 s); now the first anchor is refused.
    bag = bag_with_metadata(tmp_path, "bomb", ALIAS_BOMB)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-m", "singularity_monitor", "replay", str(bag),
                           "--out", str(tmp_path / "o"), "--no-plots"], cwd=REPO, env=env,
                          capture_output=True, text=True,
                          timeout=pace.timeout(120))  # the guard, no timing
    one_line(proc.returncode, proc.stderr, "anchors are refused")


def test_metadata_size_and_kind_are_checked(tmp_path, capsys):
    from singularity_monitor.data.bag.metadata import MAX_METADATA_BYTES

    big = "rosbag2_bagfile_information: {}\n" + "#" * MAX_METADATA_BYTES
    bag = bag_with_metadata(tmp_path, "big", big)
    code, _, err = run(capsys, "replay", bag, "--out", tmp_path / "o", "--no-plots")
    one_line(code, err, "over the", "limit")
    bag = tmp_path / "fifo_meta"
    bag.mkdir()
    shutil.copy(REF_MCAP, bag / "reference_0.mcap")
    os.mkfifo(bag / "metadata.yaml")
    code, _, err = run(capsys, "replay", bag, "--out", tmp_path / "o", "--no-plots")
    one_line(code, err, "FIFO")
    bag = bag_with_metadata(tmp_path, "not_yaml", "rosbag2_bagfile_information: [unclosed\n")
    code, _, err = run(capsys, "replay", bag, "--out", tmp_path / "o", "--no-plots")
    one_line(code, err, "not valid YAML", "pass the bag file itself")


def test_special_files_as_bags_are_refused(tmp_path, capsys):
    code, _, err = run(capsys, "replay", "/dev/zero", "--out", tmp_path / "o", "--no-plots")
    one_line(code, err, "character device")
    d = tmp_path / "fifo_bag"
    d.mkdir()
    os.mkfifo(d / "x_0.mcap")
    code, _, err = run(capsys, "replay", d, "--out", tmp_path / "o", "--no-plots")
    one_line(code, err, "FIFO")
    code, _, err = run(capsys, "replay", REF, "--urdf", d / "x_0.mcap", "--base", "a", "--tip",
                       "b", "--out", tmp_path / "o", "--no-plots")
    one_line(code, err, "FIFO")


# ---------------------------------------------------------------------------------------------
# rosbag2 SQLite3 bags


def write_db3(out: Path) -> None:
    """The reference bag's messages in a rosbag2 SQLite3 bag, written by rosbags."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    conns = {}
    with Writer(out, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        for ch_topic, log_time, data in sorted(
                ((t, lt, d) for _, _, ms in CHUNKS for t, lt, d in ms), key=lambda m: m[1]):
            if ch_topic not in conns:
                conns[ch_topic] = w.add_connection(ch_topic, TYPES[ch_topic], typestore=ts)
            w.write(conns[ch_topic], log_time, data)


def test_db3_bag_replays_like_its_mcap_original(tmp_path, capsys, intact):
    # Before: "bag directory contains no .mcap file".
    db3 = tmp_path / "sqlite_bag"
    write_db3(db3)
    assert list(db3.glob("*.db3")) and not list(db3.glob("*.mcap"))
    code, _, err = run(capsys, "replay", db3, "--out", tmp_path / "o", "--no-plots", "--strict")
    assert code == 0, err
    assert margins(tmp_path / "o") == intact
    lone = next(db3.glob("*.db3"))
    code, _, err = run(capsys, "replay", lone, "--out", tmp_path / "o2", "--no-plots")
    assert code == 0, err
    assert margins(tmp_path / "o2") == intact


def test_db3_bag_plays(tmp_path, ros_context):
    from singularity_monitor.ros.player import Player

    db3 = tmp_path / "sqlite_bag"
    write_db3(db3)
    player = Player(db3, rate=1000.0, context=ros_context)
    try:
        assert set(player.topics) == set(TYPES)
        player.start()
        assert player.done.wait(60)
        assert player.error is None
        assert player.published == sum(len(ms) for _, _, ms in CHUNKS)
    finally:
        player.stop()
        player.destroy_node()


# ---------------------------------------------------------------------------------------------
# found by the fuzz harness (test_fuzz_inputs.py)


def _records(data: bytes) -> list[tuple[int, int, int]]:
    out, pos = [], 8
    while pos + 9 <= len(data) - 8:
        op, ln = __import__("struct").unpack_from("<BQ", data, pos)
        out.append((pos, op, ln))
        pos += 9 + ln
    return out


def test_message_index_turned_into_a_message_is_not_read_as_data(tmp_path):
    from singularity_monitor.data.bag import BagReader

    data = bytearray(REF_MCAP.read_bytes())
    pos = next(p for p, op, _ in _records(bytes(data)) if op == 0x07)  # a MessageIndex
    for new_op, what in ((0x05, "message"), (0x06, "chunk")):
        d = bytearray(data)
        d[pos] = new_op
        for keep_summary in (True, False):
            p = tmp_path / f"{what}_{keep_summary}.mcap"
            cut = len(d) if keep_summary else CHUNKS[-1][1] + 200
            p.write_bytes(bytes(d[:cut]))
            r = BagReader(p)
            got = [(t, lt, m) for t, _, lt, m in r.messages()]
            intact = sorted((m for _, _, ms in CHUNKS for m in ms), key=lambda m: m[1])
            # Before: a garbage message (opcode 5), or the scan stopped there and every later
            # chunk was lost (opcode 6).
            assert got == intact, (what, keep_summary)
            # with the index it is known not to be a chunk; without, a corrupt "chunk" record
            # is reported (conservatively) while every real chunk is read
            assert not r.report.damaged if keep_summary or new_op == 0x05 else \
                [x["offset"] for x in r.report.damaged] == [pos]


def test_damaged_size_field_neither_allocates_nor_loses_the_chunk(tmp_path):
    from singularity_monitor.data.bag import BagReader

    start = CHUNKS[1][0]
    d = bytearray(REF_MCAP.read_bytes())
    d[start + 9 + 16 + 5] ^= 0x02   # uncompressed_size += 2**41: the data and CRC are intact
    p = tmp_path / "size.mcap"
    p.write_bytes(bytes(d))
    r = BagReader(p)
    got = list(r.messages())
    assert len(got) == sum(len(ms) for _, _, ms in CHUNKS)
    assert r.report.complete and any("header says" in x["why"] for x in r.report.recovered)
