"""Issue 10 item 12: every command-line error is one line on stderr and exit 2.

argparse printed its usage block plus the error (7 lines) for ``--lambda0 -1``, ``--reference
bogus`` or a missing value; ``--positions -inf,...`` said "expected one argument"; a malformed
``--params-file`` gave rcl's log line and ours. In-process through commands.main.main, and as
subprocesses for the ROS commands (rcl's own output goes to file descriptor 2)."""
from __future__ import annotations

import os
import subprocess
import sys

import pace
import pytest
from cli_checks import one_line
from paths import REPO

from singularity_monitor.commands.main import main

pytestmark = pytest.mark.ros

Q7 = "0.3,0.2,0.5,-1.2,0.4,-0.8,0.1"


@pytest.mark.parametrize("args, words", [
    (["analyze", "--lambda0", "-1", "--positions", Q7], ["--lambda0", ">= 0"]),
    (["analyze", "--reference", "bogus", "--positions", Q7], ["--reference", "bogus"]),
    (["analyze", "--positions"], ["--positions", "expected one argument"]),
    (["analyze"], ["--positions", "required"]),
    (["analyze", "--positions", Q7, "--bogus"], ["unrecognized", "--bogus"]),
    (["replay"], ["BAG", "required"]),
    (["validate", "--exact-steps", "0"], ["--exact-steps"]),
    (["play", "bags/reference", "--rate", "inf"], ["--rate"]),
    (["nonsense"], ["invalid choice"]),
    ([], ["required"]),
    (["analyze", "--positions", Q7, "--ros-args", "-p", "x:=1"], ["takes no --ros-args"]),
])
def test_usage_errors_are_one_line(capsys, args, words):
    with pytest.raises(SystemExit) as info:
        main(args)
    _, err = capsys.readouterr()
    one_line(info.value.code, err, *words)


@pytest.mark.parametrize("value, words", [
    ("-inf,0,0,0,0,0,0", ["finite"]),
    ("-nan,0,0,0,0,0,0", ["finite"]),
    ("-x,0", ["not a comma-separated list"]),
])
def test_positions_starting_with_a_dash_need_no_equals_sign(capsys, value, words):
    # Before: "argument --positions: expected one argument" for -inf and -nan.
    code = main(["analyze", "--positions", value])
    _, err = capsys.readouterr()
    one_line(code, err, *words)


def test_negative_positions_still_work(capsys):
    assert main(["analyze", "--positions", "-0.3,-0.2,0.5,-1.2,0.4,-0.8,0.1", "--json"]) == 0
    out, _ = capsys.readouterr()
    assert '"lambda_min"' in out


def _ros(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    timeout = pace.timeout(timeout)  # stated for a quiet machine
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "singularity_monitor", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("text, words", [
    ("a: [1, 2\n", ["params file", "not valid YAML", "line"]),             # our YAML check
    ("/**:\n  ros__parameters:\n    x: [1, \"a\"]\n", ["same type"]),     # rcl's own refusal
    ("just a string\n", ["not a YAML mapping"]),
])
def test_malformed_params_file_is_one_line(tmp_path, text, words):
    path = tmp_path / "params.yaml"
    path.write_text(text)
    proc = _ros("monitor", "--ros-args", "--params-file", str(path))
    one_line(proc.returncode, proc.stderr, *words)


def test_params_file_fifo_is_refused_without_waiting(tmp_path):
    fifo = tmp_path / "params.yaml"
    os.mkfifo(fifo)
    proc = _ros("tracer", "--ros-args", "--params-file", str(fifo))
    one_line(proc.returncode, proc.stderr, "FIFO")
