"""Every console script that setup.py installs (what `ros2 run singularity_monitor <exe>` runs)
resolves to a callable, and `<exe> --help` works through it."""
from __future__ import annotations

import importlib
import re
import subprocess
import sys

from conftest import REPO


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
                              cwd=REPO, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        assert "usage:" in proc.stdout and "Traceback" not in proc.stderr
