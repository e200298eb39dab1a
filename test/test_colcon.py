"""BUILD TEST (marked `build`, runs in `make test`; `pytest -m "not build"` leaves it out):
`colcon build` the package into a temporary workspace with the Python that runs the suite (so
`make test PY=3.12` builds and runs under 3.12), find the installed executables the way
`ros2 run singularity_monitor <exe>` does (ament_index get_package_prefix +
lib/<package>/<executable>), and run them from there with the installed copy of the package
(not the source checkout) on the import path. A second build uses --symlink-install.

The build fills numba's cache for the installed copy (setup.py): the first run after it loads
every kernel and compiles none, which NUMBA_DEBUG_CACHE's log shows (no timing here: the
seconds are in bench/bench_first_run.py). Takes ~15-25 s.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pace
import pytest
from paths import REPO
from robots import PinArm, arm_case, our_chain, pin_lambda_min

pytestmark = [pytest.mark.build, pytest.mark.ros, pytest.mark.slow]

PACKAGE = "singularity_monitor"
VENV_BIN = Path(sys.executable).parent
#: every command is an installed executable (commands/main.py's COMMANDS)
EXECUTABLES = tuple(__import__("singularity_monitor.commands.main",
                               fromlist=["COMMANDS"]).COMMANDS)
SITE = Path("lib") / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"


def colcon_build(ws: Path, *extra: str) -> Path:
    colcon = shutil.which("colcon", path=str(VENV_BIN)) or shutil.which("colcon")
    if colcon is None:
        pytest.fail("colcon is not installed (colcon-common-extensions is in requirements.txt)")
    env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
    env["PATH"] = f"{VENV_BIN}{os.pathsep}{env.get('PATH', '')}"
    proc = subprocess.run(
        [colcon, "--log-base", str(ws / "log"), "build", "--base-paths", str(REPO),
         "--build-base", str(ws / "build"), "--install-base", str(ws / "install"),
         "--merge-install", "--event-handlers", "console_direct-", *extra],
        cwd=ws, env=env, capture_output=True, text=True, timeout=pace.timeout(300))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "1 package finished" in proc.stdout, proc.stdout
    assert "numba cache not filled" not in proc.stdout + proc.stderr, proc.stderr
    return ws / "install"


@pytest.fixture(scope="module")
def workspace(tmp_path_factory):
    return colcon_build(tmp_path_factory.mktemp("colcon_ws"))


@pytest.fixture(scope="module")
def symlink_workspace(tmp_path_factory):
    return colcon_build(tmp_path_factory.mktemp("colcon_ws_symlink"), "--symlink-install")


def installed_env(install: Path) -> dict[str, str]:
    """What sourcing install/setup.bash gives a Python package: prefix and import path (the
    build directory first for a --symlink-install build, as colcon's hook puts it)."""
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "NUMBA_DEBUG_CACHE")}
    paths = [str(install / SITE)]
    develop = install.parent / "build" / PACKAGE
    if (develop / PACKAGE).is_symlink():
        paths.insert(0, str(develop))
    env["PYTHONPATH"] = os.pathsep.join(paths)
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


def run(exe: Path, *args: str, install: Path, cwd: Path, timeout: float = 120,
        **env_extra: str) -> subprocess.CompletedProcess:
    env = installed_env(install) | env_extra
    return subprocess.run([str(exe), *args], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=pace.timeout(timeout))


def test_installed_layout(workspace):
    share = workspace / "share" / PACKAGE
    for rel in ("package.xml", "urdf/pr2_left_arm.urdf", "config/pr2_left_arm.yaml",
                "config/monitor.yaml", "config/monitor_template.yaml",
                "config/plotjuggler_monitor.xml",
                "config/foxglove_monitor.json", "config/diagnostic_aggregator.yaml",
                "launch/monitor.launch.py", "bags/reference/metadata.yaml"):
        assert (share / rel).is_file(), rel
    assert sorted(p.name for p in (share / "docs").iterdir()) == \
        sorted(p.name for p in (REPO / "docs").glob("*.md"))
    assert (workspace / "share" / "ament_index" / "resource_index" / "packages" / PACKAGE).is_file()
    for name in EXECUTABLES:
        assert (workspace / "lib" / PACKAGE / name).is_file(), name


