"""fleet's tasks called directly, in this process (no cluster): what a run interrupted between
a bag's tasks leaves behind, and what the split path reports of the bytes between chunks.
Bags are real MCAP files; the reference is single-bag ``replay`` or the tables a clean run
wrote, read back with pyarrow."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from fast_bags import joint_states_bag, pr2_q, smooth_q
from robots import pr2_arm_text
from test_replay import PR2_JOINTS

from singularity_monitor.data.parquet import CONFIG_KEY


def options(argv: list[str]):
    from singularity_monitor.commands.fleet import fleet_options
    from singularity_monitor.commands.main import build_parser

    return fleet_options(build_parser().parse_args(["fleet", "x"] + argv))


def run_bag(url: str, out: Path, opts, finish: bool = True):
    """The tasks of one bag, in the order Dask runs them; without ``finish`` the run stops
    (is killed) after the ranges wrote their parts."""
    from singularity_monitor.offline.fleet.tasks import finish_bag, plan_bag, run_range

    plan = plan_bag(url, str(out), opts)
    assert plan.error is None, plan.error
    if plan.manifest is not None:
        return plan, {"status": "skipped", "row": plan.manifest["row"]}
    n = len(plan.ranges) if plan.ranges is not None else 1
    results = [run_range(plan, k, str(out), opts) for k in range(n)]
    if not finish:
        return plan, None
    return plan, finish_bag(plan, str(out), opts, *results)


def _tables(out: Path, bid: str) -> dict:
    import pyarrow.parquet as pq

    return {p.name: pq.read_table(p) for p in sorted((out / "margins" / f"bag={bid}").glob("*"))}


@pytest.fixture(scope="module")
def small_bag(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("bags")
    return joint_states_bag(d / "arm", pr2_arm_text(), PR2_JOINTS, 400, smooth_q(7, 3))


def test_an_interrupted_other_configuration_is_not_served_as_current(small_bag, tmp_path):
    """Config X finished; a run with config Y killed after its part was written; X again must
    recompute, not skip the bag on X's old manifest while the part holds Y's ticks."""
    x, y = options([]), options(["--lambda0", "0.3"])
    out = tmp_path / "out"
    plan, res = run_bag(str(small_bag), out, x)
    assert res["status"] == "computed"
    want = _tables(out, plan.bag_id)
    assert list(want) == ["part-00000.parquet"]
    meta = json.loads(want["part-00000.parquet"].schema.metadata[CONFIG_KEY])
    assert meta["lambda_0"] != 0.3

    run_bag(str(small_bag), out, y, finish=False)  # killed before finish_bag
    got = _tables(out, plan.bag_id)["part-00000.parquet"]
    assert json.loads(got.schema.metadata[CONFIG_KEY])["lambda_0"] \
        == 0.3

    again, res = run_bag(str(small_bag), out, x)
    assert again.manifest is None and res["status"] == "computed"
    got = _tables(out, plan.bag_id)
    assert list(got) == list(want) and got["part-00000.parquet"].equals(want["part-00000.parquet"])
    # and now it is current
    _, res = run_bag(str(small_bag), out, x)
    assert res["status"] == "skipped"


# ---------------------------------------------------------------------------------------------
# damage between chunks: what a split bag reports must be what single replay reports

IGNORED = ("files", "plot_decimation", "fleet", "verdict")  # outputs and inputs, not results


def replay_summary(bag: Path, out: Path) -> dict:
    from singularity_monitor.commands.main import main

    assert main(["replay", str(bag), "--out", str(out), "--no-plots"]) == 0
    return json.loads((out / "summary.json").read_text())


def _message_index_after_a_middle_chunk(bag: Path) -> tuple[Path, int]:
    """(the MCAP file, the byte offset of the first record after a middle chunk: a message
    index record), found with the mcap library's own summary."""
    from mcap.reader import make_reader

    mcap = next(bag.glob("*.mcap"))
    with open(mcap, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes,
                        key=lambda c: c.chunk_start_offset)
    c = chunks[len(chunks) // 2]
    at = c.chunk_start_offset + c.chunk_length
    assert c.message_index_length > 0 and mcap.read_bytes()[at] == 0x07  # MESSAGE_INDEX
    return mcap, at


@pytest.fixture(scope="module")
def split_bag(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("split")
    # 30 s outside the singular region: with 0.03 rad per joint the box is certified at some
    # ticks, not at the others (0.01 rad, certified at 1159 of 3000 ticks by bounds C and D'
    # alone, is certified at all of them with the congruence certificate of issue 17)
    return joint_states_bag(d / "arm", pr2_arm_text(), PR2_JOINTS, 3000, pr2_q(),
                            period_ns=10_000_000, chunk_size=8192)


@pytest.mark.parametrize("damage", ["length", "opcode"])
def test_damage_between_chunks_is_reported_as_single_replay_reports(split_bag, tmp_path,
                                                                    damage):
    # Before: a message index record with a bad length gave bytes_missing 447 and a note in
    # single replay, 0 and no note in fleet (its split path assumed an intact file); a record
    # whose opcode is unknown: records_skipped 1 in replay, 0 in fleet.
    import shutil
    import struct

    bag = tmp_path / "bag"
    shutil.copytree(split_bag, bag)
    mcap, at = _message_index_after_a_middle_chunk(bag)
    data = bytearray(mcap.read_bytes())
    if damage == "length":
        data[at + 1:at + 9] = struct.pack("<Q", 1 << 40)  # runs over the next chunk
    else:
        data[at] = 0x7E  # not an MCAP opcode
    mcap.write_bytes(bytes(data))
    ref = replay_summary(bag, tmp_path / "ref")
    if damage == "length":
        assert ref["read"]["bytes_missing"] > 0
    else:
        assert ref["read"]["records_skipped"] == 1
    out = tmp_path / "fleet"
    plan, res = run_bag(str(bag), out, options(["--max-ticks", "500"]))
    assert res["status"] == "computed", res
    got = json.loads((out / "bags" / plan.bag_id / "summary.json").read_text())
    assert {k: v for k, v in got.items() if k not in IGNORED} == \
        {k: v for k, v in ref.items() if k not in IGNORED}


def test_an_intact_bag_is_still_split(split_bag, tmp_path):
    ref = replay_summary(split_bag, tmp_path / "ref")
    out = tmp_path / "fleet"
    plan, res = run_bag(str(split_bag), out, options(["--max-ticks", "500"]))
    assert plan.ranges is not None and len(plan.ranges) >= 5
    got = json.loads((out / "bags" / plan.bag_id / "summary.json").read_text())
    assert got["fleet"]["ranges"] == len(plan.ranges)
    assert {k: v for k, v in got.items() if k not in IGNORED} == \
        {k: v for k, v in ref.items() if k not in IGNORED}


def test_certified_box_outcomes_per_bag_and_in_the_fleet_row(split_bag, tmp_path):
    """With stated uncertainties the box is certified at some ticks, not at others: replay's
    summary.json counts them as its margins.parquet's box_outcome column says (numpy), with
    the smallest certified_scale and its tick; the split fleet bag's summary.json is the same,
    and its fleet row carries the counts and the smallest scale."""
    import pyarrow.parquet as pq

    from singularity_monitor.commands.main import main

    args = ["--joint-uncertainty", "0.03"]
    ref_dir = tmp_path / "ref"
    assert main(["replay", str(split_bag), "--out", str(ref_dir), "--no-plots", *args]) == 0
    ref = json.loads((ref_dir / "summary.json").read_text())
    table = pq.read_table(ref_dir / "margins.parquet")
    outcome = table["box_outcome"].to_numpy()
    scale = table["certified_scale"].to_numpy()
    counts = {"certified": int((outcome == 0).sum()), "not_certified": int((outcome == 1).sum()),
              "unsafe": int((outcome == 2).sum())}
    assert counts["certified"] > 0 and counts["not_certified"] > 0  # the case is not trivial
    box = ref["box"]
    assert box["stated"] is True and box["outcome_counts"] == counts
    assert box["min_certified_scale"] == float(scale.min()) and not np.isnan(scale).any()
    assert box["min_at_tick"] == int(np.argmin(scale))
    assert ref["uncertainty"]["joint"] == 0.03 and ref["uncertainty"]["translation"] is None

    out = tmp_path / "fleet"
    plan, res = run_bag(str(split_bag), out, options(["--max-ticks", "500", *args]))
    assert plan.ranges is not None and len(plan.ranges) >= 5  # merged from the ranges
    got = json.loads((out / "bags" / plan.bag_id / "summary.json").read_text())
    assert {k: v for k, v in got.items() if k not in IGNORED} == \
        {k: v for k, v in ref.items() if k not in IGNORED}
    row = res["row"]
    assert (row["box_certified_ticks"], row["box_not_certified_ticks"],
            row["box_unsafe_ticks"]) == (counts["certified"], counts["not_certified"],
                                         counts["unsafe"])
    assert row["min_certified_scale"] == float(scale.min())
    assert row["min_certified_scale_t"] == box["min_at_t"]
