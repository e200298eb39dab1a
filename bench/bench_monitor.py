"""Benchmark: the monitor node under joint_states at 200-1000 Hz, as a separate process, beside
a plain rclpy node that does no computation (the floor).

    AMENT_PREFIX_PATH=$PWD/.venv PYTHONPATH=$PWD .venv/bin/python bench/bench_monitor.py \
        [--rate 1000] [--duration 30] [-p tick_period:=0] [--starve 2] [--no-floor]
        [--chains both]

The monitor runs config/monitor.yaml (PR2 left arm, certified radii every tick, exact margins
and witness at 10 Hz) plus the ``-p`` overrides. The floor (unless ``--no-floor``) runs at the
same time on the same joint_states: an rclpy node that subscribes with
``create_subscription`` and publishes 3 messages per message (a Float64 and two JointStates),
nothing else. ``--starve N`` starts N busy processes (``python -c "while 1: pass"``, at this
process's priority) for the whole run. ``--package-root DIR`` runs the monitor of another
checkout (e.g. an export of the previous commit, for before/after figures).

Prints: messages published (and the rate reached), ticks and skipped states the node counted
(sums of the ``ticks`` key of its lambda_min status and the ``skipped`` key of its inputs
status over the /diagnostics windows of the interval), per-tick ``~/scalars`` messages
received here, the CPU use of the monitor and of the floor (utime + stime from
/proc/<pid>/stat over the interval, % of one core) and their ratio, the latency from
publishing joint_states to receiving ``~/scalars`` with that stamp (``~/lambda_min`` is
unstamped; ``~/scalars`` is published right after it for the same tick), and the age of the
pose behind the newest ``~/scalars`` received, sampled every 10 ms (now - its stamp). Both
include two DDS hops and this process's own delays (it shares the cores with the node).

``--chains both`` (issue 20 §2) runs the full PR2 (example-robot-data's, both arms) twice on
the same joint_states carrying both arms' 14 joints: first the one-chain node on the left arm,
then one node monitoring both arms (``chains: [left, right]``), ``--pairs N`` times (default
3) alternately; it prints every report, each pair's CPU figures and ratio, and judges the
median ratio (target <= 1.3x). Ticks, skips and latency are
the left chain's (``~/left/scalars``, ``<node>: left lambda_min``) in the two-arm run.

Targets (issue 18): every message ticked or counted as skipped (ticked, unstarved); monitor
CPU <= 20 % of a core with the default tick_period and below the floor's; p99 latency <=
tick_period + 2 ms; starved: p99 age <= 100 ms.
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

#: the floor: subscribe + publish 3 messages per message, no computation
FLOOR = r'''
import signal, sys
import rclpy
from rclpy.executors import SingleThreadedExecutor, ExternalShutdownException
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64
ctx = rclpy.Context(); rclpy.init(context=ctx)
node = rclpy.create_node("bench_floor", context=ctx)
out = QoSProfile(depth=1000)
pubs = [node.create_publisher(Float64, "/floor/a", out),
        node.create_publisher(JointState, "/floor/b", out),
        node.create_publisher(JointState, "/floor/c", out)]
f, js = Float64(), JointState()
js.name = ["a", "b", "c", "d", "e", "f", "g"]
count = [0]
def on_msg(msg):
    count[0] += 1
    f.data = msg.position[0] if msg.position else 0.0
    js.header = msg.header
    js.position = list(msg.position)
    pubs[0].publish(f); pubs[1].publish(js); pubs[2].publish(js)
node.create_subscription(JointState, "joint_states", on_msg,
                         QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT))
stop, report = [False], [False]
signal.signal(signal.SIGINT, lambda *a: stop.__setitem__(0, True))
signal.signal(signal.SIGUSR1, lambda *a: report.__setitem__(0, True))  # count so far, please
ex = SingleThreadedExecutor(context=ctx); ex.add_node(node)
print("ready", flush=True)
try:
    while not stop[0]:
        ex.spin_once(timeout_sec=0.1)
        if report[0]:
            report[0] = False
            print(count[0], flush=True)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
print(count[0], flush=True)
'''


def cpu_seconds(pid: int) -> float:
    """utime + stime of a process and all its threads, s."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def floor_counter(floor):
    """A function giving the messages the floor received since this call (SIGUSR1: it prints
    its count)."""
    if floor is None:
        return lambda: 0

    def count() -> int:
        floor.send_signal(signal.SIGUSR1)
        return int(floor.stdout.readline())

    first = count()
    return lambda: count() - first


