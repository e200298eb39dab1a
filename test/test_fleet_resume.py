"""fleet's tasks called directly, in this process (no cluster): what a run interrupted between
a bag's tasks leaves behind, and what the split path reports of the bytes between chunks.
Bags are real MCAP files; the reference is single-bag ``replay`` or the tables a clean run
wrote, read back with pyarrow."""
from __future__ import annotations

import json
from pathlib import Path

import pytest
from fast_bags import joint_states_bag, smooth_q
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
