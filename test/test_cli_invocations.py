"""One line and exit 2 for every bad invocation of issue 16 (item "Tracebacks and noise"):

* an uncertainty box too large to evaluate (``--translation-uncertainty 1e308``: LinAlgError in
  analyze, SystemError from the witness kernel in validate; ``--joint-uncertainty 1e308``:
  RuntimeWarning lines) is refused where Uncertainty is checked;
* stdout on a full device (``> /dev/full``): one line, exit 2 (before: an OSError traceback);
* the reader of stdout leaving (``analyze | head -1``): quiet, exit 141 = 128 + SIGPIPE, as a
  Unix tool that SIGPIPE stops (before: sometimes exit 1);
* SIGINT before the commands' handlers are installed: exit 130, no traceback;
* numbers on the command line follow the URDF's number rule: ``1_0`` and ``١٠`` are refused;
* a 300-character plot location: plots written, exit 0, no matplotlib warning.

Subprocesses where the file descriptors or signals are the point, in-process otherwise.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pace
import pytest
from cli_checks import bad_usage, one_line
from paths import REPO

Q7 = "0.3,0.2,0.5,-1.2,0.4,-0.8,0.1"


def _run(args, **kw) -> subprocess.CompletedProcess:
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run([sys.executable, "-W", "default", "-m", "singularity_monitor", *args],
                          cwd=REPO, env=env, capture_output=True, text=True, **kw)


@pytest.mark.parametrize("option", ["--translation-uncertainty", "--joint-uncertainty",
                                    "--rotation-uncertainty"])
def test_a_huge_uncertainty_is_refused_in_one_line(capsys, option):
    err = bad_usage(capsys, ["analyze", "--positions", Q7, option, "1e308"])
    assert "over the limit of 1e+06" in err and "uncertainty" in err


def test_validate_with_a_huge_uncertainty_is_one_line(tmp_path):
    done = _run(["validate", "--out", str(tmp_path / "v"), "--no-plots",
                 "--translation-uncertainty", "1e308"])
    one_line(done.returncode, done.stderr, "translation uncertainty", "over the limit")


def test_the_largest_uncertainty_accepted_evaluates_without_warnings():
    done = _run(["analyze", "--positions", Q7, "--json", "--translation-uncertainty", "1e6",
                 "--joint-uncertainty", "1e6", "--rotation-uncertainty", "1e6"])
    assert done.returncode == 0 and done.stderr == "", done.stderr


@pytest.mark.parametrize("args", [
    ["analyze", "--positions", Q7],
    ["analyze", "--positions", Q7, "--json"],
    ["replay", "bags/reference", "--no-plots", "--out", "{tmp}/r"],
    ["fleet", "bags/reference", "--workers", "1", "--out", "{tmp}/f"],
])
def test_stdout_on_a_full_device_is_one_line(tmp_path, args):
    args = [a.replace("{tmp}", str(tmp_path)) for a in args]
    with open("/dev/full", "w") as full:
        env = dict(os.environ, PYTHONPATH=str(REPO))
        done = subprocess.run([sys.executable, "-m", "singularity_monitor", *args], cwd=REPO,
                              env=env, stdout=full, stderr=subprocess.PIPE, text=True)
    one_line(done.returncode, done.stderr, "cannot write", "no space left on device")


def test_a_reader_that_leaves_is_a_quiet_exit():
    """The reader closes the pipe before the first byte: the write always fails (no race)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r, w = os.pipe()
    os.close(r)
    try:
        done = subprocess.run([sys.executable, "-m", "singularity_monitor", "analyze",
                               "--positions", Q7, "--json"], cwd=REPO, env=env, stdout=w,
                              stderr=subprocess.PIPE, text=True)
    finally:
        os.close(w)
    assert done.returncode == 141 and done.stderr == "", (done.returncode, done.stderr)


def _sigint_default() -> None:
    """In the child: SIGINT to its default (a test run in a background job inherits it
    ignored, and Python then installs no handler of its own)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_sigint_before_the_handlers_is_exit_130_without_a_traceback():
    """SIGINT at several moments of the first second (imports, parser, model): never a
    traceback through the package; 130 once Python's handler is there (-SIGINT before it, as
    any program). A SIGINT while the interpreter itself starts (``site``, runpy finding the
    package: no file of the package on the traceback) is Python's own and is not checked."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    codes = []
    for delay in (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.45, 0.6, 0.8):
        proc = subprocess.Popen([sys.executable, "-m", "singularity_monitor", "analyze",
                                 "--positions", Q7], cwd=REPO, env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
                                preexec_fn=_sigint_default)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=pace.timeout(120))
        if "Traceback" in err and "/singularity_monitor/" not in err:
            continue  # inside the interpreter's start-up (site, runpy): before the package
        assert "Traceback" not in err and "KeyboardInterrupt" not in err, (delay, err)
        assert proc.returncode in (130, 0, -signal.SIGINT), (delay, proc.returncode, err)
        codes.append(proc.returncode)
    assert 130 in codes, codes


