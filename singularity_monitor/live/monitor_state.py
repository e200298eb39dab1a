"""The live monitor's state, without ROS: configuration, model, joint-state merging, window.

The rclpy node (:mod:`singularity_monitor.ros.monitor`) only moves messages; everything it
decides comes from :class:`MonitorState`:

* :meth:`MonitorState.set_robot_description` / :meth:`MonitorState.set_config` build a
  :class:`~singularity_monitor.core.margins.MarginModel` once per URDF or parameter change. A URDF
  or
  chain that cannot be used is recorded as the model error and the last valid model is kept.
* :meth:`MonitorState.on_joint_state` merges a joint_states message by name into the last known
  configuration (any order, extra joints ignored, partial messages merged as
  robot_state_publisher does) with :class:`~singularity_monitor.data.joint_states.JointStateMerger`
  (the implementation the offline replay uses), rejects bad messages with a reason, and when
  the configuration is complete evaluates the margins core (lambda_min, Theorem 1 eq. 9,
  Theorem 2 eq. 14): one tick.
* :meth:`MonitorState.take_statuses` produces the diagnostic statuses of the window since the
  previous call (:mod:`singularity_monitor.live.diagnostics`) and starts a new window.

Joint-state rules: a message is rejected as a whole (nothing merged) when its name and position
lengths differ, it is empty, a name appears twice, or a chain joint's position is NaN/inf
(non-finite values of joints outside the chain are ignored like the joints themselves). A
message that carries at least one chain joint and leaves every chain joint known is a tick;
a message with no chain joint changes nothing and is no tick.
"""
from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from singularity_monitor.core import schema
from singularity_monitor.core.margins import MarginModel, Margins, NoteCode
from singularity_monitor.core.schema import FIELDS
from singularity_monitor.core.urdf import Robot, parse_urdf
from singularity_monitor.data import joint_state_cdr, joint_state_merge, run_config
from singularity_monitor.errors import ConfigError, SingularityMonitorError, one_line
from singularity_monitor.live import diagnostics
from singularity_monitor.live.chains import status_task
from singularity_monitor.live.input_health import InputHealth
from singularity_monitor.live.monitor_config import DEFAULT_NODE_NAME, MonitorConfig
from singularity_monitor.live.slow_margins import SlowMargins
from singularity_monitor.live.text import clean
from singularity_monitor.live.tick_window import TickWindow

#: the field whose window minimum is compared with the stated uncertainty
PRIMARY = next(f.name for f in FIELDS if f.summary)

#: distinct joint_states name lists remembered (the cache restarts beyond that)
NAME_LISTS_MAX = 64

# what a JointState message's positions arrive as: rclpy's array.array or a decoded float64 array
Positions = Sequence[float] | np.ndarray

#: what the margins kernel may raise when it cannot give a number at a configuration
_KERNEL_ERRORS = (SingularityMonitorError, ArithmeticError, ValueError, np.linalg.LinAlgError,
                  SystemError)


@dataclass(frozen=True)
class TickBatch:
    """:meth:`MonitorState.on_raw_batch`'s result: ``ticks`` to publish as (message index,
    margins), every one (``tick_topics: every``) or the newest; ``skipped`` late states not
    evaluated; ``rejected`` the reason the last refused message was refused, or None."""

    ticks: list[tuple[int, Margins]]
    skipped: int
    rejected: str | None


def build_model(robot: Robot, config: MonitorConfig) -> MarginModel:
    """The margins model for ``robot`` and ``config``; ValueError (UrdfError, ConfigError)
    with a reason."""
    settings = config.settings()
    if not config.base_link or not config.tip_link:
        raise ConfigError("the base_link and tip_link parameters must name links of the URDF")
    return MarginModel(robot.chain(config.base_link, config.tip_link), settings)


