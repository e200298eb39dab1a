"""Every console script that setup.py installs (what `ros2 run singularity_monitor <exe>` runs)
resolves to a callable, and `<exe> --help` works through it."""
from __future__ import annotations

import importlib
import re
import subprocess
import sys

import pace
from paths import REPO


def _entry_points() -> list[tuple[str, str, str]]:
    text = (REPO / "setup.py").read_text()
    found = re.findall(r'f"(\w+) = \{PACKAGE\}\.([\w.]+):(\w+)"', text)
    assert len(found) >= 7, "console_scripts entries not found in setup.py"
    return [(exe, f"singularity_monitor.{module}", func) for exe, module, func in found]


def test_every_console_script_resolves():
    for exe, module, func in _entry_points():
        target = getattr(importlib.import_module(module), func, None)
        assert callable(target), f"{exe}: {module}:{func} is not callable"


def test_every_command_has_help():
    for exe, _, _ in _entry_points():
        proc = subprocess.run([sys.executable, "-m", "singularity_monitor", exe, "--help"],
                              cwd=REPO, capture_output=True, text=True, timeout=pace.timeout(60))
        assert proc.returncode == 0, proc.stderr
        assert "usage:" in proc.stdout and "Traceback" not in proc.stderr


def test_negative_positions_need_no_equals_sign():
    """`--positions -0.3,...` (what a user types) means the same as `--positions=-0.3,...`."""
    import json

    q = "-0.3,0.2,1.0,-1.2,0.5,-0.8,0.1"
    outs = []
    for args in (["--positions", q], [f"--positions={q}"]):
        proc = subprocess.run([sys.executable, "-m", "singularity_monitor", "analyze", *args,
                               "--json"], cwd=REPO, capture_output=True, text=True,
                               timeout=pace.timeout(60))
        assert proc.returncode == 0, proc.stderr
        outs.append(json.loads(proc.stdout))
    assert outs[0] == outs[1]