def test_ros2_run_style_analyze(workspace, monkeypatch, tmp_path):
    exe = find_executable(workspace, "analyze", monkeypatch)
    # Run away from the source tree so only the installed copy can be imported.
    help_proc = run(exe, "--help", install=workspace, cwd=tmp_path)
    assert help_proc.returncode == 0, help_proc.stderr
    assert "--positions" in help_proc.stdout and "Theorem 1" in help_proc.stdout
    assert help_proc.stdout.startswith(f"usage: ros2 run {PACKAGE} analyze ")

    where = subprocess.run(
        [sys.executable, "-c", "import singularity_monitor.resources as r; "
         "print(r.__file__); print(r.share_dir())"],
        cwd=tmp_path, env=installed_env(workspace), capture_output=True, text=True,
        timeout=pace.timeout(60))
    module_file, share = where.stdout.split()
    assert Path(module_file).is_relative_to(workspace), module_file
    assert Path(share) == workspace / "share" / PACKAGE

    q = np.array([0.3, 0.2, 1.0, -1.2, 0.5, -0.8, 0.1])
    proc = run(exe, "--positions", ",".join(map(str, q)), "--json", install=workspace,
               cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    text, base, tip = arm_case("pr2")
    chain = our_chain(text, base, tip)
    lam = pin_lambda_min(PinArm(text, base, tip, chain.names), q, "spatial", [0, 1, 2, 3, 4, 5])
    assert doc["lambda_min"] == pytest.approx(lam, rel=1e-9)
    assert [j["name"] for j in doc["joints"]] == chain.names
    assert len(doc["virtual_joints"]) == 6 * (chain.n + 1)

    bad = run(exe, "--positions", "0,0", install=workspace, cwd=tmp_path)
    assert bad.returncode == 2 and "Traceback" not in bad.stderr
    assert [line.split(": error: ")[0] for line in bad.stderr.splitlines()] == \
        [f"ros2 run {PACKAGE} analyze"]


def test_every_executable_has_help_naming_how_it_was_run(workspace, tmp_path):
    docs = workspace / "share" / PACKAGE / "docs"
    for name in EXECUTABLES:
        proc = run(workspace / "lib" / PACKAGE / name, "--help", install=workspace, cwd=tmp_path)
        assert proc.returncode == 0 and "Traceback" not in proc.stderr, (name, proc.stderr)
        assert proc.stdout.startswith(f"usage: ros2 run {PACKAGE} {name}"), proc.stdout[:80]
        # --help's "docs/x.md" pointers are the installed files
        for word in proc.stdout.split():
            word = word.lstrip("(").rstrip(".,;)")  # a pointer may sit in parentheses
            if "docs/" in word and word.endswith(".md"):
                path = Path(word)
                assert path.is_absolute() and path.is_file() and path.parent == docs, word


def test_first_runs_after_the_build_compile_nothing(workspace, tmp_path):
    """numba's cache log: every kernel the first analyze / replay / validate needs is loaded
    from the cache that the build filled; none is compiled and saved."""
    lib = workspace / "lib" / PACKAGE
    bag = workspace / "share" / PACKAGE / "bags" / "reference"
    for args in ((lib / "analyze", "--positions", "0.3,0.2,1.0,-1.2,0.5,-0.8,0.1"),
                 (lib / "replay", str(bag), "--out", str(tmp_path / "r"), "--no-plots"),
                 (lib / "validate", str(bag), "--out", str(tmp_path / "v"), "--no-plots",
                  "--exact-steps", "2")):
        proc = run(*args, install=workspace, cwd=tmp_path, NUMBA_DEBUG_CACHE="1")
        assert proc.returncode == 0, proc.stderr
        assert "[cache] data loaded" in proc.stdout, args[0].name
        saved = [line for line in proc.stdout.splitlines() if "[cache] data saved" in line]
        assert saved == [], (args[0].name, saved)
    assert (tmp_path / "r" / "margins.parquet").is_file()


def test_monitor_runs_and_stops_on_sigint(workspace, tmp_path, ros_context):
    """The installed node runs (rclpy under this Python): it is discovered publishing its
    per-tick topics, and a Ctrl-C then stops it with exit 0."""
    import rclpy

    env = installed_env(workspace)
    proc = subprocess.Popen(
        [str(workspace / "lib" / PACKAGE / "monitor"), "--ros-args", "--params-file",
         str(workspace / "share" / PACKAGE / "config" / "monitor.yaml")],
        cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    node = rclpy.create_node("colcon_test", context=ros_context)
    try:
        end = time.monotonic() + 60
        while node.count_publishers(f"/{PACKAGE}/geometry_margins") == 0:
            assert proc.poll() is None, proc.communicate()
            assert time.monotonic() < end, "the installed monitor was not discovered"
            time.sleep(0.1)
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=pace.timeout(30))
    finally:
        node.destroy_node()
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0, err
    assert "Traceback" not in out + err


def test_symlink_install_runs_the_source_and_compiles_nothing(symlink_workspace, tmp_path,
                                                              monkeypatch):
    exe = find_executable(symlink_workspace, "analyze", monkeypatch)
    proc = run(exe, "--positions", "0.3,0.2,1.0,-1.2,0.5,-0.8,0.1", install=symlink_workspace,
               cwd=tmp_path, NUMBA_DEBUG_CACHE="1")
    assert proc.returncode == 0, proc.stderr
    assert "[cache] data loaded" in proc.stdout
    assert "[cache] data saved" not in proc.stdout
    where = subprocess.run(
        [sys.executable, "-c", "import singularity_monitor as m; print(m.__file__)"],
        cwd=tmp_path, env=installed_env(symlink_workspace), capture_output=True, text=True,
    timeout=pace.timeout(60))
    assert Path(where.stdout.strip()).resolve() == REPO / PACKAGE / "__init__.py"
    share = symlink_workspace / "share" / PACKAGE
    assert (share / "launch" / "monitor.launch.py").resolve() == \
        REPO / "launch" / "monitor.launch.py"
