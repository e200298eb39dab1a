"""fleet's command line on bad input: one line on stderr, exit code 2, before any cluster is
started and without blocking (a FIFO as --urdf). Real files; the command runs as a
subprocess where a hang is the old failure."""
from __future__ import annotations

import os
import subprocess
import sys

import pace
from paths import REPO


def _fleet(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    timeout = pace.timeout(timeout)  # stated for a quiet machine
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "singularity_monitor", "fleet", *argv],
                          cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout)


def _one_line(proc: subprocess.CompletedProcess, needle: str) -> None:
    err = proc.stderr.strip()
    assert proc.returncode == 2, err
    assert len(err.splitlines()) == 1 and "Traceback" not in err, err
    assert needle in err, err


def test_a_fifo_as_urdf_is_refused_without_blocking(tmp_path):
    # Before: fleet read --urdf with open().read(): a FIFO with no writer blocked for ever.
    fifo = tmp_path / "robot.urdf"
    os.mkfifo(fifo)
    proc = _fleet(str(tmp_path / "bag"), "--out", str(tmp_path / "out"), "--urdf", str(fifo),
                  "--base", "a", "--tip", "b")  # the guard, not a timing: the timeout is a cap
    _one_line(proc, "FIFO")
    assert not (tmp_path / "out").exists()


def test_an_oversized_or_binary_urdf_is_one_line(tmp_path):
    big = tmp_path / "big.urdf"
    with open(big, "wb") as f:
        f.truncate(10 * 1024 * 1024 + 1)
    _one_line(_fleet(str(tmp_path / "bag"), "--urdf", str(big), "--base", "a", "--tip", "b"),
              "over the")
    binary = tmp_path / "bin.urdf"
    binary.write_bytes(b"<robot \xff\xfe>")
    _one_line(_fleet(str(tmp_path / "bag"), "--urdf", str(binary), "--base", "a", "--tip", "b"),
              "not UTF-8")


def test_no_bag_matches_before_any_cluster_is_started(tmp_path):
    # Before: the embedded LocalCluster (a worker process per core) was started, then the
    # glob found nothing. Now the glob comes first: distributed is not even imported.
    script = ("import sys\n"
              "from singularity_monitor.commands.main import main\n"
              f"code = main(['fleet', {str(tmp_path / 'nothing*')!r}, '--out', "
              f"{str(tmp_path / 'out')!r}])\n"
              "print(code, 'distributed' in sys.modules)\n")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=pace.timeout(120))
    assert proc.stdout.split() == ["2", "False"], (proc.stdout, proc.stderr)
    err = proc.stderr.strip()
    assert len(err.splitlines()) == 1 and "no bag matches" in err, err
