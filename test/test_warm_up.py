"""The monitor compiles every kernel before its first message (monitor_state.warm_up).

A kernel first compiled on a message holds the GIL for seconds (tens of seconds for the
certified kernels on a cold cache): joint_states overflow and the ticks stop. The check runs
in a fresh interpreter (numba's dispatchers start without signatures there): after warm_up,
a tick, the slow thread's exact margins and a witness search add no new compilation.
"""
from __future__ import annotations

import json
import subprocess
import sys

import pace
from paths import REPO

SCRIPT = r"""
import json
import numpy as np
from singularity_monitor import resources
from singularity_monitor.core import kinematics as K
from singularity_monitor.core.kernels import exact_margins as KM, exact_stepping as KX
from singularity_monitor.core.kernels import tick as KT, witness as KW
from singularity_monitor.live.monitor_state import MonitorConfig, MonitorState, warm_up

def signatures():
    out = {}
    for mod in (KT, KM, KX, KW, K):
        for name in dir(mod):
            f = getattr(mod, name)
            if hasattr(f, "signatures") and hasattr(f, "py_func"):
                out[f"{mod.__name__}.{name}"] = len(f.signatures)
    return out

warm_up()
before = signatures()
s = MonitorState(MonitorConfig(base_link="torso_lift_link", tip_link="l_gripper_tool_frame",
                               joint_uncertainty=0.6, translation_uncertainty=0.01,
                               exact_rate=0.0))
assert s.set_robot_description(resources.pr2_urdf().read_text()) is None
q = [0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1]
m = s.on_joint_state(list(s.model.chain.names), q, now=0.0)
r = s.slow.compute(s.model, np.array(q), 1)
assert r.error is None and r.exact is not None and r.witness is not None, r
print(json.dumps({"before": before, "after": signatures()}))
"""


def test_every_kernel_of_a_tick_and_the_slow_thread_is_compiled_at_start_up():
    out = subprocess.run([sys.executable, "-c", SCRIPT], cwd=REPO, capture_output=True,
                         text=True, timeout=pace.timeout(600))
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    grew = {k: (v, got["after"][k]) for k, v in got["before"].items() if got["after"][k] > v}
    assert not grew, f"compiled on the first message, not at start-up: {grew}"
    for name in ("tick.tick_kernel", "exact_margins.exact_kernel", "witness.witness_kernel"):
        assert got["before"][f"singularity_monitor.core.kernels.{name}"] >= 1


FIRST_COMMANDS = r"""
import contextlib, io, json, sys, tempfile
from numba.core.dispatcher import Dispatcher
from singularity_monitor import resources
from singularity_monitor.commands.main import main
from singularity_monitor.live.monitor_state import warm_up

warm_up()  # what the monitor node compiles at start-up
with tempfile.TemporaryDirectory() as out, contextlib.redirect_stdout(io.StringIO()):
    assert main(["analyze", "--positions", "0.3,0.2,1.0,-1.2,0.5,-0.8,0.1", "--json"]) == 0
    assert main(["replay", str(resources.reference_bag()), "--out", out + "/r", "--no-plots",
                 "--csv"]) == 0
    assert main(["validate", str(resources.reference_bag()), "--out", out + "/v",
                 "--no-plots", "--exact-steps", "2"]) == 0
missed = {}
for name, mod in list(sys.modules.items()):
    if name.startswith("singularity_monitor"):
        for attr, f in vars(mod).items():
            if isinstance(f, Dispatcher) and sum(f.stats.cache_misses.values()):
                missed[f"{name}.{attr}"] = sum(f.stats.cache_misses.values())
print(json.dumps(missed))
"""


def test_after_the_warm_up_the_first_commands_compile_nothing():
    """The session's warm-up (conftest.py: `python -m singularity_monitor warm-up`, what make
    venv and colcon build run) leaves nothing to compile for the monitor's start, analyze,
    replay and validate in a fresh interpreter: every kernel they call is a hit in numba's
    cache."""
    out = subprocess.run([sys.executable, "-c", FIRST_COMMANDS], cwd=REPO, capture_output=True,
                         text=True, timeout=pace.timeout(600))
    assert out.returncode == 0, out.stderr
    missed = json.loads(out.stdout.strip().splitlines()[-1])
    assert not missed, f"compiled by a first command, not by the warm-up: {missed}"


def test_warm_up_refuses_a_bad_process_count(capsys):
    from cli_checks import bad_usage

    assert "--jobs" in bad_usage(capsys, ["warm-up", "--jobs", "0"])