#: a child that sends itself SIGINT the moment numpy's C core imports ``datetime``: the
#: KeyboardInterrupt is raised inside that import, and numpy reports it as an ImportError
#: ("PyCapsule_Import could not import module datetime"; what CI caught at a 0.1 s delay)
_SIGINT_INSIDE_NUMPYS_IMPORT = """
import os, signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)
assert "numpy" not in sys.modules and "datetime" not in sys.modules
def hook(event, args):
    if event == "import" and args[0] == "datetime" and "numpy" in sys.modules:
        os.kill(os.getpid(), signal.SIGINT)
sys.addaudithook(hook)
from singularity_monitor.commands.main import main
sys.exit(main(["analyze", "--positions", "Q7"]))
""".replace("Q7", Q7)


def test_sigint_inside_a_c_extensions_import_is_exit_130():
    """A Ctrl-C that an import turns into another exception is still a Ctrl-C: exit 130, no
    traceback (before: numpy's ImportError traceback, exit 1)."""
    env = dict(os.environ, PYTHONPATH=str(REPO))
    done = subprocess.run([sys.executable, "-c", _SIGINT_INSIDE_NUMPYS_IMPORT], cwd=REPO,
                          env=env, capture_output=True, text=True, timeout=pace.timeout(120))
    assert done.returncode == 130 and "Traceback" not in done.stderr, (done.returncode,
                                                                        done.stderr)


@pytest.mark.parametrize("option, value", [
    ("--lambda0", "1_0"), ("--lambda0", "١٠"), ("--lambda0", "0x10"), ("--length-scale", "٣"),
    ("--translation-uncertainty", "1_0"), ("--joint-uncertainty", "0.1,١"),
])
def test_numbers_follow_the_urdf_number_rule(capsys, option, value):
    err = bad_usage(capsys, ["analyze", "--positions", Q7, option, value])
    assert "is not a number" in err and option in err


@pytest.mark.parametrize("positions", ["0.3,0.2,0.5,-1.2,0.4,-0.8,1_0",
                                       "٠,0.2,0.5,-1.2,0.4,-0.8,0.1"])
def test_positions_follow_the_urdf_number_rule(capsys, positions):
    err = bad_usage(capsys, ["analyze", "--positions", positions])
    assert "--positions" in err and "not a comma-separated list of numbers" in err


def test_integers_take_ascii_digits_only(capsys):
    err = bad_usage(capsys, ["validate", "--exact-steps", "١٠"])
    assert "--exact-steps" in err and "not an integer" in err


def test_the_urdf_number_rule_refuses_non_ascii_digits():
    from singularity_monitor.core.urdf import parse_number

    assert parse_number("-2e-3") == -0.002 and parse_number("1.5") == 1.5
    for text in ("١٠", "٣.٥", "1_0", "nan", "0x10", "１"):
        with pytest.raises(ValueError):
            parse_number(text)


def test_a_300_character_plot_location_plots_without_warnings(tmp_path):
    """Before: exit 2 (geometry_<300 characters>.png is over the 255-byte file-name limit)
    plus matplotlib's 'Tight layout not applied' warnings from the title."""
    from fast_bags import joint_states_bag, smooth_q
    from test_element_names import chain_urdf

    long = "j" * 300
    names = ["j1", long, "j3"]
    joint_states_bag(tmp_path / "bag", chain_urdf(names), names, 30, smooth_q(3))
    done = _run(["replay", str(tmp_path / "bag"), "--base", "base", "--tip", "tip", "--out",
                 str(tmp_path / "out"), "--plot-location", long])
    assert done.returncode == 0, done.stderr
    assert "Warning" not in done.stderr and done.stderr.strip() == "", done.stderr
    pngs = [p.name for p in (tmp_path / "out").iterdir() if p.name.startswith("geometry_")]
    assert len(pngs) == 1 and len(pngs[0].encode()) <= 255


def test_locations_that_differ_only_in_punctuation_get_their_own_plots(tmp_path):
    """'a/b' and 'a_b' both became geometry_a_b.png: one plot overwrote the other."""
    from singularity_monitor.offline.plots import plot_file_name

    assert plot_file_name("geometry", "l_elbow_flex_joint") == "geometry_l_elbow_flex_joint.png"
    names = {plot_file_name("geometry", n) for n in ("a/b", "a_b", "a b", "a\nb", "ä_b")}
    assert len(names) == 5