def param_value(params: list[str], name: str, default: float) -> float:
    for p in params:
        key, _, value = p.partition(":=")
        if key == name:
            return float(value)
    return default


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rate", type=float, default=1000.0, help="joint_states rate [Hz]")
    ap.add_argument("--duration", type=float, default=30.0, help="measured interval [s]")
    ap.add_argument("-p", "--param", action="append", default=[], metavar="NAME:=VALUE",
                    help="a monitor parameter over config/monitor.yaml (e.g. tick_period:=0)")
    ap.add_argument("--starve", type=int, default=0, metavar="N",
                    help="busy processes started for the run (2: both cores busy)")
    ap.add_argument("--no-floor", action="store_true", help="no plain rclpy node beside it")
    ap.add_argument("--package-root", type=Path, default=REPO,
                    help="the checkout whose monitor runs (default: this one)")
    ap.add_argument("--chains", choices=("left", "both"), default="left",
                    help="left: the package's PR2 left arm (default); both: the full PR2, one "
                    "arm then both arms in one node, CPU side by side")
    ap.add_argument("--pairs", type=int, default=3, metavar="N",
                    help="--chains both: N one-arm/both-arms pairs, run alternately (the "
                    "median ratio is judged: one pair moves by +-0.2 on this machine)")
    a = ap.parse_args()
    if a.chains == "left":
        return measure(a, "left")[0]
    code, ratios = 0, []
    for k in range(max(1, a.pairs)):
        c1, one = measure(a, "one")
        print()
        c2, both = measure(a, "both")
        print()
        code = max(code, c1, c2)
        ratios.append(both / one if one > 0 else float("nan"))
        print(f"pair {k + 1}: one arm (left) {one:.1f} %, both arms {both:.1f} %, ratio "
              f"{ratios[-1]:.2f} (load {os.getloadavg()[0]:.1f})\n")
    ratio = float(np.median(ratios))
    print(f"node CPU, full PR2, joint_states of both arms at {a.rate:g} Hz: both arms / one arm "
          f"per pair {', '.join(f'{r:.2f}' for r in ratios)}; median {ratio:.2f}")
    print(f"target {'met    ' if ratio <= 1.3 else 'NOT met'}: both arms <= 1.3 x one arm "
          "(median of the pairs)")
    return code


def full_pr2_text() -> str:
    """example-robot-data's PR2 (both arms)."""
    for base in sys.path:
        path = Path(base) / "cmeel.prefix/share/example-robot-data/robots/pr2_description/urdf"
        if (path / "pr2.urdf").is_file():
            return (path / "pr2.urdf").read_text()
    raise SystemExit("--chains both needs example-robot-data (the full PR2 URDF)")




