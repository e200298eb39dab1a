"""Soak: the monitor at 1 kHz for minutes, with a hostile publisher beside the good one.

    AMENT_PREFIX_PATH=$PWD/.venv PYTHONPATH=$PWD .venv/bin/python bench/soak_monitor.py \
        [--minutes 10] [--rate 1000]

The monitor runs as a separate process (config/monitor.yaml, publish_period 1 s). This process
publishes the good joint_states (PR2 left arm, 1 kHz, stamped, reliable) and, from a second
process, hostile traffic on the same topic in rotating phases: floods of never-repeating name
lists (up to 2,000 names), random bytes, damaged CDR, duplicated names, NaN and 1e300
positions, bursts of 500 messages. Prints, and checks:

* every good message ticked: the published count vs the per-tick ``~/geometry_margins``
  messages received carrying the good publisher's stamps;
* the node's RSS growth over the soak (after a 30 s settling minute) < 5 MB;
* /diagnostics every period (no gap > 2 periods);
* hostile traffic visible on the inputs status (WARN windows while it runs).
"""
from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))
os.environ.setdefault("AMENT_PREFIX_PATH", sys.prefix)
os.environ.setdefault("ROS_DOMAIN_ID", str(30 + os.getpid() % 50))
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")

HOSTILE = r'''
import os, sys, time, struct
import numpy as np
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from sensor_msgs.msg import JointState
PR2 = sys.argv[1].split(",")
ctx = rclpy.Context(); rclpy.init(context=ctx)
node = rclpy.create_node("hostile", context=ctx)
pub = node.create_publisher(JointState, "joint_states",
                            QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT))
rng = np.random.default_rng(7)
k = 0
def valid(names, pos):
    m = JointState(); m.name = names; m.position = [float(p) for p in pos]
    return serialize_message(m)
while rclpy.ok(context=ctx):
    phase = (k // 2000) % 6
    if phase == 0:   # never-repeating name lists
        n = int(rng.integers(1, 2000))
        raw = valid([f"flood_{k}_{i}" for i in range(n)], np.zeros(n))
    elif phase == 1:  # random bytes
        raw = bytes(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8))
    elif phase == 2:  # damaged CDR of a chain message
        b = bytearray(valid(PR2, rng.uniform(-1, 1, 7)))
        b[int(rng.integers(0, len(b)))] ^= 0xFF
        raw = bytes(b)
    elif phase == 3:  # duplicated names, NaN, 1e300
        raw = valid(PR2 + PR2[:2], np.zeros(9)) if k % 3 == 0 else valid(
            PR2, [float("nan")] * 7 if k % 3 == 1 else [1e300] * 7)
    elif phase == 4:  # bursts
        raw = valid([f"burst_{k % 10}"], [0.0])
        for _ in range(500 if k % 100 == 0 else 0):
            pub.publish(raw)
    else:  # quiet phase: the good publisher alone
        raw = None
    if raw is not None:
        pub.publish(raw)
    k += 1
    time.sleep(0.001)
'''


