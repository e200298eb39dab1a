"""The demo: tracer + monitor + recorder in one process for one period of the default curve.

The tracer is stepped in lock-step with the monitor: one simulated step (1/rate s) is
published on joint_states, the monitor computes its tick (lambda_min eq. 5, Theorem 1 eq. 9,
Theorem 2 eq. 14) and publishes ~/lambda_min, and only then is the next step published. So the
demo runs as fast as the monitor keeps up (faster than real time), and no message can be lost.
The recorder writes joint_states, robot_description, the tracer's ~/target, /diagnostics and
the monitor's per-tick topics into one bag.

"Messages dropped" is defined as: joint_states published - monitor ticks (ticks = ~/lambda_min
messages received), and, per recorded topic, published - recorded. The published counts are
the tracer's counters (joint_states, target, robot_description), the monitor ticks for its three
per-tick topics, and the messages an independent probe subscription received for /diagnostics
(the monitor publishes it from its own timer).
"""
from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from singularity_monitor.core.extremes import RunningMin, bottleneck

DEFAULT_OUT = Path("bags") / "demo"
MONITOR_NAME = "singularity_monitor"


@dataclass(frozen=True)
class Bottleneck:
    """A group's bottleneck over the ticks outside D (the shared rule), with its three numbers
    at that tick: the first-order margin (eq. 9 / 14, the paper's estimate), the certified
    radius and the exact margin (docs/derivation.md §2, §1)."""

    key: str
    first_order: float
    unit: str
    tick: int
    certified: float = math.nan
    exact: float = math.nan


@dataclass
class DemoResult:
    """What one demo run measured (all figures from the monitor's published outputs)."""

    out: Path
    steps: int
    sim_time: float
    wall_time: float
    ticks: int
    unsolved: int
    rms_error: float
    max_error: float
    lambda_min: tuple[float, float]
    lambda_0: float
    bottleneck_joint: Bottleneck | None
    bottleneck_virtual: Bottleneck | None
    singular_ticks: int = 0  # ticks with lambda_min < lambda_0 (every margin 0 there)
    interrupted: str = ""  # the signal that stopped the run early (SIGINT, SIGTERM), if any
    published: dict[str, int] = field(default_factory=dict)
    recorded: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    #: the stated errors (rad or m, by kind) and the uncertainty box: certified ticks (per-tick
    #: certified scale >= 1) and the levels of the monitor's "uncertainty box" statuses
    stated: str = ""
    box_certified_ticks: int = 0
    box_levels: dict[str, int] = field(default_factory=dict)

    @property
    def total_dropped(self) -> int:
        return int(sum(abs(v) for v in self.dropped.values()))


def _monitor_overrides(base_link: str, tip_link: str):
    """config/monitor.yaml (the URDF comes from the tracer's robot_description topic)."""
    from rclpy.parameter import Parameter

    from singularity_monitor import resources

    values = resources.node_parameters("monitor.yaml")
    values.pop("robot_description", None)
    # every tick evaluated and on the per-tick topics: the demo counts ticks by ~/lambda_min
    # messages and records them all
    values.update(base_link=base_link, tip_link=tip_link, tick_topics="every",
                  skip_backlog=3600.0)
    return [Parameter(k, value=v) for k, v in values.items()]


