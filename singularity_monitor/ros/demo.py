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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from singularity_monitor.core.extremes import RunningMin, bottleneck

if TYPE_CHECKING:  # rclpy and the nodes load only when the demo runs
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.context import Context
    from rclpy.executors import Executor
    from rclpy.node import Node
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64

    from singularity_monitor.core.margins import MarginModel
    from singularity_monitor.ros.monitor import MonitorNode
    from singularity_monitor.ros.recorder import Recorder
    from singularity_monitor.ros.spin import StopRequest
    from singularity_monitor.ros.tracer import TracerNode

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
             tracer_parameters: dict | None = None, stop: StopRequest | None = None
             ) -> DemoResult:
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

    _check_arguments(out, duration, period_fraction)  # before any node starts

    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from singularity_monitor.core.kinematics import warm_up
    from singularity_monitor.ros.spin import init_context
    from singularity_monitor.ros.topics import (
        DIAGNOSTICS_TOPIC,
        JOINT_STATES_TOPIC,
        ROBOT_DESCRIPTION_TOPIC,
        monitor_topics,
    )

    warm_up()  # compile before rclpy owns SIGINT: a first-run Ctrl-C is then not lost
    # the commands' one way in: params files checked, rcl's own refusal line held back
    context = init_context("demo", ros_args)
    nodes: list[Node] = []
    recorder: Recorder | None = None
    try:
        tracer, monitor = _start_nodes(context, nodes, tracer_parameters, duration,
                                       period_fraction)
        # lambda_min, joint, geometry margins, scalars; then the monitor's ~/config
        tick_topics = monitor_topics(MONITOR_NAME, config=False)
        config_topic = monitor_topics(MONITOR_NAME)[-1]
        js_topic, urdf_topic = f"/{JOINT_STATES_TOPIC}", f"/{ROBOT_DESCRIPTION_TOPIC}"
        topics = [js_topic, urdf_topic, tracer.target_topic, DIAGNOSTICS_TOPIC, config_topic,
                  *tick_topics]

        probe_node = rclpy.create_node("demo_probe", context=context)
        nodes.append(probe_node)
        probe = _Probe()
        probe.subscribe(probe_node, tick_topics)
        recorder = _open_recorder(out, context, nodes, topics)

        executor = SingleThreadedExecutor(context=context)
        for node in nodes:
            executor.add_node(node)
        _wait_until_ready(executor, tracer, monitor, recorder, probe_node, tick_topics, stopped)
        positions, wall = _step_through(executor, tracer, probe, stopped)

        ticks = len(probe.lam)
        published = {
            js_topic: tracer.published["joint_states"],
            urdf_topic: tracer.published["robot_description"],
            tracer.target_topic: tracer.published["target"],
            config_topic: monitor.configs_published,
            **{t: ticks for t in tick_topics},
        }
        recorded = _drain_recording(executor, recorder, probe, published)
        recorder.close()
        recorder = None
        dropped = {"joint_states -> monitor ticks": published[js_topic] - ticks}
        dropped.update({t: n - recorded.get(t, 0) for t, n in published.items()})
        return _result(out, tracer, monitor, probe, positions, wall, published, recorded,
                       dropped, interrupted=(stop.signal or "") if stop is not None
                       and stopped() else "")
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


def _check_arguments(out: Path, duration: float | None, period_fraction: float) -> None:
    """ValueError for an ``out`` that may not be replaced or a bad duration / fraction."""
    from singularity_monitor.data.outdir import OutputRefused, check_replaceable

    try:
        check_replaceable(out, "--out", bag=True)
    except OutputRefused as exc:
        raise ValueError(str(exc)) from None
    if not (math.isfinite(period_fraction) and period_fraction > 0):
        raise ValueError(f"--period-fraction must be > 0, got {period_fraction}")
    if duration is not None and not (math.isfinite(duration) and duration > 0):
        raise ValueError(f"--duration must be > 0, got {duration}")


