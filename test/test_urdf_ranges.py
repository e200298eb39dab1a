"""Issue 10 items 3 and 5: every number a URDF gives is finite and within its documented
physical range, axes are normalised without overflow, a kernel failure is a KinematicsError
(exit 2, one line), and a --urdf that is not a regular file is refused without blocking or
reading without bound. Real files, FIFOs and devices; the CLI in-process or as a subprocess."""
from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pace
import pytest
from paths import REPO
from robots import pr2_arm_text

from singularity_monitor.commands.main import main
from singularity_monitor.core.margins import MarginModel
from singularity_monitor.core.urdf import UrdfError, load_urdf, parse_urdf
from singularity_monitor.errors import KinematicsError

BASE, TIP = "torso_lift_link", "l_gripper_tool_frame"
Q = np.array([0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1])
ELBOW_AXIS = '<joint name="l_elbow_flex_joint" type="revolute">'


def pr2_with(old: str, new: str, after: str = ELBOW_AXIS) -> str:
    """The PR2 arm URDF with the first ``old`` after ``after`` replaced by ``new``."""
    text = pr2_arm_text()
    k = text.index(after)
    j = text.index(old, k)
    return text[:j] + new + text[j + len(old):]


def cli(capsys, *args: str) -> tuple[int, str, str]:
    code = main(list(args))
    out, err = capsys.readouterr()
    return code, out, err