def _spin_until(executor, condition, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not condition():
        if time.monotonic() > deadline:
            return False
        executor.spin_once(timeout_sec=0.01)
    return True


def run_demo(out: Path = DEFAULT_OUT, duration: float | None = None,
             period_fraction: float = 1.0, ros_args: Sequence[str] = (),
             tracer_parameters: dict | None = None, stop=None) -> DemoResult:
    """Run the demo and record ``out`` (a bag this package wrote there is replaced).
    ``duration`` (simulated s) overrides ``period_fraction`` of the curve's period;
    ``tracer_parameters`` are tracer parameter overrides (e.g. another arm's
    robot_description, base_link, tip_link). ``stop``: a
    :class:`~singularity_monitor.ros.spin.StopRequest`; once set, no further step is taken and
    the run ends as at its end (every published message recorded, the bag finalised).
    ValueError on bad input, and for an existing ``out`` that is not a bag this package wrote
    (:func:`~singularity_monitor.data.outdir.check_replaceable`: nothing else is deleted)."""
    def stopped() -> bool:
        return stop is not None and stop.is_set()

    from singularity_monitor.data.outdir import OutputRefused, check_replaceable

    try:
        check_replaceable(out, "--out", bag=True)  # before any node starts
    except OutputRefused as exc:
        raise ValueError(str(exc)) from None

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from singularity_monitor.data.bag import BagError, BagWriter
    from singularity_monitor.ros.monitor import MonitorNode
    from singularity_monitor.ros.recorder import Recorder
    from singularity_monitor.ros.spin import init_context
    from singularity_monitor.ros.topics import (
        DIAGNOSTICS_TOPIC,
        JOINT_STATES_TOPIC,
        ROBOT_DESCRIPTION_TOPIC,
        monitor_topics,
    )
    from singularity_monitor.ros.tracer import TracerNode

    if not (math.isfinite(period_fraction) and period_fraction > 0):
        raise ValueError(f"--period-fraction must be > 0, got {period_fraction}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration must be > 0, got {duration}")
    from singularity_monitor.core.kinematics import warm_up

    warm_up()  # compile before rclpy owns SIGINT: a first-run Ctrl-C is then not lost
    # the commands' one way in: params files checked, rcl's own refusal line held back
    context = init_context("demo", ros_args)
    nodes = []
    recorder = None
    try:
        tracer = TracerNode(context=context, start_timer=False, parameter_overrides=[
            Parameter("record", value=""),
            *[Parameter(k, value=v) for k, v in (tracer_parameters or {}).items()]])
        nodes.append(tracer)
        tracer.set_duration(duration if duration is not None
                            else period_fraction * tracer.curve.period)
        sim = tracer.max_steps / tracer.rate
        monitor = MonitorNode(MONITOR_NAME, context=context, parameter_overrides=_monitor_overrides(
            tracer.chain.base_link, tracer.chain.tip_link))
        nodes.append(monitor)
        lambda_0 = float(monitor.get_parameter("lambda_0").value)
        # lambda_min, joint, geometry margins, scalars; then the monitor's ~/config
        tick_topics = monitor_topics(MONITOR_NAME, config=False)
        config_topic = monitor_topics(MONITOR_NAME)[-1]
        js_topic, urdf_topic = f"/{JOINT_STATES_TOPIC}", f"/{ROBOT_DESCRIPTION_TOPIC}"
        topics = [js_topic, urdf_topic, tracer.target_topic, DIAGNOSTICS_TOPIC, config_topic,
                  *tick_topics]

        probe = rclpy.create_node("demo_probe", context=context)
        nodes.append(probe)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        lam: list[float] = []
        # per tick: (names, first-order margins, certified radii) of each group
        margins: dict[str, list] = {"joint": [], "geometry": []}
        scalars: list[dict[str, float]] = []
        diag = [0]
        box_levels: dict[str, int] = {}
        box_status = f"{MONITOR_NAME}: uncertainty box"

        def on_lambda(msg):
            lam.append(msg.data)

        def on_margins(group: str):
            return lambda m: margins[group].append(
                (tuple(m.name), np.array(m.position), np.array(m.effort)))

        def on_diagnostics(msg):
            diag[0] += 1
            for st in msg.status:
                if st.name == box_status:
                    level = _LEVELS.get(bytes(st.level), "?")
                    box_levels[level] = box_levels.get(level, 0) + 1

        probe.create_subscription(Float64, tick_topics[0], on_lambda, qos)
        probe.create_subscription(JointState, tick_topics[1], on_margins("joint"), qos)
        probe.create_subscription(JointState, tick_topics[2], on_margins("geometry"), qos)
        probe.create_subscription(JointState, tick_topics[3], lambda m: scalars.append(
            dict(zip(m.name, m.position))), qos)
        probe.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, on_diagnostics, qos)

        try:
            writer = BagWriter(out, overwrite=True)
        except (BagError, OSError) as exc:
            raise ValueError(f"--out {out}: {exc}") from None
        rec_node = rclpy.create_node("demo_recorder", context=context)
        nodes.append(rec_node)
        recorder = Recorder(rec_node, writer, topics)

        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)

        def ready() -> bool:
            return (monitor.state.model is not None and not recorder.pending
                    and tracer._pub_js.get_subscription_count() >= 2
                    and all(probe.count_subscribers(t) >= 2 for t in tick_topics))
        if not _spin_until(executor, lambda: ready() or stopped(), 10.0):
            raise RuntimeError("the monitor and the recorder did not come up within 10 s "
                               f"(waiting for: {', '.join(recorder.pending) or 'matching'})")
        _spin_until(executor, stopped, 0.2)  # let the endpoint matching settle
        if monitor.state.model is not None:
            monitor.state.model.evaluate(tracer.tracer.theta0)  # compile/load the kernel first

        t_start = time.monotonic()
        positions: list[np.ndarray] = []  # the published configuration of every step
        while not tracer.done and not stopped():
            r = tracer.step()
            if r is not None:
                positions.append(np.asarray(r.theta + tracer.offsets, dtype=float))
            k = tracer.published["joint_states"]
            _spin_until(executor, lambda k=k: len(lam) >= k, 5.0)
        wall = time.monotonic() - t_start

        ticks = len(lam)
        published = {
            js_topic: tracer.published["joint_states"],
            urdf_topic: tracer.published["robot_description"],
            tracer.target_topic: tracer.published["target"],
            config_topic: monitor.configs_published,
            **{t: ticks for t in tick_topics},
        }

        def all_recorded() -> bool:
            counts = recorder.counts
            # the probe's copies too: ~/lambda_min counts the ticks, but the last tick's
            # margins may still be on their way (its bottleneck was missed before)
            return all(counts.get(t, 0) >= n for t, n in published.items()) and \
                counts.get(DIAGNOSTICS_TOPIC, 0) >= diag[0] and \
                min(len(margins["joint"]), len(margins["geometry"]), len(scalars)) >= ticks
        _spin_until(executor, all_recorded, 5.0)
        published[DIAGNOSTICS_TOPIC] = diag[0]
        recorded = recorder.counts
        recorder.close()
        recorder = None
        dropped = {"joint_states -> monitor ticks": published[js_topic] - ticks}
        dropped.update({t: n - recorded.get(t, 0) for t, n in published.items()})
        tr = tracer.tracer
        trace_err = _tracking_errors(tracer.errors)
        model = monitor.state.model
        elements = {e.key: e for e in model.elements}
        b_joint = _published_bottleneck(lam, margins["joint"], lambda_0, elements)
        b_virtual = _published_bottleneck(lam, margins["geometry"], lambda_0, elements)
        b_joint, b_virtual = (_with_exact(model, b, positions) for b in (b_joint, b_virtual))
        return DemoResult(
            out=Path(out), steps=tr.steps, sim_time=sim, wall_time=wall, ticks=ticks,
            unsolved=tr.unsolved, rms_error=trace_err[0], max_error=trace_err[1],
            lambda_min=(min(lam), max(lam)) if lam else (math.nan, math.nan), lambda_0=lambda_0,
            bottleneck_joint=b_joint, bottleneck_virtual=b_virtual,
            singular_ticks=sum(1 for v in lam if v < lambda_0), published=published,
            recorded=recorded, dropped=dropped,
            interrupted=(stop.signal or "") if stopped() else "",
            stated=_stated(monitor.state.config),
            box_certified_ticks=sum(1 for s in scalars if s.get("certified_scale", 0.0) >= 1.0),
            box_levels=box_levels)
    finally:
        if recorder is not None:
            recorder.close()
        for node in reversed(nodes):
            try:
                node.destroy_node()
            except Exception:  # noqa: BLE001
                pass
        if context.ok():
            rclpy.shutdown(context=context)


