"""Issue 10 item 4 (and the first bullet of 13): SIGTERM behaves like SIGINT for every command.

Real subprocesses and real signals. The ROS commands stop on either signal: no further
message, the recorder takes what was already published (the last published message is in the
bag: it was missing in 2 of 3 SIGINT stops before), the bag is finalised (summary and
metadata.yaml: the ``mcap`` library and rosbags open it), exit 0, no traceback. The offline
commands stop as on Ctrl-C: exit 130 and no partial output file. Before, SIGTERM killed every
command at once (exit -15, a bag without metadata.yaml).
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pace
import pytest
import yaml
from mcap.reader import make_reader
from paths import REPO
from rosbags.rosbag2 import Reader

pytestmark = [pytest.mark.ros, pytest.mark.slow]


def _env() -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO), PYTHONUNBUFFERED="1")
    return env


def start(*args: str) -> subprocess.Popen:
    """The command as a subprocess; ``proc.err_lines`` collects its stderr as it comes."""
    proc = subprocess.Popen([sys.executable, "-m", "singularity_monitor", *args], cwd=REPO,
                            env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    proc.err_lines = []

    def read():
        for line in proc.stderr:
            proc.err_lines.append(line)

    proc.err_thread = threading.Thread(target=read, daemon=True)
    proc.err_thread.start()
    return proc


def said(proc: subprocess.Popen, text: str) -> bool:
    return any(text in line for line in proc.err_lines)


def wait_for(proc: subprocess.Popen, cond, what: str, timeout: float = 90.0) -> None:
    timeout = pace.timeout(timeout)  # stated for a quiet machine
    deadline = time.monotonic() + timeout
    while not cond():
        if proc.poll() is not None:
            proc.err_thread.join(timeout=5)
            pytest.fail(f"exited before {what}: {proc.returncode}\n{proc.stdout.read()}\n"
                        f"{''.join(proc.err_lines)}")
        if time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.05)


def stop(proc: subprocess.Popen, sig: int, timeout: float = 60.0) -> tuple[int, str, str]:
    timeout = pace.timeout(timeout)  # stated for a quiet machine
    proc.send_signal(sig)
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()
        pytest.fail(f"did not stop within {timeout} s after {sig!r}\n{''.join(proc.err_lines)}")
    proc.err_thread.join(timeout=10)
    return proc.returncode, proc.stdout.read(), "".join(proc.err_lines)


def bag_counts(bag: Path) -> dict[str, int]:
    """Per-topic counts, checked three ways: rosbags, the mcap library, metadata.yaml."""
    with Reader(bag) as r:
        by_rosbags = {c.topic: c.msgcount for c in r.connections}
    (f,) = bag.glob("*.mcap")
    with open(f, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        by_mcap: dict[str, int] = {}
        for _, ch, _m in reader.iter_messages():
            by_mcap[ch.topic] = by_mcap.get(ch.topic, 0) + 1
    info = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    by_meta = {t["topic_metadata"]["name"]: t["message_count"]
               for t in info["topics_with_message_count"]}
    assert summary is not None
    assert {t: n for t, n in by_rosbags.items() if n} == by_mcap == \
        {t: n for t, n in by_meta.items() if n}
    return by_mcap


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT, signal.SIGINT])
def test_tracer_stop_finalises_the_bag_with_every_published_message(tmp_path, sig):
    bag = tmp_path / "trace"
    proc = start("tracer", "--ros-args", "-p", "rate:=1000.0", "-p", f"record:={bag}",
                 "-p", "record_topics:=[joint_states, robot_description, '~/target']")
    wait_for(proc, lambda: (bag / "trace_0.mcap").exists() and
             (bag / "trace_0.mcap").stat().st_size > 20_000, "the first chunk")
    code, out, err = stop(proc, sig)
    assert code == 0 and "Traceback" not in err, err
    m = re.search(rf"{signal.Signals(sig).name}: stopped after (\d+) steps", err)
    assert m, err
    steps = int(m.group(1))
    counts = bag_counts(bag)
    # every published message is in the bag, the last one included
    assert counts["/joint_states"] == steps and counts["/tracer/target"] == steps
    assert counts["/robot_description"] == 1


def test_monitor_stops_on_sigterm():
    proc = start("monitor", "--ros-args", "--params-file", str(REPO / "config" / "monitor.yaml"))
    wait_for(proc, lambda: said(proc, "waiting for"), "start-up")
    code, _, err = stop(proc, signal.SIGTERM)
    assert code == 0 and "Traceback" not in err, err


def test_tracer_starts_from_the_shipped_params_file():
    """config/tracer.yaml has ``start_positions: []``: rcl hands an empty YAML list over as a
    parameter without a value, which the tracer refused ('must be a list, got None')."""
    proc = start("tracer", "--ros-args", "--params-file", str(REPO / "config" / "tracer.yaml"))
    wait_for(proc, lambda: said(proc, "tracing pr2_left_arm"), "start-up")
    code, _, err = stop(proc, signal.SIGTERM)
    assert code == 0 and "Traceback" not in err, err


def test_play_stops_on_sigterm(ros_context):
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState

    node = rclpy.create_node("play_probe", context=ros_context)
    got = []
    node.create_subscription(JointState, "/joint_states", got.append, 100)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(node)
    proc = start("play", str(REPO / "bags" / "reference"), "--loop")
    try:
        def playing() -> bool:
            ex.spin_once(timeout_sec=0.05)
            return len(got) > 10
        wait_for(proc, playing, "messages from play")
    finally:
        node.destroy_node()
    code, out, err = stop(proc, signal.SIGTERM)
    assert code == 0 and "Traceback" not in err, err
    # --loop: the line also says how many full passes ran (0 or more by then)
    assert re.search(r"published \d+ messages on \d+ topics, \d+ full pass(es)? "
                     r"\(stopped by SIGTERM\)", out), out


def test_demo_stops_on_sigterm_with_a_finalised_bag(tmp_path):
    bag = tmp_path / "demo"
    proc = start("demo", "--out", str(bag), "--duration", "600")
    wait_for(proc, lambda: (bag / "demo_0.mcap").exists() and
             (bag / "demo_0.mcap").stat().st_size > 20_000, "the demo to be stepping")
    code, out, err = stop(proc, signal.SIGTERM)
    assert "Traceback" not in err, err
    assert "stopped early" in out and "by SIGTERM" in out, out
    m = re.search(r"messages dropped\s+(\d+)", out)
    assert m and code == (0 if m.group(1) == "0" else 1), out
    counts = bag_counts(bag)
    steps = int(re.search(r"\((\d+) steps\)", out).group(1))
    assert counts["/joint_states"] == steps


def _long_bag(path: Path, copies: int) -> None:
    """The reference bag's robot_description and joint_states, the joint_states repeated
    ``copies`` times (shifted in log time): a replay that takes a few seconds."""
    from singularity_monitor.data.bag import BagReader, BagWriter

    msgs = list(BagReader(REPO / "bags" / "reference").messages(
        topics=["/robot_description", "/joint_states"]))
    span = msgs[-1][2] - msgs[0][2] + 1_000_000
    with BagWriter(path) as w:
        w.add_topic("/robot_description", "std_msgs/msg/String")
        w.add_topic("/joint_states", "sensor_msgs/msg/JointState")
        for k in range(copies):
            for topic, _ty, log, data in msgs:
                if topic == "/joint_states" or k == 0:
                    w.write(topic, data, log + k * span)


def test_replay_stops_on_sigterm_like_ctrl_c(tmp_path):
    bag = tmp_path / "long"
    _long_bag(bag, 300)
    out = tmp_path / "out"
    proc = start("replay", str(bag), "--out", str(out))

    def staged() -> list[Path]:  # replay builds --out in a hidden sibling (data/outdir.py)
        return [p for p in tmp_path.iterdir() if p.name.startswith(".out.sm-stage-")]
    wait_for(proc, lambda: any((p / "margins.parquet.part").exists() for p in staged()),
             "replay to start writing")
    code, _, err = stop(proc, signal.SIGTERM)
    assert code == 130 and "Traceback" not in err, err
    assert not staged() and not (out / "margins.parquet").exists()


def test_a_stop_swallowed_inside_a_callback_is_not_lost():
    """A KeyboardInterrupt raised inside a callback that reports and ignores it (numba's
    cache notification during a first-run compile printed 'Exception ignored ... Traceback'
    and replay ran to the end, exit 0) is recorded and raised again at the next check."""
    import ctypes
    import io
    import os

    import pytest

    from singularity_monitor import interrupt

    interrupt.install()
    try:
        proto = ctypes.CFUNCTYPE(None)

        def callback():
            os.kill(os.getpid(), signal.SIGTERM)  # the handler raises in here: swallowed

        err = io.StringIO()
        saved, sys.stderr = sys.stderr, err
        try:
            proto(callback)()
        finally:
            sys.stderr = saved
        assert "Traceback" not in err.getvalue()
        assert interrupt.requested()
        with pytest.raises(KeyboardInterrupt):
            interrupt.check()
    finally:
        interrupt.restore()