def measure(a: argparse.Namespace, mode: str) -> tuple[int, float]:
    """One run: ``mode`` left (the package's left-arm URDF), one (full PR2, left arm) or
    both (full PR2, both arms); (exit code, node CPU %)."""

    import rclpy
    from builtin_interfaces.msg import Time
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from sensor_msgs.msg import JointState
    from std_msgs.msg import String

    from singularity_monitor import resources
    from singularity_monitor.core.urdf import load_urdf
    from singularity_monitor.live.monitor_config import MonitorConfig
    from singularity_monitor.ros import qos

    root = a.package_root.resolve()
    env = dict(os.environ, PYTHONPATH=str(root))
    # both arms: config/pr2_both_arms.yaml over monitor.yaml (the same other parameters)
    extra = ["--params-file", str(root / "config" / "pr2_both_arms.yaml")] \
        if mode == "both" else []
    proc = subprocess.Popen([sys.executable, "-m", "singularity_monitor", "monitor", "--ros-args",
                             "--params-file", str(root / "config" / "monitor.yaml"), *extra,
                             *[x for p in a.param for x in ("-p", p)]],
                            cwd=root, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    floor = None if a.no_floor else subprocess.Popen(
        [sys.executable, "-c", FLOOR], env=dict(os.environ), stdout=subprocess.PIPE, text=True)
    busy = [subprocess.Popen([sys.executable, "-c", "while 1: pass"]) for _ in range(a.starve)]
    tick_period = param_value(a.param, "tick_period", MonitorConfig().tick_period) \
        if root == REPO else param_value(a.param, "tick_period", 0.0)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("bench_monitor", context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    urdf = resources.pr2_urdf().read_text() if mode == "left" else full_pr2_text()
    robot = load_urdf(urdf)
    names = list(robot.chain("torso_lift_link", "l_gripper_tool_frame").names)
    if mode != "left":  # both arms on joint_states, whichever the node monitors
        names += robot.chain("torso_lift_link", "r_gripper_tool_frame").names
    prefix, task = ("left/", "left ") if mode == "both" else ("", "")
    latched = node.create_publisher(String, "robot_description", qos.ROBOT_DESCRIPTION_QOS)
    latched.publish(String(data=urdf))
    js = node.create_publisher(JointState, "joint_states", qos.TICK_QOS)
    latency: list[int] = []
    ages: list[int] = []
    newest = [0]
    measuring = threading.Event()
    received = [0]

    def on_tick(msg: JointState) -> None:
        now = time.time_ns()
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        newest[0] = max(newest[0], stamp)
        if measuring.is_set():
            received[0] += 1
            latency.append(now - stamp)

    scalars = f"/singularity_monitor/{prefix}scalars"
    node.create_subscription(JointState, scalars, on_tick, qos.TICK_QOS)
    windows: list[tuple[float, int, int, float]] = []
    skipped: list[tuple[float, int]] = []

    def on_diag(arr: DiagnosticArray) -> None:
        for s in arr.status:
            values = {k.key: k.value for k in s.values}
            if s.name == f"singularity_monitor: {task}lambda_min":
                late = float(values.get("late_s") or 0.0)
                windows.append((time.monotonic(), int(values["ticks"]), s.level[0], late))
            elif s.name == f"singularity_monitor: {task}inputs":
                skipped.append((time.monotonic(), int(values.get("skipped", 0))))

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 10)

    def spin() -> None:
        try:
            ex.spin()
        except Exception:  # noqa: BLE001 - ExternalShutdownException at the end
            pass

    spinner = threading.Thread(target=spin, daemon=True)
    spinner.start()
    try:
        end = time.monotonic() + 300  # a cold numba cache compiles for minutes on a busy box
        while not (js.get_subscription_count() and node.count_publishers(
                scalars)):
            if time.monotonic() > end or proc.poll() is not None:
                print("monitor did not come up:", proc.stderr.read() if proc.poll() else "")
                return 1, 0.0
            time.sleep(0.05)
        if floor is not None and floor.stdout.readline().strip() != "ready":
            print("floor node did not come up")
            return 1, 0.0
        msg = JointState()
        msg.name = names
        base = np.resize([0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1], len(names))
        period = 1.0 / a.rate
        phase = np.arange(len(names))

        def run(seconds: float) -> int:
            n, t0 = 0, time.monotonic()
            next_age = t0 + 0.2  # not the pause before the run: the first outputs arrive
            while True:
                target = t0 + n * period
                now = time.monotonic()
                if now - t0 >= seconds:
                    return n
                if target > now:
                    time.sleep(target - now)
                if measuring.is_set() and now >= next_age and newest[0]:
                    ages.append(time.time_ns() - newest[0])
                    next_age = now + 0.01
                msg.position = (base + 0.3 * np.sin(0.5 * n * period + phase)).tolist()
                ns = time.time_ns()
                msg.header.stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
                js.publish(msg)
                n += 1

        run(3.0)  # warm-up: discovery of the tick subscription, caches
        time.sleep(1.5)  # let the warm-up window close, then measure whole windows
        measuring.set()
        w0, s0 = len(windows), len(skipped)
        cpu0, t0 = cpu_seconds(proc.pid), time.monotonic()
        fcpu0 = cpu_seconds(floor.pid) if floor is not None else 0.0
        floor_count = floor_counter(floor)
        published = run(a.duration)
        time.sleep(0.2)
        cpu1, t1 = cpu_seconds(proc.pid), time.monotonic()
        fcpu1 = cpu_seconds(floor.pid) if floor is not None else 0.0
        floor_received = floor_count()
        deadline = time.monotonic() + 5.0  # wait for the windows covering the interval
        while (time.monotonic() < deadline and
               (len(windows) <= w0 or windows[-1][0] < t1 + 1.1)):
            time.sleep(0.05)
        measuring.clear()
        ticks = sum(w[1] for w in windows[w0:])
        skips = sum(n for _, n in skipped[s0:])
        late_windows = sum(1 for w in windows[w0:] if w[3] > 0.1)
        lat = np.array(latency) / 1e6
        age = np.array(ages) / 1e6
        cpu = 100.0 * (cpu1 - cpu0) / (t1 - t0)
        fcpu = 100.0 * (fcpu1 - fcpu0) / (t1 - t0)
        params = " ".join(a.param) or "defaults"
        what = {"left": "PR2 left arm, 7 joints, 48 virtual",
                "one": "full PR2, left arm of both on joint_states",
                "both": "full PR2, both arms (chains: [left, right])"}[mode]
        print(f"rate {a.rate:g} Hz for {a.duration:g} s ({what}, "
              f"certified radii), {params}, tick_period {tick_period:g} s, "
              f"{a.starve} busy processes, load {os.getloadavg()[0]:.1f}")
        print(f"published joint_states  : {published} ({published / a.duration:.0f} Hz reached)")
        print(f"node ticks (diagnostics): {ticks}")
        print(f"node skipped (inputs)   : {skips}")
        print(f"unaccounted             : {published - ticks - skips}")
        print(f"~/scalars received      : {received[0]}")
        print(f"node CPU                : {cpu:.1f} % of one core")
        if floor is not None:
            print(f"floor CPU (plain rclpy) : {fcpu:.1f} % of one core; monitor/floor "
                  f"{cpu / fcpu if fcpu > 0 else float('nan'):.2f}")
            # per message handled: the floor may take only part of them on a busy machine
            handled = ticks + skips
            print(f"floor received          : {floor_received} of {published}; CPU per message "
                  f"handled: monitor {1e4 * cpu / max(handled, 1) * (t1 - t0):.1f} us, floor "
                  f"{1e4 * fcpu / max(floor_received, 1) * (t1 - t0):.1f} us")
        if lat.size:
            print(f"latency publish->~/scalars [ms]: p50 {np.percentile(lat, 50):.3f}  p99 "
                  f"{np.percentile(lat, 99):.3f}  max {lat.max():.3f}")
        if age.size:
            print(f"age of the newest ~/scalars pose [ms]: p50 {np.percentile(age, 50):.3f}  "
                  f"p99 {np.percentile(age, 99):.3f}  max {age.max():.3f}")
        print(f"lambda_min windows late (late_s > 0.1): {late_windows} of {len(windows) - w0}")
        accounted = ticks + skips == published
        checks = {"every message ticked or skipped": accounted,
                  "p99 latency <= tick_period + 2 ms":
                      bool(lat.size) and np.percentile(lat, 99) <= 1e3 * tick_period + 2.0}
        if a.starve:
            checks["p99 age <= 100 ms"] = bool(age.size) and np.percentile(age, 99) <= 100.0
        else:
            checks["every message ticked"] = ticks == published
            if tick_period > 0:
                checks["CPU <= 20 %"] = cpu <= 20.0
            else:  # the target for tick_period 0: no worse than v0.2 (40-47 %)
                checks["CPU <= 47 % (tick_period 0: no worse than v0.2's 40-47 %)"] = cpu <= 47.0
            if floor is not None:
                checks["CPU below the floor's"] = cpu < fcpu
        for name, ok in checks.items():
            print(f"target {'met    ' if ok else 'NOT met'}: {name}")
        return 0, cpu
    finally:
        for p in busy:
            p.kill()
        proc.send_signal(signal.SIGINT)
        if floor is not None:
            floor.send_signal(signal.SIGINT)
        for p in [proc, floor, *busy]:
            if p is None:
                continue
            try:
                p.communicate(timeout=10) if p is floor else p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        rclpy.shutdown(context=ctx)  # wakes and ends the spinner thread
        spinner.join(timeout=5.0)
        ex.shutdown(timeout_sec=1.0)


if __name__ == "__main__":
    sys.exit(main())
