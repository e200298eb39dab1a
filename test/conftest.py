"""Shared fixtures. ROS isolation is set here, before any test imports rclpy: a domain id of
this test process's own (so parallel runs on one machine never see each other) and discovery
limited to localhost. A ROS_DOMAIN_ID or ROS_AUTOMATIC_DISCOVERY_RANGE that the user set wins
(`ROS_DOMAIN_ID=42 make test`); the header of the pytest run says which domain is used.

Before the first test the margin kernels are compiled once (`python -m singularity_monitor
warm-up`, timed and printed): no test's deadline then has to cover a cold numba compile, and
the deadlines stretch with the machine's load (pace.py)."""
from __future__ import annotations

import os

#: where each isolation setting came from, for the report header.
_ROS_ISOLATION = {
    name: "set by the user" if os.environ.get(name) else "the suite's default"
    for name in ("ROS_DOMAIN_ID", "ROS_AUTOMATIC_DISCOVERY_RANGE")}
if not os.environ.get("ROS_DOMAIN_ID"):
    os.environ["ROS_DOMAIN_ID"] = str(120 + os.getpid() % 100)  # 120..219, below 232
if not os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE"):
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
# The venv prefix holds share/ament_index and the .msg files (the wheels do not set this).
os.environ.setdefault("AMENT_PREFIX_PATH", __import__("sys").prefix)

import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import pace  # noqa: E402
import pytest  # noqa: E402

REPO = Path(__file__).resolve().parent.parent


def pytest_report_header(config):
    return [f"{name}={os.environ[name]} ({origin})" for name, origin in _ROS_ISOLATION.items()]


@pytest.fixture(scope="session", autouse=True)
def warm_kernels(request) -> float:
    """Fills numba's cache for the source tree before the first test (seconds it took; 0
    with SINGULARITY_MONITOR_WARM_CACHE=0). A subprocess, as a user's first command: the
    cache it writes serves this process and every command the tests start."""
    if os.environ.get("SINGULARITY_MONITOR_WARM_CACHE", "1") == "0":
        return 0.0
    env = dict(os.environ, PYTHONPATH=str(REPO))
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "singularity_monitor", "warm-up"], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=pace.timeout(1800))
    took = time.perf_counter() - start
    report = request.config.pluginmanager.getplugin("terminalreporter")
    capture = request.config.pluginmanager.getplugin("capturemanager")
    if report is not None and capture is not None:
        with capture.global_and_fixture_disabled():  # shown, not captured with the first test
            report.write_line(f"\nwarm-up before the tests ({took:.1f} s, CPU share "
                              f"{pace.cpu_share():.2f}): {proc.stdout.strip()}")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return took


@pytest.fixture(scope="session")
def pr2_chain():
    from singularity_monitor import resources
    from singularity_monitor.core.urdf import load_urdf

    d = resources.pr2_defaults()
    return load_urdf(resources.pr2_urdf()).chain(d["base_link"], d["tip_link"])


@pytest.fixture
def rng():
    return np.random.default_rng(20261213)


@pytest.fixture
def ros_context():
    """A private rclpy Context, initialised for one test and shut down after it."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)