def _start_nodes(context: Context, nodes: list[Node], tracer_parameters: dict | None,
                 duration: float | None, period_fraction: float
                 ) -> tuple[TracerNode, MonitorNode]:
    """The tracer (its run length set) and the monitor on its chain, each appended to
    ``nodes`` as soon as it exists (so the caller destroys it whatever follows)."""
    from rclpy.parameter import Parameter

    from singularity_monitor.ros.monitor import MonitorNode
    from singularity_monitor.ros.tracer import TracerNode

    tracer = TracerNode(context=context, start_timer=False, parameter_overrides=[
        Parameter("record", value=""),
        *[Parameter(k, value=v) for k, v in (tracer_parameters or {}).items()]])
    nodes.append(tracer)
    tracer.set_duration(duration if duration is not None
                        else period_fraction * tracer.curve.period)
    monitor = MonitorNode(MONITOR_NAME, context=context, parameter_overrides=_monitor_overrides(
        tracer.chain.base_link, tracer.chain.tip_link))
    nodes.append(monitor)
    return tracer, monitor


_BOX_STATUS = f"{MONITOR_NAME}: uncertainty box"


@dataclass
class _Probe:
    """What an independent probe subscription received of the monitor's per-tick topics and
    of /diagnostics (the published counts the recorded ones are checked against)."""

    lam: list[float] = field(default_factory=list)
    #: per tick: (names, first-order margins, certified radii) of each group
    margins: dict[str, list] = field(default_factory=lambda: {"joint": [], "geometry": []})
    scalars: list[dict[str, float]] = field(default_factory=list)
    diagnostics: int = 0
    box_levels: dict[str, int] = field(default_factory=dict)

    def subscribe(self, node: Node, tick_topics: Sequence[str]) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import JointState
        from std_msgs.msg import Float64

        from singularity_monitor.ros.topics import DIAGNOSTICS_TOPIC

        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        node.create_subscription(Float64, tick_topics[0], self._on_lambda, qos)
        node.create_subscription(JointState, tick_topics[1], self._on_joint_margins, qos)
        node.create_subscription(JointState, tick_topics[2], self._on_geometry_margins, qos)
        node.create_subscription(JointState, tick_topics[3], self._on_scalars, qos)
        node.create_subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, self._on_diagnostics, qos)

    def _on_lambda(self, msg: Float64) -> None:
        self.lam.append(msg.data)

    def _on_joint_margins(self, msg: JointState) -> None:
        self.margins["joint"].append(
            (tuple(msg.name), np.array(msg.position), np.array(msg.effort)))

    def _on_geometry_margins(self, msg: JointState) -> None:
        self.margins["geometry"].append(
            (tuple(msg.name), np.array(msg.position), np.array(msg.effort)))

    def _on_scalars(self, msg: JointState) -> None:
        self.scalars.append(dict(zip(msg.name, msg.position)))

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        self.diagnostics += 1
        for st in msg.status:
            if st.name == _BOX_STATUS:
                level = _LEVELS.get(bytes(st.level), "?")
                self.box_levels[level] = self.box_levels.get(level, 0) + 1


def _open_recorder(out: Path, context: Context, nodes: list[Node], topics: list[str]
                   ) -> Recorder:
    """A recorder of ``topics`` into a new bag at ``out`` (ValueError if it cannot be made)."""
    import rclpy

    from singularity_monitor.data.bag import BagError, BagWriter
    from singularity_monitor.ros.recorder import Recorder

    try:
        writer = BagWriter(out, overwrite=True)
    except (BagError, OSError) as exc:
        raise ValueError(f"--out {out}: {exc}") from None
    rec_node = rclpy.create_node("demo_recorder", context=context)
    nodes.append(rec_node)
    return Recorder(rec_node, writer, topics)


def _wait_until_ready(executor: Executor, tracer: TracerNode, monitor: MonitorNode,
                      recorder: Recorder, probe_node: Node, tick_topics: Sequence[str],
                      stopped: Callable[[], bool]) -> None:
    """Spin until the monitor has its model and every subscription is matched (RuntimeError
    after 10 s), then load the kernel."""
    def ready() -> bool:
        return (monitor.state.model is not None and not recorder.pending
                and tracer._pub_js.get_subscription_count() >= 2
                and all(probe_node.count_subscribers(t) >= 2 for t in tick_topics))
    if not _spin_until(executor, lambda: ready() or stopped(), 10.0):
        raise RuntimeError("the monitor and the recorder did not come up within 10 s "
                           f"(waiting for: {', '.join(recorder.pending) or 'matching'})")
    _spin_until(executor, stopped, 0.2)  # let the endpoint matching settle
    if monitor.state.model is not None:
        monitor.state.model.evaluate(tracer.tracer.theta0)  # compile/load the kernel first