def _tracking_errors(errors: Sequence[float]) -> tuple[float, float]:
    """(RMS, max) of |p(theta) - p_target| over the steps."""
    e = np.asarray(errors, dtype=float)
    if e.size == 0:
        return math.nan, math.nan
    return float(np.sqrt(np.mean(e ** 2))), float(e.max())


_LEVELS = {b"\x00": "OK", b"\x01": "WARN", b"\x02": "ERROR", b"\x03": "STALE"}


def _published_bottleneck(lam: Sequence[float], rows: list, lambda_0: float,
                          elements: dict) -> Bottleneck | None:
    """A group's bottleneck over the ticks outside D by the shared rule, from the published
    margins; ``rows``: the group's (names, first-order, certified) per tick, in tick order (the
    k-th message of each per-tick topic is tick k: reliable, and checked for drops)."""
    n = min(len(lam), len(rows))
    if n == 0:
        return None
    names = rows[0][0]
    values = np.array([r[1] for r in rows[:n]])
    minima = RunningMin(len(names))
    ticks = np.arange(n, dtype=np.int64)
    minima.update(values, 0, ticks, ticks, keep=np.asarray(lam[:n]) >= lambda_0)
    b = bottleneck(names, minima.value)
    if b is None:
        return None
    tick = int(minima.tick[b.index])
    certified = rows[tick][2]
    return Bottleneck(b.key, b.value, elements[b.key].unit, tick,
                      float(certified[b.index]) if len(certified) > b.index else math.nan)


