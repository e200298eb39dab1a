"""fleet: a real Dask LocalCluster of two worker processes over generated MCAP bags of three
arms (PR2 left arm, Panda, UR5), one split into chunk ranges, one whose chunk is corrupt, one
truncated, one that is not MCAP at all. Every bag's ticks, read back from the fleet's Parquet
dataset with pyarrow, equal single-bag ``replay``'s margins.parquet (to 1e-12) and its
summary.json; the damaged bags are what replay makes of them, the foreign one is a row with its
error. Resuming: a re-run skips what is current, recomputes what changed, and a run killed
mid-way (its client and cluster, SIGKILL) resumes where it stopped. fsspec: file:// and
memory:// bags."""
from __future__ import annotations

import csv
import json
import logging
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from cli_checks import bad_usage
from fast_bags import joint_states_bag, smooth_q
from paths import REPO
from robots import ERD_ARMS, pr2_arm_text
from test_replay import BASE, PR2_JOINTS, TIP, write_bag

pytestmark = pytest.mark.slow

ARMS = {a.name: a for a in ERD_ARMS}
PANDA, UR5 = ARMS["panda"], ARMS["ur5"]
UR5_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
              "wrist_2_joint", "wrist_3_joint"]
PANDA_JOINTS = [f"panda_joint{k}" for k in range(1, 8)]
CHAINS = ["--chain", f"panda={PANDA.base},{PANDA.tip}", "--chain", f"ur5={UR5.base},{UR5.tip}"]
MAX_TICKS = 1000
# outputs and inputs, not results; verdict: the banner of report.html, which fleet does not
# write per bag (its page is the fleet report)
IGNORED = ("files", "plot_decimation", "fleet", "verdict")


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                           dashboard_address=":0", silence_logs=logging.ERROR)
    c = Client(cluster)
    try:
        yield c
    finally:
        c.close()
        cluster.close()


def options(argv: list[str]):
    from singularity_monitor.commands.fleet import fleet_options
    from singularity_monitor.commands.main import build_parser

    return fleet_options(build_parser().parse_args(["fleet", "x"] + argv))


