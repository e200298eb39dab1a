"""The tracer node: the QP IK tracer of :mod:`singularity_monitor.core.tracer` as a ROS 2 node.

Publishes ``joint_states`` (sensor_msgs/JointState: every chain joint, position = simulated
theta + ``joint_offsets``, velocity = the QP's theta_dot), ``~/target`` (geometry_msgs/
PointStamped, the Lissajous target, frame base_link) and ``robot_description`` (std_msgs/
String, reliable + transient_local, depth 1, once at start-up). A wall timer at ``rate`` drives
one simulated step of 1/rate s per tick; stamps are simulated time (start wall time + steps/rate),
which equals wall time when the timer keeps up. ``duration`` > 0 stops after that many simulated
seconds (:attr:`TracerNode.done`). ``record`` records the three topics with the
:class:`~singularity_monitor.ros.recorder.Recorder` (``record_fsync``: none | chunk | close).
If the recording stops on a failure (a full disk), the tracer goes on publishing joint_states
and reports it on ``/diagnostics`` once a second (status ``tracer: recorder``, level ERROR,
message = the cause; the publisher is created only then, so a healthy recording's bag is
unchanged); :meth:`TracerNode.recorder_status` gives the state at any time.

Parameters are read once (defaults: config/tracer.yaml); bad values raise ValueError naming the
parameter, and later changes are refused with a reason. In-process use (the demo, tests)::

    node = TracerNode(context=ctx, parameter_overrides=[Parameter("rate", value=50.0)],
                      start_timer=False)
    node.step()   # one simulated step, published
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PointStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.publisher import Publisher
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import String

from singularity_monitor import resources
from singularity_monitor.core.tracer import StepResult
from singularity_monitor.core.tracer_config import TracerConfig
from singularity_monitor.core.urdf import load_urdf
from singularity_monitor.errors import SingularityMonitorError
from singularity_monitor.ros.fast_io import CdrJointStateOut
from singularity_monitor.ros.params import declare
from singularity_monitor.ros.qos import ROBOT_DESCRIPTION_QOS

if TYPE_CHECKING:  # imported when recording starts: a tracer that does not record skips it
    from singularity_monitor.ros.recorder import Recorder

DEFAULT_NODE_NAME = "tracer"
JOINT_STATES_TOPIC = "joint_states"
TARGET_TOPIC = "~/target"
ROBOT_DESCRIPTION_TOPIC = "robot_description"

#: reliable so a reliable recorder/subscriber matches; depth 100 (1 s at 100 Hz). The
#: robot_description QoS is the shared latched one (what robot_state_publisher offers).
JOINT_STATES_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                              reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.VOLATILE)


class TracerNode(Node):
    """The ``tracer`` node (module doc). ValueError on bad parameters, naming the parameter."""

    def __init__(self, node_name: str = DEFAULT_NODE_NAME, *, context=None,
                 namespace: str | None = None,
                 parameter_overrides: list[Parameter] | None = None,
                 start_timer: bool = True, **node_kwargs):
        super().__init__(node_name, context=context, namespace=namespace,
                         parameter_overrides=parameter_overrides, **node_kwargs)
        self.recorder: Recorder | None = None
        try:
            self._configure()
        except SingularityMonitorError:
            self.destroy_node()
            raise
        self.add_on_set_parameters_callback(self._refuse_changes)

        self._pub_js = self.create_publisher(JointState, JOINT_STATES_TOPIC, JOINT_STATES_QOS)
        self._pub_target = self.create_publisher(PointStamped, TARGET_TOPIC, JOINT_STATES_QOS)
        self._pub_urdf = self.create_publisher(String, ROBOT_DESCRIPTION_TOPIC,
                                               ROBOT_DESCRIPTION_QOS)
        self.published = {"joint_states": 0, "target": 0, "robot_description": 0}
        # Pre-serialised: no per-step message conversion, and the minimal CDR form that strict
        # readers (rosbags) accept whatever the joint names' lengths.
        self._js = CdrJointStateOut(self.chain.names)
        self._target = PointStamped()
        self._target.header.frame_id = self.chain.base_link
        self._t0_ns: int | None = None
        self.last: StepResult | None = None
        self.errors: list[float] = []   # |p(theta) - p_target| at the start of every step
        self.done = False
        self._pub_urdf.publish(String(data=self.urdf_text))
        self.published["robot_description"] += 1
        self._diag_timer = None
        self._pub_diag: Publisher | None = None
        if self.record:
            self._start_recorder()
            self._diag_timer = self.create_timer(1.0, self._check_recorder)
        self._wait_since = time.monotonic()
        self._timer = (self.create_timer(1.0 / self.rate, self._on_timer) if start_timer
                       else None)
        self.get_logger().info(
            f"tracing {self.chain.robot_name} {self.chain.base_link} -> {self.chain.tip_link}: "
            f"period {self.curve.period:.2f} s, {self.rate:g} Hz, "
            f"duration {'forever' if self.max_steps == 0 else f'{self.duration:g} s'}")

    # -- set-up ------------------------------------------------------------------------------
    def _configure(self) -> None:
        self.config = config = declare(self, TracerConfig)
        self.rate = config.rate
        self.duration = config.duration
        self.max_steps = int(round(self.duration * self.rate))
        urdf = config.robot_description
        self.urdf_text = urdf if urdf.strip() else resources.pr2_urdf().read_text(encoding="utf-8")
        self.chain = load_urdf(self.urdf_text).chain(config.base_link, config.tip_link)
        self.tracer = config.tracer(self.chain)
        self.curve = self.tracer.curve
        self.offsets = config.offsets(self.chain)
        self.record = config.record.strip()
        self.record_topics = [t.strip() for t in config.record_topics]

    def _refuse_changes(self, params: list[Parameter]) -> SetParametersResult:
        declared = {spec.name for spec in TracerConfig.specs() if spec.read_only}
        names = [x.name for x in params if x.name in declared]
        if names:
            return SetParametersResult(
                successful=False, reason=f"tracer parameters are read at start-up "
                f"({', '.join(names)}): restart the node to change them")
        return SetParametersResult(successful=True)

    def _start_recorder(self) -> None:
        from singularity_monitor.data.bag import BagError, BagWriter
        from singularity_monitor.ros.recorder import Recorder

        try:
            writer = BagWriter(self.record, fsync=self.config.record_fsync)
        except (BagError, OSError) as exc:
            self.destroy_node()
            raise ValueError(f"parameter record: {exc}") from None
        self.recorder = Recorder(self, writer, self.record_topics, types={
            JOINT_STATES_TOPIC: "sensor_msgs/msg/JointState",
            TARGET_TOPIC: "geometry_msgs/msg/PointStamped",
            ROBOT_DESCRIPTION_TOPIC: "std_msgs/msg/String"})

    @property
    def target_topic(self) -> str:
        return self.resolve_topic_name(TARGET_TOPIC)

    # -- stepping ----------------------------------------------------------------------------
    def _own_recorded(self) -> list[tuple[str, str]]:
        """(topic, counter key) of this node's streamed topics that record_topics includes."""
        recorded = {self.resolve_topic_name(t) for t in self.record_topics}
        return [(t, k) for t, k in ((JOINT_STATES_TOPIC, "joint_states"), (TARGET_TOPIC, "target"),
                                    (ROBOT_DESCRIPTION_TOPIC, "robot_description"))
                if self.resolve_topic_name(t) in recorded]

    def _recorder_ready(self) -> bool:
        pubs = {"joint_states": self._pub_js, "target": self._pub_target}
        return all(pubs[k].get_subscription_count() >= 1 for _, k in self._own_recorded()
                   if k in pubs)

    def _on_timer(self) -> None:
        if self.done:
            return
        if self.recorder is not None and self.tracer.steps == 0 and not self._recorder_ready():
            if time.monotonic() - self._wait_since < 5.0:
                return  # the first messages must reach the bag: wait for the match
        self.step()

    def step(self) -> StepResult | None:
        """One simulated step of 1/rate s, published; None once ``duration`` is reached."""
        if self.done:
            return None
        if self._t0_ns is None:
            self._t0_ns = self.get_clock().now().nanoseconds
        r = self.tracer.step()
        if not r.solved:
            self.get_logger().warning(f"QP not solved at t = {r.t:.3f} s ({r.status})",
                                      throttle_duration_sec=5.0)
        stamp_ns = self._t0_ns + int(round(self.tracer.t * 1e9))
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        js = self._js
        js.set_stamp(int(sec), int(nsec))
        js.position[:] = r.theta + self.offsets
        js.velocity[:] = r.qdot
        self._pub_js.publish(js.data())
        tg = self._target
        tg.header.stamp.sec, tg.header.stamp.nanosec = int(sec), int(nsec)
        target = self.curve.position(self.tracer.t)  # the target at the published state's time
        tg.point.x, tg.point.y, tg.point.z = (float(v) for v in target)
        self._pub_target.publish(tg)
        self.published["joint_states"] += 1
        self.published["target"] += 1
        self.last = r
        self.errors.append(r.error)
        if self.max_steps and self.tracer.steps >= self.max_steps:
            self.done = True
            if self._timer is not None:
                self._timer.cancel()
            self.get_logger().info(f"duration reached: {self.tracer.steps} steps, "
                                   f"{self.tracer.unsolved} unsolved QPs")
        return r

    def set_duration(self, seconds: float) -> None:
        """Change how long the run lasts (simulated s; 0 = forever), e.g. to a fraction of
        :attr:`curve` period once it is known."""
        self.duration = TracerConfig.spec("duration").check(seconds)
        self.max_steps = int(round(self.duration * self.rate))
        self.done = bool(self.max_steps) and self.tracer.steps >= self.max_steps

    def recorder_status(self) -> dict | None:
        """The recorder's :attr:`~singularity_monitor.ros.recorder.Recorder.status`, or None
        when not recording."""
        return None if self.recorder is None else self.recorder.status

    def _check_recorder(self) -> None:
        st = self.recorder_status()
        if st is not None and st["state"] == "failed":
            self.publish_recorder_status()

    def publish_recorder_status(self) -> None:
        """One ``tracer: recorder`` status on /diagnostics (module doc)."""
        st = self.recorder_status()
        if st is None:
            return
        if self._pub_diag is None:
            self._pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        status = DiagnosticStatus(
            name=f"{self.get_name()}: recorder", hardware_id=st["path"],
            level=DiagnosticStatus.ERROR if st["state"] == "failed" else DiagnosticStatus.OK,
            message=st["error"] or st["state"],
            values=[KeyValue(key=k, value=str(st[k])) for k in ("state", "recorded",
                                                                  "dropped")])
        arr = DiagnosticArray(status=[status])
        arr.header.stamp = self.get_clock().now().to_msg()
        self._pub_diag.publish(arr)

    def stop_publishing(self) -> None:
        """No further step (a stop request); what was published can still be recorded."""
        self.done = True
        if self._timer is not None:
            self._timer.cancel()

    def recorded_all(self) -> bool:
        """Every message published so far is in the bag (True when not recording, and when
        the recording stopped on a failure: nothing more will reach the bag)."""
        if self.recorder is None or self.recorder.error:
            return True
        counts = self.recorder.counts
        return all(counts.get(self.resolve_topic_name(t), 0) >= self.published[k]
                   for t, k in self._own_recorded())

    def close(self) -> None:
        """Finalise the bag (idempotent); the node itself stays up."""
        if self._timer is not None:
            self._timer.cancel()
        if self.recorder is not None:
            self.recorder.close()
            if self._diag_timer is not None:
                self._diag_timer.cancel()
            if self.recorder.error:
                self.get_logger().error(f"the bag {self.record} is incomplete: "
                                        f"{self.recorder.error}")


__all__ = ["DEFAULT_NODE_NAME", "JOINT_STATES_TOPIC", "ROBOT_DESCRIPTION_TOPIC", "TARGET_TOPIC",
           "TracerNode"]
