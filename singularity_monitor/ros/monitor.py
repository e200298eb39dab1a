"""The live singularity monitor node: joint_states in, lambda_min and margins out.

A thin rclpy adapter around :class:`singularity_monitor.live.monitor_state.MonitorState` (merging,
validation, window) and :mod:`singularity_monitor.live.diagnostics` (statuses); the numbers come
from :class:`singularity_monitor.core.margins.MarginModel` only (lambda_min of eq. 5, Theorem 1
eq. 9, Theorem 2 eq. 14).

Construct in-process (sharing a Context and an executor with other nodes)::

    node = MonitorNode(context=ctx, node_name="singularity_monitor",
                       parameter_overrides=[Parameter("robot_description", value=urdf), ...])
    executor.add_node(node)

Subscribes: ``joint_states`` (sensor_msgs/JointState, best effort: matches reliable and
best-effort publishers), ``robot_description`` (std_msgs/String, reliable + transient_local,
only while the robot_description parameter is empty).
Publishes: ``/diagnostics`` (every publish_period), per tick ``~/lambda_min``
(std_msgs/Float64, unstamped), ``~/joint_margins`` and ``~/geometry_margins``
(sensor_msgs/JointState: name = element, position = margin, velocity = dlambda, effort =
certified radius) and ``~/scalars`` (sensor_msgs/JointState: name = the schema's tick fields,
lambda_min ..., position = their values), these three stamped with the source joint_states
stamp; and the latched ``~/config`` (std_msgs/String, JSON: the configuration the margins are
computed with, on every model change). See docs/monitor.md.

Several chains (``chains: [left, right]``, :mod:`singularity_monitor.live.chains`): one
:class:`~singularity_monitor.ros.chain_outputs.ChainOutputs` (a MonitorState and publishers)
per chain, topics ``~/<chain>/...``, statuses ``<node>: <chain> <task>``; the one
joint_states subscription feeds every chain the same batch (docs/monitor.md, "Several
chains").

Threads: joint_states is not served by the executor. A thread owned by the node
(:class:`~singularity_monitor.ros.fast_io.DedicatedSubscription`) waits on a wait set holding
only that subscription (plus a stop guard condition), sleeps ``tick_period`` between
wake-ups, takes the queued messages (at most the QoS depth per wake-up) as CDR bytes and hands
them to :meth:`MonitorState.on_raw_batch` (decoded and merged in order, the complete states
evaluated in one batch, each still a tick; late ones skipped and counted when the node falls
behind), then publishes the four per-tick messages, pre-serialised, of the newest tick or of
every tick (``tick_topics``). See docs/monitor.md, "Batched ticks". Everything else
(parameter services, the diagnostics timer, the robot_description subscription) runs on
whatever executor the node is added to. Model swaps and the diagnostics window are guarded
by one lock shared with the tick thread. The thread stops in
:meth:`MonitorNode.destroy_node` and on context shutdown.
"""
from __future__ import annotations

import threading
import time

import numba
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message
from rclpy.subscription import Subscription
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from singularity_monitor.errors import ConfigError
from singularity_monitor.live.chains import (
    CHAIN_PARAMETERS,
    chain_config,
    check_chain_names,
    parameter_name,
)
from singularity_monitor.live.diagnostics import Status
from singularity_monitor.live.input_health import InputLag
from singularity_monitor.live.monitor_config import (
    DEFAULT_NODE_NAME,
    MODEL_PARAMETERS,
    MonitorConfig,
)
from singularity_monitor.live.monitor_state import MonitorState
from singularity_monitor.live.monitor_state import warm_up as warm_up_monitor
from singularity_monitor.live.text import clean
from singularity_monitor.ros import qos
from singularity_monitor.ros.chain_outputs import ChainOutputs
from singularity_monitor.ros.fast_io import DedicatedSubscription
from singularity_monitor.ros.params import declare, descriptor, values_of
from singularity_monitor.ros.topics import (
    CONFIG_TOPIC,
    DIAGNOSTICS_TOPIC,
    GEOMETRY_MARGINS_TOPIC,
    JOINT_MARGINS_TOPIC,
    JOINT_STATES_TOPIC,
    LAMBDA_MIN_TOPIC,
    ROBOT_DESCRIPTION_TOPIC,
    SCALARS_TOPIC,
    monitor_topics,
)

LOG_THROTTLE_S = 5.0



#: how long destroy_node waits for the joint_states thread to end
THREAD_JOIN_S = 2.0