def one_line_error(code: int, err: str, *words: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2 and len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w.lower() in lines[0].lower(), lines[0]
    return lines[0]


def test_huge_axis_is_normalised_without_overflow():
    # Before: |(0, 1e308, 1e308)| overflowed to inf, the axis became 0 and lambda_min ~ -1e-16.
    big = parse_urdf(pr2_with('<axis xyz="0 1 0"/>', '<axis xyz="0 1e308 1e308"/>'))
    unit = parse_urdf(pr2_with('<axis xyz="0 1 0"/>', '<axis xyz="0 1 1"/>'))
    a, b = big.chain(BASE, TIP), unit.chain(BASE, TIP)
    np.testing.assert_array_equal(a.twists, b.twists)
    lam = MarginModel(b).evaluate(Q).lambda_min
    assert lam > 1e-3
    assert MarginModel(a).evaluate(Q).lambda_min == lam
    tiny = parse_urdf(pr2_with('<axis xyz="0 1 0"/>', '<axis xyz="0 1e-320 1e-320"/>'))
    np.testing.assert_allclose(tiny.chain(BASE, TIP).twists, b.twists, atol=1e-15)


@pytest.mark.parametrize("old, new, words", [
    ('xyz="0.4 0 0"', 'xyz="1e300 0 0"', ["origin xyz", "physical range"]),
    ('xyz="0.4 0 0"', 'xyz="0.4 0 -1e5"', ["origin xyz", "physical range"]),
    ('rpy="0 0 0"', 'rpy="0 1e20 0"', ["origin rpy", "physical range"]),
    ('rpy="0 0 0"', 'rpy="0 inf 0"', ["origin rpy", "finite"]),
    ('xyz="0.4 0 0"', 'xyz="0.4 0 1_0"', ["origin xyz", "finite numbers"]),
    ('xyz="0.4 0 0"', 'xyz="0x1p3 0 0"', ["origin xyz", "finite numbers"]),
    ('<axis xyz="0 1 0"/>', '<axis xyz="0 nan 0"/>', ["axis", "finite"]),
    ('<axis xyz="0 1 0"/>', '<axis xyz="0 0 0"/>', ["zero axis"]),
])
def test_out_of_range_numbers_are_refused(old, new, words):
    with pytest.raises(UrdfError) as info:
        load_urdf(pr2_with(old, new)).chain(BASE, TIP)
    msg = str(info.value)
    assert "\n" not in msg and "l_elbow_flex_joint" in msg, msg
    for w in words:
        assert w in msg, msg


def _limit_case(limit: str) -> str:
    text = pr2_arm_text()
    k = text.index(ELBOW_AXIS)
    a = text.index("<limit", k)
    b = text.index("/>", a) + 2
    return text[:a] + limit + text[b:]


@pytest.mark.parametrize("limit, words", [
    ('<limit lower="-inf" upper="0" effort="30" velocity="3"/>', ["lower", "finite"]),
    ('<limit lower="-1" upper="1e300" effort="30" velocity="3"/>', ["upper", "physical range"]),
    ('<limit lower="1" upper="-1" effort="30" velocity="3"/>', ["lower", "above upper"]),
    ('<limit lower="-1" upper="0" effort="30" velocity="-3"/>', ["velocity", "physical range"]),
    ('<limit lower="-1" upper="0" effort="30" velocity="nan"/>', ["velocity"]),
])
def test_limits_are_finite_ordered_and_in_range(limit, words):
    with pytest.raises(UrdfError) as info:
        parse_urdf(_limit_case(limit))
    msg = str(info.value)
    for w in words:
        assert w in msg, msg


def test_sdf_style_unlimited_limits_are_accepted():
    # URDFs converted from SDF (example-robot-data's iris) write +-1e16 for "no limit".
    chain = parse_urdf(_limit_case('<limit lower="-1e16" upper="1e16" effort="1" velocity="1"/>'))\
        .chain(BASE, TIP)
    assert chain.lower[3] == -1e16 and chain.upper[3] == 1e16


def test_analyze_and_replay_refuse_a_huge_origin_with_exit_2(capsys, tmp_path):
    # Before: analyze exited 1 with numpy's LinAlgError, replay 1 with numba's SystemError.
    urdf = tmp_path / "far.urdf"
    urdf.write_text(pr2_with('xyz="0.4 0 0"', 'xyz="1e300 0 0"'))
    code, out, err = cli(capsys, "analyze", "--urdf", str(urdf), "--base", BASE, "--tip", TIP,
                         "--positions", "0.3,0.2,0.5,-1.2,0.4,-0.8,0.1")
    one_line_error(code, err, "physical range")
    assert out == ""
    code, out, err = cli(capsys, "replay", str(REPO / "bags" / "reference"), "--urdf", str(urdf),
                         "--base", BASE, "--tip", TIP, "--out", str(tmp_path / "r"),
                         "--no-plots")
    one_line_error(code, err, "physical range")


def test_kernel_failure_is_a_kinematics_error(pr2_chain):
    """A chain built around the URDF checks (numbers beyond double range once multiplied):
    the kernel's own failure (LinAlgError / numba SystemError before) is a KinematicsError."""
    frames = pr2_chain.frames.copy()
    frames[:, :3, 3] *= 1e300
    twists = pr2_chain.twists.copy()
    twists[:, :3] *= 1e300
    model = MarginModel(dataclasses.replace(pr2_chain, twists=twists, frames=frames))
    for call in (lambda: model.evaluate(Q), lambda: model.evaluate_batch(np.tile(Q, (4, 1))),
                 lambda: model.lambda_min(Q)):
        with pytest.raises(KinematicsError) as info:
            call()
        assert "\n" not in str(info.value)


# ---------------------------------------------------------------------------------------------
# item 5: special files


def _run(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    timeout = pace.timeout(timeout)  # stated for a quiet machine
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-m", "singularity_monitor", *args], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=timeout)


def test_urdf_fifo_without_writer_is_refused_not_waited_on(tmp_path):
    fifo = tmp_path / "arm.urdf"
    os.mkfifo(fifo)
    # Before: analyze blocked in open() forever (the timeout here would fire).
    proc = _run("analyze", "--urdf", str(fifo), "--base", "a", "--tip", "b", "--positions", "0")
    one_line_error(proc.returncode, proc.stderr, "fifo", "not a regular file")


def test_urdf_dev_zero_is_refused_under_a_memory_cap():
    # Before: read() without bound, MemoryError traceback under the cap.
    code = ("import resource, sys; resource.setrlimit(resource.RLIMIT_AS, (3 << 30, 3 << 30)); "
            "from singularity_monitor.commands.main import main; "
            "sys.exit(main(['analyze', '--urdf', '/dev/zero', '--base', 'a', '--tip', 'b', "
            "'--positions', '0']))")
    env = dict(os.environ, PYTHONPATH=str(REPO))
    proc = subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, capture_output=True,
                          text=True, timeout=pace.timeout(60))
    one_line_error(proc.returncode, proc.stderr, "/dev/zero", "character device")


def test_urdf_directory_is_refused(capsys, tmp_path):
    code, _, err = cli(capsys, "analyze", "--urdf", str(tmp_path), "--base", "a", "--tip", "b",
                       "--positions", "0")
    one_line_error(code, err, "directory")


# ---------------------------------------------------------------------------------------------
# found by the fuzz harness (test_fuzz_inputs.py)


def test_unknown_xml_encoding_is_a_urdf_error():
    # Before: LookupError ("unknown encoding: ttf-8") escaped parse_urdf.
    text = pr2_arm_text().replace('<?xml version="1.0"?>', '<?xml version="1.0" encoding="ttf-8"?>')
    assert 'encoding="ttf-8"' in text
    with pytest.raises(UrdfError, match="cannot be decoded"):
        parse_urdf(text)


@pytest.mark.parametrize("text", [",?xml version='1.0'?>\n<robot name='r'/>\n",
                                  "robot\x00name"])
def test_text_that_is_neither_xml_nor_a_file_name_is_one_line(text):
    # Before: the whole text went into a multi-line "cannot read URDF ..." message, or
    # ValueError("embedded null byte") escaped.
    with pytest.raises(UrdfError) as info:
        load_urdf(text)
    assert "\n" not in str(info.value)
