"""The offline commands run where no ROS runtime exists: running them never imports rclpy
(checked in a fresh interpreter). The import rules of every layer: test_layers.py."""
from __future__ import annotations

import subprocess
import sys

import pace
from paths import REPO


def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True,
                          timeout=pace.timeout(120))


def test_offline_commands_run_without_rclpy(tmp_path):
    code = (
        "import sys; from singularity_monitor.commands.main import main; "
        "assert main(['analyze', '--positions', '0.3,0.2,1.0,-1.2,0.5,-0.8,0.1', '--json']) == 0; "
        f"assert main(['replay', 'bags/reference', '--out', {str(tmp_path / 'r')!r}, "
        "'--no-plots']) == 0; "
        "print('rclpy' in sys.modules, file=sys.stderr)")
    proc = _run(code)
    assert proc.returncode == 0, proc.stderr
    assert proc.stderr.strip().splitlines()[-1] == "False"