@dataclass(frozen=True)
class PreparedUrdf:
    """A URDF parsed and its model built (:meth:`MonitorState.prepare_urdf`), not yet in use:
    ``robot`` None when the URDF did not parse, ``model`` None when its chain is unusable
    (``error`` says why)."""

    config: MonitorConfig
    robot: Robot | None
    model: MarginModel | None
    error: str | None


class MonitorState:
    """The monitor without ROS. ``now`` arguments are seconds of a monotonic clock."""

    def __init__(self, config: MonitorConfig | None = None, node_name: str = DEFAULT_NODE_NAME,
                 now: float = 0.0, chain: str = ""):
        self.node_name = node_name
        #: the chain's name in a several-chain monitor (its statuses' prefix), "" for one chain
        self.chain = chain
        self.config = config or MonitorConfig()
        self.model: MarginModel | None = None
        self.robot: Robot | None = None  # the latest URDF that parsed (maybe without a chain)
        self.robot_name = ""  # hardware_id: the robot of the model in use
        self.model_error: str | None = None
        self.latest: Margins | None = None
        self.rejected: str | None = None  # reason the latest message was rejected, or None
        #: how late (s, local clock) the message of the latest batched tick was evaluated
        self.latest_lag: float | None = None
        self._started = now
        self._last_tick: float | None = None
        self.health = InputHealth()
        self._name_cache = joint_state_cdr.NameCache()
        self._merger: joint_state_merge.JointStateMerger | None = None
        self._known_by_name: dict[str, float] = {}
        #: exact margins and the box witness of the latest tick, on a thread of their own
        self.slow = SlowMargins(self.config.exact_rate)
        #: when the window began, by the slow thread's clock (its results are compared to it)
        self._window_began = time.monotonic()
        self._install(None)

    # -- model -------------------------------------------------------------------------------
    def candidate(self, config: MonitorConfig, urdf_text: str | None = None) -> MarginModel | None:
        """Validate a change without applying it: the model it would give (None when there is
        no URDF yet). ValueError with the reason when it cannot be used."""
        robot = parse_urdf(urdf_text) if urdf_text else self.robot
        if robot is None:
            config.settings()
            return None
        return build_model(robot, config)

    def set_config(self, config: MonitorConfig, model: MarginModel | None = None) -> str | None:
        """Apply new parameters (rebuilding the model unless ``model`` is given, e.g. from
        :meth:`candidate`). Returns the error, if any; the last valid model is kept then."""
        self._set_config(config)
        if self.robot is None:
            return None
        try:
            model = model if model is not None else build_model(self.robot, config)
        except ValueError as exc:
            self.model_error = f"chain unusable with the current parameters: {exc}"
            return self.model_error
        self._use(model, self.robot)
        return None

    def set_robot_description(self, text: str) -> str | None:
        """A new URDF (parameter or topic). Returns the error, if any; on error the last valid
        model keeps serving and the error shows in the ``inputs`` status until a good URDF."""
        return self.use_urdf(self.prepare_urdf(text))

    def prepare_urdf(self, text: str, config: MonitorConfig | None = None) -> PreparedUrdf:
        """Parse ``text`` and build its model for ``config`` (default: the current one)
        without changing anything: the slow part of a URDF change (0.6 s for a 7 MB URDF),
        which the node runs outside its tick lock; :meth:`use_urdf` applies it."""
        config = config if config is not None else self.config
        try:
            robot = parse_urdf(text)
        except ValueError as exc:
            return PreparedUrdf(config, None, None, f"robot_description rejected: {exc}")
        try:
            return PreparedUrdf(config, robot, build_model(robot, config), None)
        except (ValueError, MemoryError) as exc:  # MemoryError: never out of the callback
            return PreparedUrdf(config, robot, None, f"robot {robot.name!r}: {one_line(exc)}")

    def use_urdf(self, prepared: PreparedUrdf) -> str | None:
        """Apply a :meth:`prepare_urdf` result (cheap, unless the parameters changed since:
        the model is then rebuilt for them). Returns the error, like
        :meth:`set_robot_description`."""
        if prepared.robot is None:
            self.model_error = self._keeping(prepared.error or "robot_description rejected")
            return self.model_error
        robot = self.robot = prepared.robot
        model, error = prepared.model, prepared.error
        if prepared.config is not self.config and prepared.config != self.config:
            try:
                model, error = build_model(robot, self.config), None
            except ValueError as exc:
                model, error = None, f"robot {robot.name!r}: {exc}"
        if model is None:
            self.model_error = self._keeping(error or f"robot {robot.name!r}: no model")
            return self.model_error
        self._use(model, robot)
        return None

    def _keeping(self, reason: str) -> str:
        if self.model is not None:
            return f"{reason} (still serving the last valid model of '{self.robot_name}')"
        return reason

    def _use(self, model: MarginModel, robot: Robot) -> None:
        # the URDF is outside input: its name reaches every status's hardware_id and the logs
        self.robot_name = clean(robot.name, diagnostics.HARDWARE_ID_MAX)
        self.model_error = None
        self._install(model)

    def _install(self, model: MarginModel | None) -> None:
        # keep known positions by name across a model change (same joint, same position)
        if self._merger is not None:
            self._known_by_name.update(self._merger.known_by_name())
        self.model = model
        names = list(model.chain.names) if model is not None else []
        self._merger = None
        if model is not None:
            self._merger = joint_state_merge.JointStateMerger(names, max_lists=NAME_LISTS_MAX)
            self._merger.seed(self._known_by_name)
        self.window = TickWindow(len(model.elements) if model is not None else 0, PRIMARY,
                              model is not None and model.certifier is not None)
        self._window_began = time.monotonic()
        self.health.track_joints(len(names))
        self._name_cache = joint_state_cdr.NameCache(names)
        self.latest = None
        self._update_uncertainty()

    def _update_uncertainty(self) -> None:
        """The stated uncertainty of every element in its unit (the model's box weights)."""
        model = self.model
        if model is None or model.certifier is None:
            self.uncertainty = np.zeros(len(model.elements) if model is not None else 0)
        else:
            self.uncertainty = np.array(model.certifier.weights, dtype=float)

    def apply_config(self, config: MonitorConfig) -> None:
        """Apply parameters that need no model rebuild (periods, the exact margins' rate)."""
        self._set_config(config)

    def _set_config(self, config: MonitorConfig) -> None:
        if config.exact_rate != self.config.exact_rate:
            self.slow.stop()
            self.slow = SlowMargins(config.exact_rate)
        self.config = config

    def close(self) -> None:
        """Stop the slow thread (the node calls it when it is destroyed)."""
        self.slow.stop()

    # -- joint states ------------------------------------------------------------------------
    def on_raw_joint_state(self, raw: bytes, now: float, *, lag_s: float | None = None,
                           seq: int | None = None,
                           fallback: Callable[[bytes], tuple] | None = None) -> Margins | None:
        """One serialised joint_states message (CDR bytes): decoded here, then
        :meth:`on_joint_state`. Bytes this decoder cannot read (e.g. big-endian CDR) go to
        ``fallback(raw) -> (names, positions)`` if given (the node passes rclpy's
        deserializer); what neither can read is counted as undecodable, with the reason.

        Every message counts before it is decoded: its sequence number and lag (a message
        of another publisher's joints, refused or undecodable is no gap in the sequence) and
        ``self.rejected`` is reset (no reason of an earlier message is left there)."""
        self._arrived(lag_s, seq)
        decoded = self._decode(raw, fallback)
        return None if decoded is None else self._merge(*decoded, now)

    def on_raw_batch(self, messages: Sequence[tuple[bytes, float | None, int | None]],
                     now: float, *, fallback: Callable[[bytes], tuple] | None = None
                     ) -> TickBatch:
        """The serialised joint_states messages of one wake-up, oldest first, as
        ``(raw, lag_s, seq)``: each one is counted, decoded and merged in order exactly as
        :meth:`on_raw_joint_state` does, and the complete states are then evaluated together
        by :meth:`MarginModel.evaluate_batch` (lambda_min eq. 5, Theorem 1 eq. 9, Theorem 2
        eq. 14; the batch kernel runs the per-tick kernel on every row, so the numbers are
        bit-identical to one :meth:`MarginModel.evaluate` each). The ticks then enter the
        window, the extremes and the input health as one tick each, in one vectorised pass.

        The newest pose first: a complete state received more than ``config.tick_period +
        config.skip_backlog`` s before this call that is not the newest of the batch is merged
        (later partial messages build on it) and only its lambda_min is computed (for the
        window's minimum and singular count), counted in ``health.skipped``."""
        states: list[np.ndarray] = []
        lags: list[float | None] = []
        index: list[int] = []
        rejected = None
        for k, (raw, lag_s, seq) in enumerate(messages):
            self._arrived(lag_s, seq)
            decoded = self._decode(raw, fallback)
            if decoded is not None and self._merge_only(*decoded):
                states.append(self._merger.state.copy())  # type: ignore[union-attr]
                lags.append(lag_s)
                index.append(k)
            elif self.rejected is not None:
                rejected = self.rejected
        # the wait a tick period makes by design is no backlog
        limit = self.config.skip_backlog + self.config.tick_period
        keep = [j for j, lag_s in enumerate(lags)
                if j == len(lags) - 1 or lag_s is None or lag_s <= limit]
        self.health.skipped += len(lags) - len(keep)
        if len(keep) < len(lags):
            kept = set(keep)
            self._skipped([states[j] for j in range(len(lags)) if j not in kept])
        ticks, last = self._tick_all([states[j] for j in keep], [index[j] for j in keep], now)
        last = None if last is None else keep[last]
        model = self.model
        if last is not None and model is not None:
            if model.certifier is not None:  # the slow thread works on the newest tick only
                self.slow.submit(model, states[last], int(ticks[-1][1]["box_outcome"]))
            self.latest_lag = lags[last]
        self.rejected = rejected
        return TickBatch(ticks, len(lags) - len(keep), rejected)

    def _skipped(self, states: list[np.ndarray]) -> None:
        """Late states left out of the full evaluation: λmin alone (eq. 5, a fraction of a
        tick's cost) enters the window's minimum and singular count (no dip into D is lost)."""
        w, model = self.window, self.model
        w.skipped += len(states)
        if model is None:
            return
        lambda_0 = float(model.settings.lambda_0)
        for q in states:
            try:
                lam = model.lambda_min(q)
            except _KERNEL_ERRORS as exc:
                self.health.kernel_failed(f"lambda_min not computed: {one_line(exc)}")
                continue
            if lam < w.lambda_min:
                w.lambda_min = lam
            if lam < lambda_0:
                w.singular_ticks += 1

    def _tick_all(self, states: list[np.ndarray], index: list[int], now: float
                  ) -> tuple[list[tuple[int, Margins]], int | None]:
        """Evaluate the states and enter every tick (latest value, window, input health) in
        order; (the ticks to publish as (index, margins), the newest tick's position or None).
        Several states: one batch call, one vectorised window update (issue 20); else, or when
        the batch fails, one call per state (one bad configuration costs no other its tick)."""
        model = self.model
        if len(states) > 1 and model is not None:
            try:
                bm = model.evaluate_batch(np.array(states))
            except _KERNEL_ERRORS:
                pass
            else:
                self.window.add_batch(bm.values, float(model.settings.lambda_0))
                self.health.tick_batch(np.array(states))
                self._last_tick = now
                end = len(states) - 1
                rows = range(len(states)) if self.config.tick_topics == "every" else (end,)
                ticks = [(index[i], bm.row(i)) for i in rows]
                self.latest = ticks[-1][1]
                return ticks, end
        ticks = []
        last: int | None = None
        for j, m in enumerate(self._evaluate_all(states)):
            if m is not None:
                self._ticked(m, states[j], now)
                ticks.append((index[j], m))
                last = j
        if self.config.tick_topics != "every":
            ticks = ticks[-1:]
        return ticks, last

    def _evaluate_all(self, states: list[np.ndarray]) -> list[Margins | None]:
        """The margins of every state, one call each (None, counted: no number from the kernel)."""
        model = self.model
        if not states or model is None:
            return []
        out: list[Margins | None] = []
        for q in states:
            try:
                out.append(model.evaluate(q))
            except _KERNEL_ERRORS as exc:  # the kernel could not give a number: say so, loudly
                self.health.kernel_failed(f"margins not computed: {one_line(exc)}")
                out.append(None)
        return out

    def _ticked(self, m: Margins, q: np.ndarray, now: float) -> None:
        """One evaluated tick into the latest value, the window and the input health."""
        self.latest = m
        self.window.add(m)
        self.health.tick(q)
        self._last_tick = now

    def _decode(self, raw: bytes, fallback: Callable[[bytes], tuple] | None
                ) -> tuple[Sequence[str], Positions] | None:
        """(names, positions) of one message, or None (counted: another publisher's joints,
        refused, undecodable)."""
        try:
            _stamp, names, positions = joint_state_cdr.decode_joint_state(raw, self._name_cache)
        except joint_state_cdr.NoWantedName:  # another publisher's joints: skipped unparsed
            self.health.no_chain_joint += 1
            return None
        except joint_state_cdr.TooManyNames as exc:  # refused in O(1), before a name is read
            self._reject(str(exc))
            return None
        except joint_state_cdr.DECODE_ERRORS as exc:
            try:
                if fallback is None or len(raw) < 4 or raw[1] == 1:
                    raise exc
                names, positions = fallback(raw)
            except Exception as why:  # noqa: BLE001 - whatever the bytes are: counted, not raised
                self.health.undecodable += 1
                self._reject(f"undecodable joint_states ({len(raw)} bytes): "
                             f"{one_line(why)}")
                return None
        if len(self._name_cache) > NAME_LISTS_MAX:  # bounded whatever the publishers send
            self._name_cache = joint_state_cdr.NameCache(self._name_cache.wanted_names)
        return names, positions

    def on_joint_state(self, names: Sequence[str], positions: Positions, now: float, *,
                       lag_s: float | None = None, seq: int | None = None) -> Margins | None:
        """Merge one joint_states message; the tick's margins, or None (no tick).

        ``positions``: rclpy's ``array.array('d')``, a float64 numpy array (the raw-CDR
        decoder) or any sequence. When the message is rejected, ``self.rejected`` holds the
        reason (else None). The merge is :meth:`JointStateMerger.merge_one` (the replay's).
        ``lag_s``: how long after its receipt the message is processed; ``seq``: the
        publisher's sequence number (gaps are lost messages).
        """
        self._arrived(lag_s, seq)
        return self._merge(names, positions, now)

    def _arrived(self, lag_s: float | None, seq: int | None) -> None:
        """One message, whatever becomes of it: counted, its sequence number and lag."""
        health = self.health
        health.messages += 1
        health.sequence(seq)
        if lag_s is not None:
            health.lag(lag_s)
        self.rejected = None

    def _merge_only(self, names: Sequence[str], positions: Positions) -> bool:
        """Merge one message; True when it makes a tick (the merger's state is complete)."""
        merger = self._merger
        if merger is None:
            return False
        if len(names) > joint_state_cdr.MAX_NAMES:
            self._reject(f"{len(names)} joint names, over the limit of "
                         f"{joint_state_cdr.MAX_NAMES}")
            return False
        status, reason = merger.merge_one(names, positions)
        if status != joint_state_merge.TICK:
            if reason is not None:
                self._reject(reason)
            return False
        return True

    def _merge(self, names: Sequence[str], positions: Positions,
               now: float) -> Margins | None:
        if not self._merge_only(names, positions):
            return None
        merger, model = self._merger, self.model
        m = self._evaluate_all([merger.state])[0]  # type: ignore[union-attr]
        if m is None:
            return None
        self._ticked(m, merger.state, now)  # type: ignore[union-attr]
        if model.certifier is not None:  # type: ignore[union-attr]
            self.slow.submit(model, merger.state, int(m["box_outcome"]))  # type: ignore
        self.latest_lag = None
        return m

    def _reject(self, reason: str) -> None:
        self.rejected = clean(reason)
        self.health.reject(reason)

    def config_document(self) -> str | None:
        """The configuration the margins are computed with (:mod:`~singularity_monitor.data.
        run_config`), for the latched ``~/config`` topic; None before a model exists."""
        if self.model is None:
            return None
        c = self.model.chain
        u = self.model.settings.uncertainty  # as used: one per joint when given so
        values = dict(self.config.values(), base_link=c.base_link, tip_link=c.tip_link,
                      locations=list(self.model.locations), joint_uncertainty=u.joint)
        values.pop("chains", None)  # a chain's own configuration: one chain
        return run_config.document(c.robot_name, values, [f.name for f in self.model.fields])

    @property
    def missing_joints(self) -> list[str]:
        """Chain joints no joint_states message has given yet."""
        m = self._merger
        return [] if m is None else [n for n, k in zip(m.joint_names, m.known) if not k]

    @property
    def positions(self) -> np.ndarray:
        """The merged configuration, chain order (a copy)."""
        return self._merger.state.copy() if self._merger is not None else np.zeros(0)

    def is_stale(self, now: float) -> bool:
        ref = self._last_tick if self._last_tick is not None else self._started
        return now - ref > self.config.stale_timeout

    # -- diagnostics -------------------------------------------------------------------------
    def take_statuses(self, now: float) -> list[diagnostics.Status]:
        """The five statuses of the window since the previous call; starts a new window.
        A chain's are named ``<node>: <chain> <task>`` (:func:`~singularity_monitor.live.
        chains.status_task`)."""
        statuses = self._take_statuses(now)
        if not self.chain:
            return statuses
        head = diagnostics.status_name(self.node_name, "")
        return [dataclasses.replace(s, name=diagnostics.status_name(
            self.node_name, status_task(self.chain, s.name[len(head):]))) for s in statuses]

    def _take_statuses(self, now: float) -> list[diagnostics.Status]:
        hw, node, w, m, model = self.robot_name, self.node_name, self.window, self.latest, \
            self.model
        statuses = []
        if model is not None:
            lam = m.lambda_min if m is not None else None
            statuses.append(diagnostics.lambda_min_status(node, hw, lam, self.config.lambda_0,
                                                          w.lambda_min, w.ticks, w.singular_ticks,
                                                          tick_values=_tick_values(model, m),
                                                          late_s=self.latest_lag, skipped=w.skipped,
                                                          late_warning=self.config.input_lag_warning))
            slow = self.slow.result()
            if slow is not None and slow.model is not model:
                slow = None  # computed for a model that has been replaced
            fields = list(model.element_fields)
            latest = None if m is None else {f.name: m[f.name] for f in fields}
            if slow is not None and slow.exact is not None and latest is not None:
                fields.append(schema.field("exact"))  # the slow thread's latest exact margins
                latest["exact"] = slow.exact
            nj = model.n_joints
            certified = w.certified_min if w.certified else None
            for task, part in ((diagnostics.JOINT_MARGINS, slice(0, nj)),
                               (diagnostics.GEOMETRY_MARGINS, slice(nj, None))):
                statuses.append(diagnostics.margins_status(
                    node, task, hw, model.elements[part], fields,
                    None if latest is None else {k: v[part] for k, v in latest.items()},
                    w.minimum[part], w.minimum_outside[part], self.uncertainty[part], w.ticks,
                    certified_min=None if certified is None else certified[part]))
            if w.certified:
                statuses.append(diagnostics.box_status(
                    node, hw, model, latest=None if m is None else float(m["certified_scale"]),
                    window_min=w.scale_min, worst=w.outcome_worst, ticks=w.ticks, slow=slow,
                    now=now, window_began=self._window_began))
        else:
            # The documented lambda_min keys are always there, so dashboards need no special case.
            keys = (("lambda_min", ""), ("lambda_0", diagnostics.fmt(self.config.lambda_0)),
                    ("window_min", ""), ("ticks", "0"))
            for task in (diagnostics.LAMBDA_MIN, diagnostics.JOINT_MARGINS,
                         diagnostics.GEOMETRY_MARGINS, diagnostics.UNCERTAINTY_BOX):
                statuses.append(diagnostics.Status(
                    diagnostics.STALE, diagnostics.status_name(node, task),
                    "no valid model yet (see inputs)", hw,
                    keys if task == diagnostics.LAMBDA_MIN else ()))
        stale = self.is_stale(now)
        stale_for = None if self._last_tick is None else now - self._last_tick
        notes = "; ".join(model.notes) if model is not None else ""
        health = self.health
        model_desc = ""
        if model is not None:
            c = model.chain
            model_desc = f"{self.robot_name}: {c.base_link} -> {c.tip_link} ({c.n} joints)"
        model_error = self.model_error
        if model is None and model_error is None:
            model_error = "no robot_description received yet"
        if model_error is None and model is not None and model.always_singular:
            model_error = f"unusable chain: {model.note(NoteCode.RANK_DEFICIENT)}"
        if health.kernel_errors:
            model_error = (f"{health.kernel_errors} tick(s) without margins: "
                           f"{health.kernel_error}") if model_error is None else model_error
        outside = [] if model is None else health.outside_limits(
            model.chain.names, model.chain.lower, model.chain.upper, self.config.limit_tolerance)
        status = diagnostics.inputs_status(
            node, hw, model_error=model_error, model=model_desc, stale=stale,
            stale_for=stale_for, stale_timeout=self.config.stale_timeout, health=health,
            missing=self.missing_joints if health.messages else [], outside_limits=outside,
            lag_warning=self.config.input_lag_warning)
        if notes:
            status = diagnostics.Status(status.level, status.name, status.message,
                                        status.hardware_id, status.values + (("notes", notes),))
        statuses.append(status)
        w.reset()
        self._window_began = time.monotonic()
        health.reset()
        return statuses


