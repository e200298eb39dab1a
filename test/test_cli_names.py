"""Names the user types or reads: --lambda0 also spelled as the parameter (--lambda-0,
--lambda_0); usage lines naming the command as it was run; the suite's ROS isolation yielding
to a ROS_DOMAIN_ID the user set."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pace
import pytest
from paths import REPO

from singularity_monitor.commands.main import invoked_as

Q = "0.3,0.2,1.0,-1.2,0.5,-0.8,0.1"


def _analyze(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "singularity_monitor", "analyze", "--positions",
                           Q, "--json", *args], cwd=REPO, capture_output=True, text=True,
                          timeout=pace.timeout(60))


def test_lambda0_spellings_mean_the_same():
    docs = []
    for option in ("--lambda0", "--lambda-0", "--lambda_0"):
        proc = _analyze(option, "0.02")
        assert proc.returncode == 0, proc.stderr
        docs.append(json.loads(proc.stdout))
    assert docs[0]["lambda_0"] == 0.02 and docs[0] == docs[1] == docs[2]
    bad = _analyze("--lambda_0", "-1")
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert bad.stderr.splitlines()[-1].startswith("python -m singularity_monitor analyze: error:")


@pytest.mark.parametrize("argv0, prog", [
    ("/ws/install/lib/singularity_monitor/analyze", "ros2 run singularity_monitor analyze"),
    ("/home/u/.local/bin/replay", "replay"),
])
def test_console_script_usage_names_how_it_was_run(argv0, prog):
    assert invoked_as(argv0) == prog


def test_python_m_usage_line():
    proc = subprocess.run([sys.executable, "-m", "singularity_monitor", "replay", "--help"],
                          cwd=REPO, capture_output=True, text=True, timeout=pace.timeout(60))
    assert proc.stdout.startswith("usage: python -m singularity_monitor replay ")


@pytest.mark.parametrize("user_value", [None, "42"])
def test_suite_ros_domain_id_yields_to_the_user(user_value):
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    if user_value is not None:
        env["ROS_DOMAIN_ID"] = user_value
    proc = subprocess.run(
        [sys.executable, "-c", "import os, sys; sys.path.insert(0, 'test'); import conftest; "
         "print(os.environ['ROS_DOMAIN_ID'])"],
        cwd=REPO, env=env, capture_output=True, text=True, timeout=pace.timeout(60))
    assert proc.returncode == 0, proc.stderr
    value = int(proc.stdout.strip())
    if user_value is None:
        assert 120 <= value < 220
    else:
        assert value == int(user_value)
