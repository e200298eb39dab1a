"""Issue 10 item 13: OSQP's refusal is surfaced, and play never waits out a jump in log time.

* OSQP validates the data of ``update()`` and, when it refuses (a bound beyond its 1e30
  infinity, a NaN), prints one line and keeps the previous problem, which ``solve()`` then
  reports "solved": the arm froze while "0 unsolved QPs" was reported. A step with such data
  is now not solved and counted, and the solver is not left poisoned for the next step.
* ``play`` on a bag whose log times jump 30 years waited ~3 years even with ``--rate 10``:
  a gap beyond ``--max-gap`` is skipped with a warning.
"""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pace
import pytest
from paths import REPO

pytestmark = pytest.mark.ros


def test_refused_qp_data_is_an_unsolved_step(pr2_chain):
    from singularity_monitor.core.tracer import IkQp, Lissajous, Tracer, tip_position

    theta = np.array([1.489, 0.884, 0.107, -1.327, 0.115, -0.423, -0.55])
    qp = IkQp(pr2_chain)
    jac = np.random.default_rng(7).uniform(-1, 1, (3, 7))
    assert qp.solve(theta, jac, np.ones(3), theta).solved
    for rhs in (np.full(3, 1e308), np.full(3, np.inf), np.array([0.0, np.nan, 0.0])):
        sol = qp.solve(theta, jac, rhs, theta)
        assert not sol.solved and "refused" in sol.status
        assert np.array_equal(sol.qdot, np.zeros(7))
    assert qp.solve(theta, jac, np.ones(3), theta).solved  # not poisoned by the NaN
    # A whole tracer on a curve no QP can follow: every step is counted as unsolved.
    curve = Lissajous((0.0, 0.0, 0.0), (1e308, 1e308, 1e308), 0.5, (1, 2, 3), 0.0)
    tracer = Tracer(pr2_chain, curve.through(tip_position(pr2_chain, theta)), theta)
    for _ in range(5):
        r = tracer.step()
        assert not r.solved
    assert tracer.unsolved == 5  # before: 0
    np.testing.assert_array_equal(tracer.theta, theta)


def test_huge_amplitude_parameter_is_refused_by_the_declaration():
    from singularity_monitor.core.tracer_config import TracerConfig
    from singularity_monitor.errors import ConfigError

    with pytest.raises(ConfigError, match="amplitude"):
        TracerConfig.from_values({"amplitude": [1e308, 1e308, 1e308]})


def test_play_skips_a_30_year_jump_in_log_time(tmp_path):
    from singularity_monitor.data.bag import BagReader, BagWriter

    ref = list(BagReader(REPO / "bags" / "reference").messages(topics=["/joint_states"]))[:6]
    t0 = ref[0][2]
    year = 365 * 24 * 3600 * 10**9
    times = [t0, t0 + 10**6, t0 + 2 * 10**6, t0 + 30 * year, t0 + 30 * year + 10**6,
             t0 + 30 * year + 2 * 10**6]
    bag = tmp_path / "jump"
    with BagWriter(bag) as w:
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for (_, _, _, data), t in zip(ref, times):
            w.write("/joint_states", data, t)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    # Before: a wait of 30 years / 10; the timeout is the test's guard against that hang.
    proc = subprocess.run([sys.executable, "-m", "singularity_monitor", "play", str(bag),
                           "--rate", "10"], cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=pace.timeout(120))
    assert proc.returncode == 0, proc.stderr
    assert "published 6 messages on 1 topics, 1 log-time gap skipped" in proc.stdout
    assert "gap skipped" in proc.stderr and "--max-gap 10 s" in proc.stderr