def rss_kb(pid: int) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1])
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--dds-profile", type=Path, metavar="XML",
                    help="run the monitor with this Fast DDS profile (e.g. "
                         "config/fastdds_bounded_memory.xml) and RMW_FASTRTPS_USE_QOS_FROM_XML=1")
    a = ap.parse_args()

    import rclpy
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from singularity_monitor import resources
    from singularity_monitor.ros import qos

    env = dict(os.environ, PYTHONPATH=str(REPO))
    mon_env = dict(env)
    if a.dds_profile is not None:
        mon_env.update(FASTRTPS_DEFAULT_PROFILES_FILE=str(a.dds_profile.resolve()),
                       RMW_FASTRTPS_USE_QOS_FROM_XML="1")
    mon = subprocess.Popen([sys.executable, "-m", "singularity_monitor", "monitor", "--ros-args",
                            "--params-file", str(REPO / "config" / "monitor.yaml"),
                            "-p", "tick_topics:=every"],  # every tick counted by its output
                           cwd=REPO, env=mon_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                           text=True)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("soak", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    pr2 = ["l_shoulder_pan_joint", "l_shoulder_lift_joint", "l_upper_arm_roll_joint",
           "l_elbow_flex_joint", "l_forearm_roll_joint", "l_wrist_flex_joint",
           "l_wrist_roll_joint"]
    latched = node.create_publisher(String, "robot_description", qos.ROBOT_DESCRIPTION_QOS)
    latched.publish(String(data=resources.pr2_urdf().read_text()))
    js = node.create_publisher(JointState, "joint_states", qos.TICK_QOS)
    ticked: set[int] = set()
    lock = threading.Lock()

    def on_tick(msg: JointState) -> None:
        if msg.header.stamp.sec == 7:  # the good publisher's marker
            with lock:
                ticked.add(msg.header.stamp.nanosec)

    node.create_subscription(JointState, "/singularity_monitor/geometry_margins", on_tick,
                             qos.TICK_QOS)
    diags: list[tuple[float, int, str]] = []
    counts = {"lost": 0, "lag_max_s": 0.0, "no_chain_joint": 0, "rejected": 0, "undecodable": 0}

    def on_diag(arr: DiagnosticArray) -> None:
        for s in arr.status:
            if s.name == "singularity_monitor: inputs":
                diags.append((time.monotonic(), s.level[0], s.message))
                values = {k.key: k.value for k in s.values}
                counts["lost"] += int(values.get("lost", "0"))
                counts["lag_max_s"] = max(counts["lag_max_s"], float(values.get("lag_max_s", "0")))
                counts["no_chain_joint"] += int(values.get("no_chain_joint", "0"))
                counts["rejected"] += int(values.get("rejected", "0"))
                counts["undecodable"] += int(values.get("undecodable", "0"))

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 100)

    def spin() -> None:
        try:
            ex.spin()
        except Exception:  # noqa: BLE001 - ExternalShutdownException at the end
            pass

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    hostile = None
    try:
        end = time.monotonic() + 60
        while not (js.get_subscription_count() and node.count_publishers(
                "/singularity_monitor/geometry_margins")):
            if time.monotonic() > end or mon.poll() is not None:
                print("monitor did not come up:", mon.stderr.read() if mon.poll() else "")
                return 1
            time.sleep(0.05)
        hostile = subprocess.Popen([sys.executable, "-c", HOSTILE, ",".join(pr2)], env=env,
                                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        msg = JointState()
        msg.name = pr2
        base = np.array([0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1])
        period = 1.0 / a.rate
        duration = a.minutes * 60.0
        t0 = time.monotonic()
        n = 0
        rss0 = None
        series: list[tuple[float, int]] = []  # (s since start, RSS kB) every 10 s
        while True:
            now = time.monotonic()
            if now - t0 >= duration:
                break
            if rss0 is None and now - t0 > min(30.0, duration / 4):
                rss0 = rss_kb(mon.pid)
            if now - t0 >= 10.0 * len(series):
                series.append((now - t0, rss_kb(mon.pid)))
            target = t0 + n * period
            if target > now:
                time.sleep(target - now)
            msg.position = (base + 0.3 * np.sin(0.5 * n * period + np.arange(7))).tolist()
            msg.header.stamp = Time(sec=7, nanosec=n)
            js.publish(msg)
            n += 1
        time.sleep(2.0)
        rss1 = rss_kb(mon.pid)
        with lock:
            got = len(ticked)
        times = [t for t, _, _ in diags]
        gaps = np.diff(times) if len(times) > 1 else np.array([0.0])
        warn = sum(1 for _, lvl, _ in diags if lvl != 0)
        msgs = sorted({m.split(";")[0][:70] for _, lvl, m in diags if lvl != 0})[:6]
        print(f"soak {a.minutes:g} min at {a.rate:g} Hz with a hostile publisher beside"
              + (f" (Fast DDS profile {a.dds_profile.name})" if a.dds_profile else ""))
        print(f"good joint_states published / ticked : {n} / {got} ({n - got} not ticked)")
        print(f"node RSS after settling / at the end  : {rss0 / 1024:.1f} / {rss1 / 1024:.1f} MB"
              f" (growth {(rss1 - rss0) / 1024:+.2f} MB)")
        tail = [(t, r) for t, r in series if t >= duration / 2]
        slope = (np.polyfit([t for t, _ in tail], [r for _, r in tail], 1)[0] * 60 / 1024
                 if len(tail) > 2 else float("nan"))
        print("node RSS every minute (MB)           : "
              + " ".join(f"{r / 1024:.1f}" for t, r in series[::6]))
        print(f"node RSS slope over the second half  : {slope:+.2f} MB/min")
        print(f"/diagnostics windows                  : {len(diags)}, largest gap "
              f"{gaps.max():.2f} s")
        print(f"inputs windows not OK                 : {warn} of {len(diags)}; e.g. {msgs}")
        print(f"inputs counts over the soak           : {counts}")
        ok = got == n and (rss1 - rss0) < 5 * 1024 and gaps.max() < 2.5 and warn > 0
        print("soak promises kept" if ok else "soak promises NOT kept")
        return 0 if ok else 1
    finally:
        if hostile is not None:
            hostile.send_signal(signal.SIGINT)
            try:
                hostile.wait(timeout=10)
            except subprocess.TimeoutExpired:
                hostile.kill()
        mon.send_signal(signal.SIGINT)
        try:
            mon.wait(timeout=10)
        except subprocess.TimeoutExpired:
            mon.kill()
        rclpy.shutdown(context=ctx)
        spinner.join(timeout=5.0)
        ex.shutdown(timeout_sec=1.0)


if __name__ == "__main__":
    sys.exit(main())
