"""One monitored chain of the node: its state and its per-tick and ``config`` publishers.

The one-chain node has one :class:`ChainOutputs` named ``""`` publishing on ``~/lambda_min``,
``~/joint_margins``, ``~/geometry_margins``, ``~/scalars`` and ``~/config`` (unchanged); a
node with ``chains: [left, right]`` has one per chain, publishing on ``~/<chain>/...``
(docs/monitor.md, "Several chains"). The messages are pre-serialised
(:class:`~singularity_monitor.ros.fast_io.CdrJointStateOut`), their names fixed per model.
"""
from __future__ import annotations

from rclpy.serialization import deserialize_message
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64, String

from singularity_monitor.data import joint_state_cdr
from singularity_monitor.live.monitor_state import MonitorState
from singularity_monitor.ros import qos
from singularity_monitor.ros.fast_io import CdrFloat64Out, CdrJointStateOut
from singularity_monitor.ros.topics import (
    CONFIG_TOPIC,
    GEOMETRY_MARGINS_TOPIC,
    JOINT_MARGINS_TOPIC,
    LAMBDA_MIN_TOPIC,
    SCALARS_TOPIC,
)

__all__ = ["ChainOutputs", "chain_topic"]


def chain_topic(chain: str, topic: str) -> str:
    """``~/name`` of the one-chain node, ``~/<chain>/name`` for a chain of several."""
    return f"~/{chain}/{topic[2:]}" if chain else topic


class ChainOutputs:
    """A chain's :class:`MonitorState` and publishers (created on ``node``)."""

    def __init__(self, node, name: str, state: MonitorState):
        self.name, self.state = name, state
        pub = node.create_publisher
        self.pub_lambda = pub(Float64, chain_topic(name, LAMBDA_MIN_TOPIC), qos.TICK_QOS)
        self.pub_joint = pub(JointState, chain_topic(name, JOINT_MARGINS_TOPIC), qos.TICK_QOS)
        self.pub_geometry = pub(JointState, chain_topic(name, GEOMETRY_MARGINS_TOPIC),
                                qos.TICK_QOS)
        self.pub_scalars = pub(JointState, chain_topic(name, SCALARS_TOPIC), qos.TICK_QOS)
        self.pub_config = pub(String, chain_topic(name, CONFIG_TOPIC), qos.ROBOT_DESCRIPTION_QOS)
        self.config_sent: str | None = None
        self._lambda_out = CdrFloat64Out()
        self.prepare()

    @property
    def label(self) -> str:
        """What a log line or a refusal about this chain starts with ("" for one chain)."""
        return f"chain {self.name!r}: " if self.name else ""

    def prepare(self) -> None:
        """Pre-serialised per-tick messages for the current model (names fixed per model)."""
        model = self.model = self.state.model
        # the element fields carried by each JointState array (schema: topic_slot)
        self._slots = [(f.name, f.topic_slot) for f in (model.element_fields if model else ())
                       if f.topic_slot in ("position", "velocity", "effort")]
        effort = any(slot == "effort" for _, slot in self._slots)
        self._joint_out = CdrJointStateOut(model.joint_names if model is not None else (),
                                           effort)
        self._geom_out = CdrJointStateOut(model.virtual_keys if model is not None else (),
                                          effort)
        self._scalar_names = [f.name for f in (model.tick_fields if model else ())]
        self._scalars_out = CdrJointStateOut(self._scalar_names)
        self._scalar = next((f.name for f in (model.tick_fields if model else ())
                             if f.topic_slot == "data"), "lambda_min")

    def serialise(self, raw: bytes, m) -> tuple[bytes, bytes, bytes, bytes]:
        """The four per-tick messages of one tick, stamped with its joint_states stamp."""
        if self.state.model is not self.model:
            self.prepare()
        self._lambda_out.set(m[self._scalar])
        sec, nanosec = (joint_state_cdr.read_stamp(raw) if raw[:2] == b"\x00\x01"
                        else _rclpy_stamp(raw))
        jm, gm, sm = self._joint_out, self._geom_out, self._scalars_out
        jm.set_stamp(sec, nanosec)
        gm.set_stamp(sec, nanosec)
        sm.set_stamp(sec, nanosec)
        for name, slot in self._slots:
            getattr(jm, slot)[:] = m.joints(name)
            getattr(gm, slot)[:] = m.virtual(name)
        for k, name in enumerate(self._scalar_names):
            sm.position[k] = m[name]
        return self._lambda_out.data(), jm.data(), gm.data(), sm.data()

    def publish(self, out: list[tuple[bytes, bytes, bytes, bytes]]) -> None:
        """Per-tick messages in the documented order: lambda_min, joint, geometry, scalars."""
        for lam, joint, geom, scalars in out:
            self.pub_lambda.publish(lam)
            self.pub_joint.publish(joint)
            self.pub_geometry.publish(geom)
            self.pub_scalars.publish(scalars)

    def publish_config(self, lock) -> bool:
        """The model's configuration on the latched ``config`` topic, when it changed."""
        with lock:
            doc = self.state.config_document()
        if doc is None or doc == self.config_sent:
            return False
        self.pub_config.publish(String(data=doc))
        self.config_sent = doc
        return True


def _rclpy_stamp(raw: bytes) -> tuple[int, int]:
    msg = deserialize_message(raw, JointState)
    return msg.header.stamp.sec, msg.header.stamp.nanosec