def _corrupt_a_middle_chunk(src: Path, dst: Path) -> None:
    """A copy of the bag whose middle chunk has a byte flipped (its summary stays intact)."""
    from singularity_monitor.data.bag import BagReader

    shutil.copytree(src, dst)
    chunks = BagReader(dst).chunks()
    c = chunks[len(chunks) // 2]
    mcap = next(dst.glob("*.mcap"))
    data = bytearray(mcap.read_bytes())
    data[c.offset + c.length - 40] ^= 0xFF
    mcap.write_bytes(bytes(data))


def ur5_q(s: np.ndarray) -> np.ndarray:
    """Elbow bent, wrist off its singularity: outside the singular region."""
    return np.array([0.3, -1.2, 1.5, -1.5, 1.4, 0.2]) + 0.3 * np.sin(
        np.outer(s * 6.7, [1, 0.7, 0.5, 0.9, 1.1, 1.3]))


def panda_q(s: np.ndarray) -> np.ndarray:
    """A bent elbow and wrist, mostly outside the singular region."""
    return np.array([0.2, -0.4, 0.1, -2.0, 0.2, 1.6, 0.5]) + 0.3 * np.sin(
        np.outer(s * 3, [1, 0.7, 0.5, 0.9, 1.1, 1.3, 0.8]))


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    halves = [range(7), [0, 1, 2], range(7), [3, 4, 5, 6], [5], range(7)]
    out = {
        "pr2": write_bag(d / "pr2", n=300),  # rclpy-serialised, partial/NaN/foreign messages
        # partial messages throughout, small chunks: split into several chunk ranges
        "split": joint_states_bag(d / "split", pr2_arm_text(), PR2_JOINTS, 6000, smooth_q(7, 1),
                                  subsets=halves, chunk_size=8192),
        "panda": joint_states_bag(d / "panda", PANDA.text(), PANDA_JOINTS, 1500, panda_q),
        "ur5": joint_states_bag(d / "ur5", UR5.text(), UR5_JOINTS, 900, ur5_q),
    }
    _corrupt_a_middle_chunk(out["split"], d / "corrupt")
    out["corrupt"] = d / "corrupt"
    whole = write_bag(d / "to_cut", n=600, specials=False, chunk_size=4096)
    mcap = next(whole.glob("*.mcap")).read_bytes()
    (d / "cut.mcap").write_bytes(mcap[:int(len(mcap) * 0.6)])
    out["cut"] = d / "cut.mcap"
    (d / "junk.mcap").write_bytes(b"this is not an mcap file" * 20)
    out["junk"] = d / "junk.mcap"
    return out


def replay_ref(bag: Path, out: Path, extra: list[str] = ()) -> tuple[Path, dict]:
    from singularity_monitor.commands.main import main

    assert main(["replay", str(bag), "--out", str(out), "--no-plots", *extra]) == 0
    return out / "margins.parquet", json.loads((out / "summary.json").read_text())


REF_ARGS = {"panda": ["--base", PANDA.base, "--tip", PANDA.tip],
            "ur5": ["--base", UR5.base, "--tip", UR5.tip]}


@pytest.fixture(scope="module")
def refs(bags, tmp_path_factory):
    d = tmp_path_factory.mktemp("refs")
    return {k: replay_ref(bags[k], d / k, REF_ARGS.get(k, [])) for k in bags if k != "junk"}


@pytest.fixture(scope="module")
def fleet(bags, client, tmp_path_factory):
    from singularity_monitor.offline.fleet import run_fleet

    out = tmp_path_factory.mktemp("fleet")
    inputs = [str(bags[k]) for k in ("pr2", "split", "panda", "corrupt", "cut", "junk")]
    inputs.append("file://" + str(bags["ur5"]))  # an fsspec URL
    result = run_fleet(inputs, out, options(CHAINS + ["--max-ticks", str(MAX_TICKS)]), client)
    return out, inputs, result


def fleet_table(out: Path, bag_id: str):
    """The bag's ticks from the dataset: every part file in order, read with pyarrow."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    parts = sorted((out / "margins" / f"bag={bag_id}").glob("part-*.parquet"))
    assert parts and not list((out / "margins" / f"bag={bag_id}").glob("*.part"))
    return pa.concat_tables([pq.read_table(p) for p in parts]), len(parts)


def assert_same_ticks(table, ref_path: Path) -> None:
    import pyarrow.parquet as pq

    ref = pq.read_table(ref_path)
    assert table.column_names == ref.column_names
    assert table.num_rows == ref.num_rows > 0
    for name in ("stamp_ns", "log_time_ns"):
        np.testing.assert_array_equal(table[name].to_numpy(), ref[name].to_numpy())
    got = np.column_stack([table[c].to_numpy() for c in ref.column_names[2:]])
    want = np.column_stack([ref[c].to_numpy() for c in ref.column_names[2:]])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)


def _rows(out: Path) -> dict[str, dict]:
    with open(out / "fleet_summary.csv", newline="") as f:
        return {r["bag"]: r for r in csv.DictReader(f)}


def test_every_bag_tick_for_tick_as_single_replay(fleet, bags, refs):
    out, inputs, result = fleet
    by_bag = {r["bag"]: r for r in result.rows}
    for key, url in zip(("pr2", "split", "panda", "corrupt", "cut", "ur5"),
                        inputs[:5] + inputs[6:]):
        row = by_bag[url]
        assert row["error"] == "", (key, row["error"])
        table, parts = fleet_table(out, row["bag_id"])
        ref_path, ref_summary = refs[key]
        assert_same_ticks(table, ref_path)
        s = json.loads((out / "bags" / row["bag_id"] / "summary.json").read_text())
        if key == "ur5":
            assert s["bag"] == url
            s["bag"] = ref_summary["bag"]
        assert {k: v for k, v in s.items() if k not in IGNORED} == \
            {k: v for k, v in ref_summary.items() if k not in IGNORED}, key
        assert s["fleet"]["ranges"] == parts or (key == "corrupt" and parts == 1)
        if key == "split":
            assert parts >= 5  # 6000 messages, at most ~1000 per range
        elif key == "panda":
            assert parts == 2  # 1500 messages
        elif key == "corrupt":  # read whole, past the damaged chunk, as replay reads it
            assert s["read"]["chunks_damaged"] == 1 and s["read"]["truncated"] is False
            assert s["ticks"] < 6000
        elif key == "cut":
            assert s["read"]["truncated"] is True  # read whole, up to the cut, as replay
        else:
            assert parts == 1
    assert result.status[inputs[5]] == "failed"
    assert "not an MCAP file" in by_bag[inputs[5]]["error"]
    assert by_bag[inputs[3]]["chunks_damaged"] == 1 and by_bag[inputs[4]]["truncated"] is True
    assert {result.status[u] for u in inputs if u != inputs[5]} == {"computed"}


def test_fleet_summary_rows(fleet, refs):
    import pyarrow.parquet as pq

    out, inputs, result = fleet
    csv_rows = _rows(out)
    pq_rows = {r["bag"]: r for r in pq.read_table(out / "fleet_summary.parquet").to_pylist()}
    assert list(csv_rows) == list(pq_rows) == inputs
    for key, url in (("pr2", inputs[0]), ("panda", inputs[2]), ("ur5", inputs[6])):
        s = refs[key][1]
        r = pq_rows[url]
        assert r["robot"] == s["robot"] and r["ticks"] == s["ticks"] and r["error"] == ""
        assert r["chunks_damaged"] == 0 and r["truncated"] is False
        assert r["lambda_min"] == s["lambda_min"]["min"]
        assert r["lambda_min_t"] == s["lambda_min"]["t"]
        assert r["singular_fraction"] == s["lambda_min"]["singular_ticks"] / s["ticks"]
        assert r["bottleneck_joint"] == s["bottleneck_joint"]["name"]
        assert r["bottleneck_joint_margin"] == s["bottleneck_joint"]["margin"]
        assert r["bottleneck_geometry"] == s["bottleneck_virtual_joint"]["name"]
        assert float(csv_rows[url]["bottleneck_geometry_margin"]) == \
            s["bottleneck_virtual_joint"]["margin"]
        assert (r["base_link"], r["tip_link"]) == (s["base_link"], s["tip_link"])
        box = s["box"]  # no uncertainty stated: every tick certified, the scale unbounded
        assert (r["box_certified_ticks"], r["box_not_certified_ticks"], r["box_unsafe_ticks"]) \
            == tuple(box["outcome_counts"][k] for k in ("certified", "not_certified", "unsafe"))
        assert r["min_certified_scale"] == box["min_certified_scale"]
    assert {pq_rows[u]["robot"] for u in inputs if not pq_rows[u]["error"]} == \
        {"pr2_left_arm", "panda", "ur5"}
    junk = pq_rows[inputs[5]]
    assert junk["error"] and junk["ticks"] is None and csv_rows[inputs[5]]["ticks"] == ""


def test_report_is_self_contained(fleet):
    out, inputs, _ = fleet
    text = (out / "fleet_report.html").read_text()
    assert text.count("data:image/png;base64,") >= 1
    assert "http://" not in text and "https://" not in text and "<script" not in text
    for url in inputs:
        assert url in text
    assert "not an MCAP file" in text


def test_rerun_skips_what_is_current_and_recomputes_what_changed(fleet, bags, client):
    from singularity_monitor.offline.fleet import run_fleet

    out, inputs, first = fleet
    parts = {p: p.stat().st_mtime_ns for p in (out / "margins").rglob("*.parquet")}
    again = run_fleet(inputs, out, options(CHAINS + ["--max-ticks", str(MAX_TICKS)]), client)
    assert again.status[inputs[5]] == "failed"  # an unreadable bag is always tried again
    assert {again.status[u] for u in inputs if u != inputs[5]} == {"skipped"}
    assert again.rows == first.rows
    assert {p: p.stat().st_mtime_ns for p in (out / "margins").rglob("*.parquet")} == parts
    # the same bag with other bytes (a longer recording) is recomputed, alone
    shutil.rmtree(bags["panda"])
    joint_states_bag(bags["panda"], PANDA.text(), PANDA_JOINTS, 1700, panda_q)
    third = run_fleet(inputs, out, options(CHAINS + ["--max-ticks", str(MAX_TICKS)]), client)
    assert [u for u in inputs if third.status[u] == "computed"] == [inputs[2]]
    assert {r["bag"]: r["ticks"] for r in third.rows}[inputs[2]] == 1700
    # another configuration recomputes
    fourth = run_fleet([inputs[0]], out, options(CHAINS + ["--lambda0", "0.02"]), client)
    assert fourth.status[inputs[0]] == "computed" and fourth.rows[0]["lambda_0"] == 0.02


def test_interrupted_run_resumes(tmp_path, client):
    """A fleet command killed mid-run (client and its LocalCluster's processes, SIGKILL) is
    re-run: the bags it had finished are skipped, the others computed, and the result is the
    same as that of a run that was never interrupted."""
    from singularity_monitor.offline.fleet import run_fleet

    names = ["a_small"] + [f"b_big{k}" for k in range(3)]
    for k, name in enumerate(names):
        joint_states_bag(tmp_path / "bags" / name, pr2_arm_text(), PR2_JOINTS,
                         400 if k == 0 else 30_000, smooth_q(7, 10 + k))
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.Popen(
        [sys.executable, "-m", "singularity_monitor", "fleet", str(tmp_path / "bags" / "*"),
         "--out", str(out), "--workers", "2"], cwd=REPO, env=env, start_new_session=True,
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while not list(out.glob("bags/*/manifest.json")):
        assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
        assert time.monotonic() < deadline, "no bag finished"
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    proc.stderr.close()
    done = {p.parent.name for p in out.glob("bags/*/manifest.json")}
    assert 1 <= len(done) < len(names), done
    assert not (out / "fleet_summary.csv").exists()
    resumed = run_fleet([str(tmp_path / "bags" / "*")], out, options([]), client)
    skipped = {r["bag_id"] for r in resumed.rows if resumed.status[r["bag"]] == "skipped"}
    computed = {r["bag_id"] for r in resumed.rows if resumed.status[r["bag"]] == "computed"}
    assert skipped == done and len(computed) == len(names) - len(done)
    assert [r["ticks"] for r in resumed.rows] == [400] + [30_000] * 3
    # what the killed run finished is what an uninterrupted run gives
    kept = [str(tmp_path / "bags" / n) for n in names if
            any(r["bag"].endswith(n) and r["bag_id"] in done for r in resumed.rows)]
    fresh = run_fleet(kept, tmp_path / "fresh", options([]), client)
    for b in fresh.rows:
        a = next(r for r in resumed.rows if r["bag_id"] == b["bag_id"])
        assert a == b
        table, _ = fleet_table(out, a["bag_id"])
        ref, _ = fleet_table(tmp_path / "fresh", b["bag_id"])
        assert table.equals(ref)
    for r in resumed.rows:
        assert fleet_table(out, r["bag_id"])[0].num_rows == r["ticks"]


def test_memory_filesystem_bags(bags, refs, tmp_path):
    """Bags on fsspec's memory filesystem (visible to in-process workers: a LocalCluster
    with processes=False), found by a glob."""
    import fsspec
    from distributed import Client, LocalCluster

    from singularity_monitor.offline.fleet import run_fleet

    fs = fsspec.filesystem("memory")
    for key in ("pr2", "ur5"):
        for f in bags[key].iterdir():
            fs.pipe(f"/fleet/{key}/{f.name}", f.read_bytes())
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=":0", silence_logs=logging.ERROR) as cluster, \
            Client(cluster) as c:
        result = run_fleet(["memory://fleet/*"], tmp_path / "out", options(CHAINS), c)
    assert [r["bag"] for r in result.rows] == ["memory:///fleet/pr2", "memory:///fleet/ur5"]
    for r, key in zip(result.rows, ("pr2", "ur5")):
        assert r["error"] == ""
        table, _ = fleet_table(tmp_path / "out", r["bag_id"])
        assert_same_ticks(table, refs[key][0])
    fs.rm("/fleet", recursive=True)


def test_command_on_a_given_scheduler_and_bad_input(bags, client, tmp_path, capsys):
    from singularity_monitor.commands.main import main

    out = tmp_path / "out"
    address = client.scheduler.address
    assert main(["fleet", str(bags["pr2"]), str(bags["junk"]), "--out", str(out),
                 "--scheduler", address]) == 0
    printed = capsys.readouterr().out
    assert "2 bags: 1 computed, 0 up to date, 1 could not be read" in printed
    assert "not an MCAP file" in printed and (out / "fleet_report.html").is_file()
    # --strict: a bag that could not be read (or was read damaged) makes the exit code 1;
    # the options are not part of a bag's configuration (pr2 is skipped, still current)
    assert main(["fleet", str(bags["pr2"]), str(bags["junk"]), "--out", str(out),
                 "--scheduler", address, "--strict"]) == 1
    captured = capsys.readouterr()
    assert "1 computed" not in captured.out and "1 up to date" in captured.out
    assert captured.err.strip() == "--strict: 1 bag(s) could not be read, 0 read damaged"
    assert main(["fleet", str(bags["pr2"]), "--out", str(out), "--scheduler", address,
                 "--strict"]) == 0
    assert main(["fleet", str(bags["cut"]), "--out", str(out), "--scheduler", address,
                 "--strict"]) == 1
    assert "0 bag(s) could not be read, 1 read damaged" in capsys.readouterr().err
    assert "no bag matches" in bad_usage(capsys, ["fleet", str(tmp_path / "nothing*"), "--out",
                                                  str(out), "--scheduler", address])
    assert "ROBOT=BASE,TIP" in bad_usage(capsys, ["fleet", str(bags["pr2"]), "--chain", "panda",
                                                  "--out", str(out), "--scheduler", address])
    assert "--workers" in bad_usage(capsys, ["fleet", str(bags["pr2"]), "--out", str(out),
                                             "--scheduler", address, "--workers", "2"])
    assert "cannot read URDF" in bad_usage(capsys, ["fleet", str(bags["pr2"]), "--out", str(out),
                                                    "--urdf", str(tmp_path / "none.urdf"),
                                                    "--base", BASE, "--tip", TIP])
    # a robot with no chain given is that bag's error, not the run's
    assert main(["fleet", str(bags["ur5"]), "--out", str(out), "--scheduler", address]) == 0
    assert "pass --chain ur5=BASE,TIP" in _rows(out)[str(bags["ur5"])]["error"]