def _with_exact(model, b: Bottleneck | None, positions: list) -> Bottleneck | None:
    """``b`` with its exact margin at its tick (about 1 ms: one configuration)."""
    if b is None or model.certifier is None or b.tick >= len(positions):
        return b
    index = [e.key for e in model.elements].index(b.key)
    exact = model.certifier.exact(positions[b.tick], which=[index]).value[index]
    return Bottleneck(b.key, b.first_order, b.unit, b.tick, b.certified, float(exact))


def _stated(config) -> str:
    """The stated errors of the monitor's configuration, for the table."""
    joint = (", ".join(f"{v:g}" for v in config.joint_uncertainties)
             if config.joint_uncertainties else f"{config.joint_uncertainty:g}")
    return (f"joints {joint} rad, translations {config.translation_uncertainty:g} m, "
            f"rotations {config.rotation_uncertainty:g} rad")


def format_table(r: DemoResult) -> str:
    """The short summary table the demo prints."""
    def margin(b: Bottleneck | None) -> str:
        if b is None:
            return "-"
        more = [f"certified {b.certified:.4f}"] if math.isfinite(b.certified) else []
        if not math.isnan(b.exact):
            more.append(f"exact {b.exact:.4f}" if math.isfinite(b.exact) else
                        "exact: no crossing within range")
        return f"{b.key}  {b.first_order:.4f} {b.unit} first-order" + \
            (f" ({', '.join(more)})" if more else "")

    def box() -> str:
        levels = ", ".join(f"{n} {level}" for level, n in sorted(r.box_levels.items()))
        return (f"{r.stated} at once: certified at {r.box_certified_ticks} of {r.ticks} ticks; "
                f"diagnostics windows {levels or 'none'}")

    outside = "  (ticks outside the region)" if r.singular_ticks else ""
    rows = [
        ("simulated / wall time", f"{r.sim_time:.2f} s / {r.wall_time:.2f} s ({r.steps} steps)"),
        ("lambda_min min / max", f"{r.lambda_min[0]:.5f} / {r.lambda_min[1]:.5f} "
                                 f"(lambda_0 = {r.lambda_0:g})"),
        ("ticks in singular region",
         f"{r.singular_ticks} of {r.ticks}"
         + (" (ENTERS the singular region)" if r.singular_ticks else "")),
        ("bottleneck joint", margin(r.bottleneck_joint) + outside),
        ("bottleneck virtual joint", margin(r.bottleneck_virtual) + outside),
        ("uncertainty box", box()),
        ("tracking error rms / max", f"{r.rms_error * 1e3:.3f} mm / {r.max_error * 1e3:.3f} mm"),
        ("QP steps not solved", str(r.unsolved)),
        ("ticks", str(r.ticks)),
        ("messages dropped", f"{r.total_dropped} (joint_states - ticks: "
                             f"{r.dropped.get('joint_states -> monitor ticks', 0)}; "
                             f"published - recorded: "
                             f"{sum(v for k, v in r.dropped.items() if k.startswith('/'))})"),
        ("bag", f"{r.out} ({sum(r.recorded.values())} messages)"),
    ]
    if r.interrupted:
        rows.insert(0, ("stopped early", f"by {r.interrupted} after {r.steps} steps"))
    width = max(len(k) for k, _ in rows)
    return "\n".join(f"{k:<{width}}  {v}" for k, v in rows)


__all__ = ["DEFAULT_OUT", "Bottleneck", "DemoResult", "format_table", "run_demo"]
