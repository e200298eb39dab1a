"""Issue 16, outputs stay inside their directory and nothing that is not ours is deleted: one
test per finding (zip slip, planted links in fleet's --out, a planted .part link, ours-only
deletion by demo/record, fleet's lock, resume verification, one consistent replay/validate
run, a symlink loop in a bag). Bags are real MCAP files; the fleet tasks run in this process
as Dask runs them (test_fleet_resume.run_bag); replay and validate are the real commands."""
from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from cli_checks import bad_usage, one_line
from fast_bags import joint_states_bag, smooth_q
from robots import pr2_arm_text
from test_fleet_resume import options, run_bag
from test_replay import PR2_JOINTS

from singularity_monitor import resources


@pytest.fixture(scope="module")
def bag(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("bags")
    return joint_states_bag(d / "arm", pr2_arm_text(), PR2_JOINTS, 300, smooth_q(7, 3))


@pytest.fixture(scope="module")
def bag_b(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("bags_b")
    return joint_states_bag(d / "other", pr2_arm_text(), PR2_JOINTS, 200, smooth_q(7, 9))


def _snapshot(d: Path) -> dict[str, bytes]:
    """Every regular file under ``d`` (relative name -> bytes), links not followed."""
    out = {}
    for top, _dirs, names in os.walk(d):
        for n in names:
            p = Path(top) / n
            if p.is_file() and not p.is_symlink():
                out[str(p.relative_to(d))] = p.read_bytes()
    return out


def _outside(tmp_path: Path) -> Path:
    victim = tmp_path / "victim"
    victim.mkdir()
    (victim / "keep.txt").write_text("not yours\n")
    return victim


# -- 1. zip slip --------------------------------------------------------------------------------

def test_zip_slip_member_leaving_the_copy_is_refused(bag, tmp_path):
    """A remote bag member named ``bag/../../../<path>`` was written to ``/<path>``: now the
    bag is an error row naming the member and nothing is written outside."""
    import fsspec

    from singularity_monitor.offline.fleet.tasks import plan_bag

    fs = fsspec.filesystem("memory")
    root = f"/zipslip{os.getpid()}"
    for f in bag.iterdir():
        fs.pipe(f"{root}/bag/{f.name}", f.read_bytes())
    target = tmp_path / "escaped.txt"
    depth = "/".join([".."] * 12)
    fs.pipe(f"{root}/bag/{depth}{target}", b"pwned")
    assert any(".." in k for k in fs.find(f"{root}/bag")), "the hostile member is stored"
    try:
        plan = plan_bag(f"memory://{root}/bag", str(tmp_path / "out"), options([]))
    finally:
        fs.rm(root, recursive=True)
    assert plan.error is not None and "outside" in plan.error, plan.error
    assert not target.exists()


# -- 2. links planted in fleet's --out --------------------------------------------------------

@pytest.mark.parametrize("planted", ["margins", "bags"])
def test_fleet_does_not_follow_a_link_planted_in_out(bag, tmp_path, planted):
    """``margins/bag=<id>`` or ``bags/<id>`` linked to an outside directory: recomputing wrote
    there and deleted every other file in it; now the bag is an error row naming the link and
    the outside directory is untouched."""
    out = tmp_path / "out"
    plan, res = run_bag(str(bag), out, options([]))
    assert res["status"] == "computed"
    victim = _outside(tmp_path)
    link = out / "margins" / f"bag={plan.bag_id}" if planted == "margins" \
        else out / "bags" / plan.bag_id
    import shutil

    shutil.rmtree(link)
    link.symlink_to(victim, target_is_directory=True)
    before = _snapshot(victim)

    from singularity_monitor.offline.fleet.tasks import plan_bag

    again = plan_bag(str(bag), str(out), options(["--lambda0", "0.3"]))  # must recompute
    assert again.error is not None and "symbolic link" in again.error, again.error
    assert _snapshot(victim) == before
    assert link.is_symlink()


# -- 3. a planted .part link ----------------------------------------------------------------------

def test_json_part_link_is_not_written_through(tmp_path):
    """``summary.json.part`` linked to a file elsewhere: the write went through the link."""
    from singularity_monitor.offline.outputs import write_json

    victim = _outside(tmp_path) / "keep.txt"
    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json.part").symlink_to(victim)
    write_json(out / "summary.json", {"a": 1})
    assert victim.read_text() == "not yours\n"
    assert json.loads((out / "summary.json").read_text()) == {"a": 1}
    assert not os.path.lexists(out / "summary.json.part")


def test_replay_part_link_is_not_written_through(bag, tmp_path, capsys):
    from singularity_monitor.commands.main import main

    out = tmp_path / "out"
    assert main(["replay", str(bag), "--out", str(out), "--no-plots"]) == 0
    victim = _outside(tmp_path) / "keep.txt"
    (out / "summary.json.part").symlink_to(victim)
    (out / "margins.parquet.part").symlink_to(victim)
    assert main(["replay", str(bag), "--out", str(out), "--no-plots"]) == 0
    assert victim.read_text() == "not yours\n"
    assert json.loads((out / "summary.json").read_text())["ticks"] > 0


# -- 4. deletion only of what is ours -----------------------------------------------------------

def _cli(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    repo = resources.share_dir()
    env = dict(os.environ, PYTHONPATH=str(repo))
    return subprocess.run([sys.executable, "-m", "singularity_monitor", *args], cwd=repo,
                          env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.ros
@pytest.mark.parametrize("command", ["demo", "record"])
def test_only_a_bag_of_ours_is_replaced(tmp_path, command):
    """``demo --out DIR`` deleted any directory with no flag, ``record -o DIR --overwrite``
    any directory: now a directory that is not a bag we wrote is refused (one line naming the
    flag, exit 2) and kept."""
    victim = _outside(tmp_path)
    before = _snapshot(victim)
    argv = ["demo", "--out", str(victim)] if command == "demo" \
        else ["record", "-o", str(victim), "--overwrite", "--duration", "1"]
    proc = _cli(*argv)
    line = one_line(proc.returncode, proc.stderr, "not deleting")
    assert ("--out" if command == "demo" else "--overwrite") in line
    assert _snapshot(victim) == before


def test_ours_recognised(bag, tmp_path):
    """A bag our writer wrote and an output directory with our marker are ours; a directory
    with anything else, a bag another writer wrote, a link, are not."""
    import shutil

    from singularity_monitor.data.outdir import (
        OutputRefused,
        check_replaceable,
        is_our_bag,
        is_ours,
    )
    from singularity_monitor.offline.outputs import prepare_out

    assert is_our_bag(bag)
    copy = tmp_path / "copy"
    shutil.copytree(bag, copy)
    (copy / "notes.txt").write_text("mine")
    assert not is_our_bag(copy)
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "x_0.mcap").write_bytes(b"\x89MCAP0\r\n" + b"\0" * 64 + b"rosbag2_cpp")
    assert not is_our_bag(foreign)
    marked = tmp_path / "marked"
    prepare_out(marked)
    (marked / "anything.bin").write_bytes(b"1")
    assert is_ours(marked) and not is_ours(copy)
    link = tmp_path / "link"
    link.symlink_to(bag, target_is_directory=True)
    with pytest.raises(OutputRefused, match="symbolic link"):
        check_replaceable(link, "--overwrite", bag=True)
    with pytest.raises(OutputRefused, match="--overwrite"):
        check_replaceable(copy, "--overwrite", bag=True)


# -- 5. fleet's lock -----------------------------------------------------------------------------

def test_second_fleet_run_into_one_out_is_refused(bag, tmp_path, capsys):
    """Two runs into one --out deleted each other's outputs and both exited 0: the second is
    refused with one line while the first holds the lock."""
    from singularity_monitor.data.outdir import OutputLock, OutputRefused
    from singularity_monitor.offline.fleet import run_fleet

    out = tmp_path / "out"
    out.mkdir()
    with OutputLock(out):  # the first run
        with pytest.raises(OutputRefused, match="another run") as exc:
            run_fleet([str(bag)], out, options([]), client=None)
        assert "\n" not in str(exc.value)
        err = bad_usage(capsys, ["fleet", str(bag), "--out", str(out), "--workers", "1"])
        assert "another run" in err
    assert not (out / "fleet_summary.csv").exists()


# -- 6. resume verifies each part -----------------------------------------------------------------

def _manifest(out: Path, bid: str) -> Path:
    return out / "bags" / bid / "manifest.json"


def _rewrite(path: Path, edit) -> None:
    m = json.loads(path.read_text())
    edit(m)
    path.write_text(json.dumps(m))


def test_resume_recomputes_a_truncated_part(bag, tmp_path):
    out = tmp_path / "out"
    plan, _ = run_bag(str(bag), out, options([]))
    part = out / "margins" / f"bag={plan.bag_id}" / "part-00000.parquet"
    want = part.read_bytes()
    with open(part, "r+b") as fh:
        fh.truncate(200)
    again, res = run_bag(str(bag), out, options([]))
    assert res["status"] == "computed"
    assert part.read_bytes() == want


def test_resume_recomputes_an_edited_manifest_row(bag, tmp_path):
    """An edited row (lambda_min 0.5) went into fleet_summary as is."""
    out = tmp_path / "out"
    plan, res = run_bag(str(bag), out, options([]))
    true_min = res["row"]["lambda_min"]
    assert true_min < 0.5
    _rewrite(_manifest(out, plan.bag_id), lambda m: m["row"].update(lambda_min=0.5))
    _, res = run_bag(str(bag), out, options([]))
    assert res["status"] == "computed" and res["row"]["lambda_min"] == true_min
    # and a histogram edited alone is caught too: it is recomputed from the parts
    _rewrite(_manifest(out, plan.bag_id), lambda m: m["lambda_histogram"].__setitem__(0, 99))
    _, res = run_bag(str(bag), out, options([]))
    assert res["status"] == "computed"


@pytest.mark.parametrize("entry", ["/etc/passwd", "../../../victim/keep.txt",
                                   "../../bags/{bid}/summary.json", "part-00000.parquet/../x"])
def test_resume_refuses_part_entries_outside(bag, tmp_path, entry):
    """A part listed as a file outside the bag's part directory (every one exists) was
    accepted, and the bag skipped as current."""
    out = tmp_path / "out"
    plan, _ = run_bag(str(bag), out, options([]))
    _outside(tmp_path)
    entry = entry.format(bid=plan.bag_id)

    def edit(m):
        first = m["parts"][0]
        if isinstance(first, str):  # (the manifest before sizes and checksums)
            m["parts"][0] = entry
        else:
            first["name"] = entry
    _rewrite(_manifest(out, plan.bag_id), edit)
    _, res = run_bag(str(bag), out, options([]))
    assert res["status"] == "computed"


@pytest.mark.parametrize("kind", ["fifo", "directory"])
def test_resume_with_a_manifest_that_is_not_a_file(bag, tmp_path, kind):
    """A FIFO as manifest.json hung forever, a directory there gave a traceback: now the bag
    is computed again, at once."""
    out = tmp_path / "out"
    plan, _ = run_bag(str(bag), out, options([]))
    m = _manifest(out, plan.bag_id)
    m.unlink()
    if kind == "fifo":
        os.mkfifo(m)
    else:
        m.mkdir()
        (m / "inner").write_text("x")
    done: dict = {}

    def resume() -> None:
        try:
            done["res"] = run_bag(str(bag), out, options([]))[1]
        except Exception as exc:  # noqa: BLE001 - reported below
            done["error"] = exc
    t = threading.Thread(target=resume, daemon=True)
    t.start()
    t.join(600)  # a hang is forever: this only keeps the suite from blocking with it
    assert "error" not in done, repr(done["error"])
    assert "res" in done, "resume hung on the manifest"
    assert done["res"]["status"] == "computed"
    assert m.is_file() and not m.is_symlink()


# -- 7. replay/validate into an existing --out leave one consistent run ----------------------

def _outs(out: Path) -> dict[str, bytes]:
    return {k: v for k, v in _snapshot(out).items() if not k.startswith(".")}


@pytest.mark.parametrize("stop", [KeyboardInterrupt, OSError])
def test_replay_stopped_after_the_table_leaves_the_earlier_run_whole(bag, bag_b, tmp_path,
                                                                    monkeypatch, stop):
    """Replaying B into A's --out, stopped after the table was written (a stop, a failed plot),
    left B's table beside A's summary and plots: now A's outputs are whole and no staging
    directory is left."""
    from singularity_monitor.commands.main import main
    from singularity_monitor.offline import plots

    out = tmp_path / "out"
    assert main(["replay", str(bag), "--out", str(out)]) == 0
    before = _outs(out)
    assert "margins.parquet" in before and "report.html" in before

    def fail(*_a, **_k):
        raise stop("stopped after the table")
    monkeypatch.setattr(plots, "replay_plots", fail)
    if stop is KeyboardInterrupt:
        with pytest.raises(KeyboardInterrupt):
            _replay(bag_b, out)
    else:
        assert main(["replay", str(bag_b), "--out", str(out)]) == 2
    assert _outs(out) == before
    assert not [p for p in out.parent.iterdir() if ".sm-stage-" in p.name]


def _replay(bag: Path, out: Path):
    from singularity_monitor.commands.main import build_parser
    from singularity_monitor.commands.replay import model_factory
    from singularity_monitor.offline.replay import replay

    args = build_parser().parse_args(["replay", str(bag), "--out", str(out)])
    return replay(bag, out, model_factory(args))


def test_replay_killed_leaves_the_earlier_run_whole(bag, bag_b, tmp_path):
    """SIGKILL while B's table is being written into A's --out: A's outputs stay whole; the
    staging directory it leaves is removed by the next run."""
    import signal
    import time

    from singularity_monitor.commands.main import main

    out = tmp_path / "out"
    assert main(["replay", str(bag), "--out", str(out), "--no-plots"]) == 0
    before = _outs(out)
    repo = resources.share_dir()
    proc = subprocess.Popen([sys.executable, "-m", "singularity_monitor", "replay", str(bag_b),
                             "--out", str(out)], cwd=repo,
                            env=dict(os.environ, PYTHONPATH=str(repo)),
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        while proc.poll() is None:  # kill once the table is in the staging directory
            staged = [p for p in tmp_path.iterdir() if ".sm-stage-" in p.name]
            if staged and (staged[0] / "margins.parquet").exists():
                proc.send_signal(signal.SIGKILL)
                break
            time.sleep(0.005)
        proc.wait()
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == -signal.SIGKILL, "the run ended before the kill; retry"
    assert _outs(out) == before
    assert main(["replay", str(bag_b), "--out", str(out), "--no-plots"]) == 0
    assert not [p for p in tmp_path.iterdir() if ".sm-stage-" in p.name]
    assert _outs(out) != before


def test_replay_refuses_an_out_that_is_not_ours(bag, tmp_path, capsys):
    victim = _outside(tmp_path)
    err = bad_usage(capsys, ["replay", str(bag), "--out", str(victim), "--no-plots"])
    assert "--out" in err and "not deleting" in err
    assert _snapshot(victim) == {"keep.txt": b"not yours\n"}


def test_validate_failed_leaves_the_earlier_run_whole(bag, tmp_path, monkeypatch):
    """validate of B (the reference bag: it has bottlenecks, so plots) into A's --out, stopped
    after B's plots were written, left them beside A's summary."""
    from singularity_monitor.commands.main import main
    from singularity_monitor.offline import report

    out = tmp_path / "out"
    common = ["--exact-steps", "2"]
    assert main(["validate", str(bag), "--out", str(out), *common]) == 0
    before = _outs(out)
    assert "summary.json" in before

    def fail(*_a, **_k):
        raise KeyboardInterrupt
    monkeypatch.setattr(report, "validate_report", fail)
    assert main(["validate", str(resources.reference_bag()), "--out", str(out),
                 *common]) == 130  # a stop
    assert _outs(out) == before
    assert not [p for p in tmp_path.iterdir() if ".sm-stage-" in p.name]


# -- 8. a symlink loop in a bag ------------------------------------------------------------------

def test_bag_with_a_symlink_loop_is_read_by_fleet_as_by_replay(bag, tmp_path):
    import shutil

    from singularity_monitor.commands.main import main

    looped = tmp_path / "looped"
    shutil.copytree(bag, looped)
    (looped / "loop").symlink_to(".", target_is_directory=True)
    assert main(["replay", str(looped), "--out", str(tmp_path / "r"), "--no-plots"]) == 0
    plan, res = run_bag(str(looped), tmp_path / "out", options([]))
    assert res["status"] == "computed", res["row"]["error"]
    ref = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert res["row"]["ticks"] == ref["ticks"]
    assert res["row"]["lambda_min"] == ref["lambda_min"]["min"]


# -- the hostile manifests of the fuzz harness ---------------------------------------------------

def test_hostile_manifests(bag, tmp_path):
    """fuzz_harness.manifest_cases on one finished output: resume serves the parts' own row
    and histogram or recomputes, never a tampered number, never a hang or another error."""
    import shutil

    import fuzz_harness as F

    from singularity_monitor.offline.fleet.resume import Layout, read_current

    clean = tmp_path / "clean"
    opts = options([])
    plan, res = run_bag(str(bag), clean, opts)
    layout = Layout(clean)
    truth = read_current(layout, plan.bag_id, plan.fingerprint, plan.config)
    assert truth is not None and truth["row"] == res["row"]
    tally = F.Tally()
    for k, case in enumerate(F.manifest_cases(json.loads(_manifest(clean, plan.bag_id)
                                                         .read_text()), 60, seed=1616)):
        out = tmp_path / f"case{k}"
        shutil.copytree(clean, out, symlinks=True)
        case.apply(_manifest(out, plan.bag_id), out / "margins" / f"bag={plan.bag_id}",
                   out / "bags" / plan.bag_id)
        F.check_manifest(case, lambda out=out: read_current(Layout(out), plan.bag_id,
                                                            plan.fingerprint, plan.config),
                         truth, tally)
        shutil.rmtree(out)
    assert not tally.violations, tally.violations
    assert tally.outcomes.get("manifest: recomputed", 0) >= 40, tally.outcomes
