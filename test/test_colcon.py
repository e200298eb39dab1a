"""BUILD TEST (required, runs in `make test`): `colcon build` the package into a temporary
workspace, find the installed `analyze` executable the way `ros2 run singularity_monitor analyze`
does (ament_index get_package_prefix + lib/<package>/<executable>), and run it from there with
the installed copy of the package (not the source checkout) on the import path.

Takes ~15 s: the build is ~2 s, the first run of the installed copy compiles the numba kernels.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import REPO
from robots import PinArm, arm_case, our_chain, pin_lambda_min

PACKAGE = "singularity_monitor"
VENV_BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    colcon = shutil.which("colcon", path=str(VENV_BIN)) or shutil.which("colcon")
    if colcon is None:
        pytest.fail("colcon is not installed (colcon-common-extensions is in requirements.txt)")
    ws = tmp_path_factory.mktemp("colcon_ws")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    proc = subprocess.run(
        [colcon, "--log-base", str(ws / "log"), "build", "--base-paths", str(REPO),
         "--build-base", str(ws / "build"), "--install-base", str(ws / "install"),
         "--merge-install", "--event-handlers", "console_direct-"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 package finished" in proc.stdout, proc.stdout
    return ws / "install"


def installed_env(install: Path) -> dict[str, str]:
    """What sourcing install/setup.bash gives a Python package: prefix and site-packages."""
    site = install / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(site)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join([str(install), sys.prefix])
    return env


def find_executable(install: Path, name: str, monkeypatch) -> Path:
    from ament_index_python.packages import get_package_prefix

    monkeypatch.setenv("AMENT_PREFIX_PATH", installed_env(install)["AMENT_PREFIX_PATH"])
    prefix = Path(get_package_prefix(PACKAGE))
    assert prefix == install
    exe = prefix / "lib" / PACKAGE / name
    assert exe.is_file() and os.access(exe, os.X_OK), exe
    return exe


def test_installed_layout(workspace):
    share = workspace / "share" / PACKAGE
    assert (share / "package.xml").is_file()
    assert (share / "urdf" / "pr2_left_arm.urdf").is_file()
    assert (share / "config" / "pr2_left_arm.yaml").is_file()
    assert (workspace / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    for name in ("analyze", "monitor", "tracer", "replay", "play", "validate", "demo"):
        assert (workspace / "lib" / PACKAGE / name).is_file(), name


def test_ros2_run_style_analyze(workspace, monkeypatch, tmp_path):
    exe = find_executable(workspace, "analyze", monkeypatch)
    env = installed_env(workspace)
    # Run away from the source tree so only the installed copy can be imported.
    help_proc = subprocess.run([str(exe), "--help"], cwd=tmp_path, env=env, capture_output=True,
                               text=True, timeout=60)
    assert help_proc.returncode == 0, help_proc.stderr
    assert "--positions" in help_proc.stdout and "Theorem 1" in help_proc.stdout

    where = subprocess.run(
        [sys.executable, "-c", "import singularity_monitor.resources as r; "
         "print(r.__file__); print(r.share_dir())"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=60)
    module_file, share = where.stdout.split()
    assert Path(module_file).is_relative_to(workspace), module_file
    assert Path(share) == workspace / "share" / PACKAGE

    q = np.array([0.3, 0.2, 1.0, -1.2, 0.5, -0.8, 0.1])
    proc = subprocess.run([str(exe), "--positions", ",".join(map(str, q)), "--json"],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    text, base, tip = arm_case("pr2")
    chain = our_chain(text, base, tip)
    lam = pin_lambda_min(PinArm(text, base, tip, chain.names), q, "spatial", [0, 1, 2, 3, 4, 5])
    assert doc["lambda_min"] == pytest.approx(lam, rel=1e-9)
    assert [j["name"] for j in doc["joints"]] == chain.names
    assert len(doc["virtual_joints"]) == 6 * (chain.n + 1)

    bad = subprocess.run([str(exe), "--positions", "0,0"], cwd=tmp_path, env=env,
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