def _step_through(executor: Executor, tracer: TracerNode, probe: _Probe,
                  stopped: Callable[[], bool]) -> tuple[list[np.ndarray], float]:
    """Step the tracer in lock-step with the monitor's ticks: (the published configuration of
    every step, wall time s)."""
    t_start = time.monotonic()
    positions: list[np.ndarray] = []
    while not tracer.done and not stopped():
        r = tracer.step()
        if r is not None:
            positions.append(np.asarray(r.theta + tracer.offsets, dtype=float))
        k = tracer.published["joint_states"]
        _spin_until(executor, lambda k=k: len(probe.lam) >= k, 5.0)
    return positions, time.monotonic() - t_start


def _drain_recording(executor: Executor, recorder: Recorder, probe: _Probe,
                     published: dict[str, int]) -> dict[str, int]:
    """Spin until everything published is recorded (5 s at most); adds the probe's
    /diagnostics count to ``published``; the recorder's counts."""
    from singularity_monitor.ros.topics import DIAGNOSTICS_TOPIC

    ticks = len(probe.lam)

    def all_recorded() -> bool:
        counts = recorder.counts
        # the probe's copies too: ~/lambda_min counts the ticks, but the last tick's
        # margins may still be on their way (its bottleneck was missed before)
        return all(counts.get(t, 0) >= n for t, n in published.items()) and \
            counts.get(DIAGNOSTICS_TOPIC, 0) >= probe.diagnostics and \
            min(len(probe.margins["joint"]), len(probe.margins["geometry"]),
                len(probe.scalars)) >= ticks
    _spin_until(executor, all_recorded, 5.0)
    published[DIAGNOSTICS_TOPIC] = probe.diagnostics
    return recorder.counts


def _result(out: Path, tracer: TracerNode, monitor: MonitorNode, probe: _Probe,
            positions: list[np.ndarray], wall: float, published: dict[str, int],
            recorded: dict[str, int], dropped: dict[str, int], interrupted: str
            ) -> DemoResult:
    """The run's figures, from what the probe received (bottlenecks with their exact margin)."""
    lam = probe.lam
    lambda_0 = float(monitor.get_parameter("lambda_0").value)
    tr = tracer.tracer
    trace_err = _tracking_errors(tracer.errors)
    model = monitor.state.model
    # no model only when stopped before it came: then there was no tick, and no bottleneck
    elements = {e.key: e for e in model.elements} if model is not None else {}
    b_joint = _published_bottleneck(lam, probe.margins["joint"], lambda_0, elements)
    b_virtual = _published_bottleneck(lam, probe.margins["geometry"], lambda_0, elements)
    b_joint, b_virtual = (_with_exact(model, b, positions) for b in (b_joint, b_virtual))
    scalars = probe.scalars
    return DemoResult(
        out=Path(out), steps=tr.steps, sim_time=tracer.max_steps / tracer.rate, wall_time=wall,
        ticks=len(lam), unsolved=tr.unsolved, rms_error=trace_err[0], max_error=trace_err[1],
        lambda_min=(min(lam), max(lam)) if lam else (math.nan, math.nan), lambda_0=lambda_0,
        bottleneck_joint=b_joint, bottleneck_virtual=b_virtual,
        singular_ticks=sum(1 for v in lam if v < lambda_0), published=published,
        recorded=recorded, dropped=dropped, interrupted=interrupted,
        stated=_stated(monitor.state.config),
        box_certified_ticks=sum(1 for s in scalars if s.get("certified_scale", 0.0) >= 1.0),
        box_levels=probe.box_levels)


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


def _with_exact(model: MarginModel | None, b: Bottleneck | None, positions: list
                ) -> Bottleneck | None:
    """``b`` with its exact margin at its tick (about 1 ms: one configuration)."""
    if b is None or model is None or model.certifier is None or b.tick >= len(positions):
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