class MonitorNode(Node):
    """The ``singularity_monitor`` node. ValueError for parameter overrides of a wrong type or
    out of range (the message names the parameter); ConfigError for a bad chain of
    ``chains`` (one line naming the chain)."""

    def __init__(self, node_name: str = DEFAULT_NODE_NAME, *, context=None,
                 namespace: str | None = None,
                 parameter_overrides: list[Parameter] | None = None, **node_kwargs):
        super().__init__(node_name, context=context, namespace=namespace,
                         parameter_overrides=parameter_overrides, **node_kwargs)
        self._log = self.get_logger()
        try:
            config = declare(self, MonitorConfig)
            self._chain_names = check_chain_names(config.chains)
            configs = self._declare_chains(config)
        except ConfigError:
            self.destroy_node()
            raise
        self._urdf_param = config.robot_description
        #: one per chain (one named "" without the chains parameter): state and publishers
        self.chains = [ChainOutputs(self, name, MonitorState(
            c, node_name=self.get_name(), now=time.monotonic(), chain=name))
            for name, c in configs]
        #: the first chain's state (the only one without the chains parameter)
        self.state = self.chains[0].state
        #: guards every chain's state between the tick thread and the executor
        self._lock = threading.RLock()
        self.configs_published = 0
        self._pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC,
                                               qos.DIAGNOSTICS_QOS)
        self._input_lag = InputLag()
        # Compile (or load from numba's cache) the merge and margins kernels now: on a fresh
        # install a first-message compile takes seconds, and joint_states would overflow.
        warm_up_monitor()

        self._urdf_sub: Subscription | None = None
        if self._urdf_param:
            if self._chain_names:  # a chain that is not in the given URDF: refused, one line
                self._refuse_bad_chains(self._urdf_param)
            self._apply_urdf(self._urdf_param)
        else:
            self._subscribe_urdf()
        self._timer = self.create_timer(config.publish_period, self._publish_diagnostics)
        self._pending: list[tuple] | None = None
        self._serial_kernels = False
        #: wake-ups of the joint_states thread that took messages (each is one batch)
        self.batches = 0
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)
        # not self.create_subscription: the executor must not wait on / take from it as well
        self._js: DedicatedSubscription | None = DedicatedSubscription(
            self, JointState, JOINT_STATES_TOPIC, qos.JOINT_STATES_QOS, self._on_batch,
            self._on_tick_error, name=f"{self.get_name()}_joint_states", on_lost=self._on_lost,
            period=config.tick_period)
        self._js.start()
        if self.state.model is None:  # say what the node waits for, not just stay silent
            cfg = self.state.config
            if not (cfg.base_link and cfg.tip_link):
                self._log.warning("base_link and tip_link are not set: no chain to monitor "
                                  "(e.g. --ros-args --params-file config/monitor.yaml)")
            if self._urdf_sub is not None:
                self._log.info(f"waiting for the URDF on "
                               f"{self.resolve_topic_name(ROBOT_DESCRIPTION_TOPIC)} "
                               "(robot_state_publisher) or the robot_description parameter")

    def _declare_chains(self, top: MonitorConfig) -> list[tuple[str, MonitorConfig]]:
        """Declare ``<chain>.<parameter>`` of every chain (unset: the top-level value) and
        return every chain's configuration; ``[("", top)]`` without ``chains``."""
        if not self._chain_names:
            return [("", top)]
        out = []
        for chain in self._chain_names:
            for name in CHAIN_PARAMETERS:
                d = descriptor(MonitorConfig.spec(name))
                d.name = parameter_name(chain, name)
                d.description = f"chain {chain}: {d.description}; unset: the top-level {name}"
                d.floating_point_range = []  # checked by the declaration, as any value is
                self.declare_parameter(d.name, None, d)
            out.append((chain, chain_config(top, chain, self._chain_values(chain, {}))))
        return out

    def _chain_values(self, chain: str, updates: dict) -> dict:
        """A chain's own parameter values (None: unset), with ``updates`` by full name."""
        out = {}
        for name in CHAIN_PARAMETERS:
            full = parameter_name(chain, name)
            out[name] = updates[full] if full in updates else self.get_parameter(full).value
        return out

    def _refuse_bad_chains(self, urdf: str) -> None:
        for io in self.chains:
            prepared = io.state.prepare_urdf(urdf)
            if prepared.robot is not None and prepared.error is not None:
                self.destroy_node()
                raise ConfigError(clean(io.label + prepared.error))

    def destroy_node(self) -> None:
        """Stop the joint_states thread (wake + join), then destroy the node as usual."""
        js, self._js = getattr(self, "_js", None), None
        if js is not None and not js.destroy(THREAD_JOIN_S):
            self._log.warning(f"joint_states thread did not stop within {THREAD_JOIN_S} s")
        for io in getattr(self, "chains", ()):
            io.state.close()  # the exact-margins threads
        super().destroy_node()

    # -- parameters --------------------------------------------------------------------------
    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        """Refuse a bad change with a reason: the new models are built here (outside the tick
        lock), and only swapped in after."""
        updates = {p.name: p.value for p in params}
        values = values_of(self, MonitorConfig)
        values.update({k: v for k, v in updates.items() if k in values})
        changed = set(updates)
        pending = []
        try:
            if tuple(values["chains"] or ()) != self._chain_names:
                raise ValueError("chains is read at start-up: restart the node to change it")
            top = MonitorConfig.from_values(values)
            urdf = top.robot_description if "robot_description" in changed else ""
            for io in self.chains:
                pending.append(self._prepare_chain(io, top, updates, urdf))
        except ValueError as exc:
            self._pending = None
            return SetParametersResult(successful=False, reason=str(exc))
        self._pending = pending
        return SetParametersResult(successful=True)

    def _prepare_chain(self, io: ChainOutputs, top: MonitorConfig, updates: dict,
                       urdf: str) -> tuple:
        """(chain, config, model, prepared URDF, rebuild) of one chain for a change;
        ValueError naming the chain."""
        changed = set(updates)
        own: set[str] = set()
        config = top
        if io.name:
            own = {parameter_name(io.name, p) for p in CHAIN_PARAMETERS}
            config = chain_config(top, io.name, self._chain_values(io.name, updates))
        prepared = model = None
        rebuild = bool(changed & (set(MODEL_PARAMETERS) | own) - {"robot_description"})
        try:
            if urdf:
                prepared = io.state.prepare_urdf(urdf, config)
                if prepared.error is not None:
                    raise ValueError(prepared.error)
            elif rebuild:
                model = io.state.candidate(config)
        except ValueError as exc:
            raise ValueError(io.label + str(exc)) from None
        return io, config, model, prepared, rebuild

    def _apply_parameters(self, params: list[Parameter]) -> None:
        if self._pending is None:
            return
        pending, self._pending = self._pending, None
        changed = {p.name for p in params}
        old_period = self.state.config.publish_period
        if "robot_description" in changed:
            self._urdf_param = urdf = pending[0][1].robot_description
            if urdf:
                self._unsubscribe_urdf()
            else:
                self._subscribe_urdf()
        for io, config, model, prepared, rebuild in pending:
            error = None
            with self._lock:
                if prepared is not None:  # the URDF's model, built with the new parameters
                    io.state.apply_config(config)
                    error = io.state.use_urdf(prepared)
                elif rebuild:
                    error = io.state.set_config(config, model)
                else:
                    io.state.apply_config(config)
            if prepared is not None:
                self._report_urdf(io, error)
            elif error:
                self._log.error(io.label + error)
        config = self.state.config
        if self._js is not None:
            self._js.period = config.tick_period
        if config.publish_period != old_period:
            self.destroy_timer(self._timer)
            self._timer = self.create_timer(config.publish_period, self._publish_diagnostics)
        self._log.info(f"parameters updated: {', '.join(sorted(changed))}")
        self._publish_config()

    # -- URDF --------------------------------------------------------------------------------
    def _subscribe_urdf(self) -> None:
        if self._urdf_sub is None:
            self._urdf_sub = self.create_subscription(String, ROBOT_DESCRIPTION_TOPIC,
                                                      self._on_robot_description,
                                                      qos.ROBOT_DESCRIPTION_QOS)

    def _unsubscribe_urdf(self) -> None:
        if self._urdf_sub is not None:
            self.destroy_subscription(self._urdf_sub)
            self._urdf_sub = None

    def _on_robot_description(self, msg: String) -> None:
        self._apply_urdf(msg.data)

    def _apply_urdf(self, text: str) -> None:
        # parse and build without the lock (a large URDF takes most of a second: the tick
        # thread must not wait for it), then swap the model in under it
        for io in self.chains:
            prepared = io.state.prepare_urdf(text)
            with self._lock:
                error = io.state.use_urdf(prepared)
            self._report_urdf(io, error)

    def _report_urdf(self, io: ChainOutputs, error: str | None) -> None:
        with self._lock:
            model, robot_name = io.state.model, io.state.robot_name
        if error:
            self._log.error(clean(io.label + error), throttle_duration_sec=LOG_THROTTLE_S)
            return
        assert model is not None, "use_urdf keeps a model whenever it reports no error"
        c = model.chain
        self._log.info(clean(f"{io.label}model: {robot_name} {c.base_link} -> {c.tip_link}, "
                             f"{len(model.joint_names)} joints, "
                             f"{len(model.virtual_names)} virtual joints"))
        for note in model.notes:
            (self._log.warning if note.severity == "warning" else self._log.info)(
                f"{io.label}{note}")
        self._publish_config()

    # -- per tick (the joint_states thread) ---------------------------------------------------
    def _on_batch(self, taken: list[tuple[bytes, dict]]) -> None:
        """The serialised joint_states messages of one wake-up, oldest first (called by the
        joint_states thread), each with the middleware's message info (send and receipt
        times, publisher sequence number): decoded, merged and evaluated in one batch by
        :meth:`MonitorState.on_raw_batch` for each chain, then the per-tick messages of
        every tick (``tick_topics: every``) or of the newest (``newest``) are published."""
        if not self._serial_kernels:
            # this thread runs the batch kernel on itself: numba's parallel pool costs more in
            # hand-overs than a wake-up's few dozen configurations gain on a shared 2-core
            # machine (2.9 ms instead of 0.09 ms per configuration measured, batches of 10)
            numba.set_num_threads(1)  # per calling thread
            self._serial_kernels = True
        self.batches += 1
        outs = []
        rejected = []
        with self._lock:
            # by the local clock only: the publisher's may be another host's (InputLag);
            # one clock reading for the wake-up: its messages are processed together
            now_ns, one = time.time_ns(), self.state.health.publishers == 1
            lag_of = self._input_lag
            batch = [(raw, lag_of(info, now_ns, one),
                      info.get("publication_sequence_number") if isinstance(info, dict)
                      else None) for raw, info in taken]
            now = time.monotonic()
            for io in self.chains:  # the same messages, merged and evaluated per chain
                state = io.state
                state.health.burst(len(taken))
                result = state.on_raw_batch(batch, now, fallback=_rclpy_decode)
                # the ticks tick_topics publishes (every one, or the newest)
                outs.append((io, [io.serialise(taken[k][0], m) for k, m in result.ticks]))
                if result.rejected is not None:
                    rejected.append(io.label + result.rejected)
        for reason in rejected:
            self._log.warning(f"joint_states rejected: {reason}",
                              throttle_duration_sec=LOG_THROTTLE_S)
        for io, out in outs:
            io.publish(out)

    def _publish_config(self) -> None:
        """Each chain's configuration on its latched ``config`` topic (when it changed)."""
        for io in self.chains:
            self.configs_published += io.publish_config(self._lock)

    def _on_lost(self, count: int) -> None:
        """The middleware reported ``count`` more joint_states lost."""
        with self._lock:
            for io in self.chains:
                io.state.health.lost_events += count

    def _on_tick_error(self, exc: BaseException) -> None:
        self._log.error(clean(f"joint_states message not processed: {exc!r}"),
                        throttle_duration_sec=LOG_THROTTLE_S)

    # -- diagnostics -------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        js = self._js
        publishers = js.get_publisher_count() if js is not None else -1
        now = time.monotonic()
        statuses = []
        with self._lock:
            for io in self.chains:
                io.state.health.publishers = publishers
                statuses += io.state.take_statuses(now)
        out = DiagnosticArray()
        out.header.stamp = self.get_clock().now().to_msg()
        out.status = [to_msg(s) for s in statuses]
        self._pub_diag.publish(out)


def _rclpy_decode(raw: bytes) -> tuple:
    """(names, positions) by rclpy's deserializer (encodings the fast decoder leaves out)."""
    msg = deserialize_message(raw, JointState)
    return msg.name, msg.position


def to_msg(status: Status) -> DiagnosticStatus:
    """Plain :class:`~singularity_monitor.live.diagnostics.Status` -> diagnostic_msgs."""
    return DiagnosticStatus(level=bytes([status.level]), name=status.name,
                            message=status.message, hardware_id=status.hardware_id,
                            values=[KeyValue(key=k, value=v) for k, v in status.values])


__all__ = ["CONFIG_TOPIC", "DIAGNOSTICS_TOPIC", "GEOMETRY_MARGINS_TOPIC", "JOINT_MARGINS_TOPIC",
           "JOINT_STATES_TOPIC", "LAMBDA_MIN_TOPIC", "MonitorNode", "ROBOT_DESCRIPTION_TOPIC",
           "SCALARS_TOPIC", "monitor_topics", "to_msg"]