def _tick_values(model: MarginModel, m: Margins | None) -> tuple[tuple[str, str], ...]:
    """The latest tick's tick fields that have a status key, other than lambda_min itself."""
    if m is None:
        return ()
    return tuple((f.status_key, diagnostics.fmt(m[f.name])) for f in model.tick_fields
                 if f.status_key is not None and f.name != "lambda_min")


__all__ = ["DEFAULT_NODE_NAME", "MonitorConfig", "MonitorState", "PreparedUrdf", "build_model",
           "warm_up"]


def warm_up() -> None:
    """Compile (or load from numba's cache) every kernel a joint_states message goes through:
    the decoder's checks, the merge, the window's range, the margins and certified tick
    kernels, and the slow thread's exact margins and witness search."""
    from singularity_monitor.core.kernels.warm_up import warm_up as warm_up_certified
    from singularity_monitor.core.kinematics import warm_up as warm_up_kinematics

    joint_state_merge.warm_up()
    warm_up_kinematics()
    warm_up_certified()
    cache = joint_state_cdr.NameCache()
    raw = bytes.fromhex("0001000000000000000000000100000000000000010000000200000061000000"
                        "01000000000000000000000000000000000000000000000000")
    try:
        joint_state_cdr.decode_joint_state(raw, cache)
    except joint_state_cdr.DECODE_ERRORS:
        pass
    health = InputHealth()
    health.track_joints(1)
    health.tick(np.zeros(1))
