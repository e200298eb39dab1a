"""The monitor's diagnostic statuses as plain data (no rclpy): what goes into /diagnostics.

The node converts each :class:`Status` to a ``diagnostic_msgs/DiagnosticStatus`` and publishes
them in one ``DiagnosticArray``, following diagnostic_updater's conventions: status name
``"<node name>: <task>"``, ``hardware_id`` = the URDF's robot name, key/value pairs of strings.
The caller passes the robot name already cleaned (:func:`~singularity_monitor.live.text.clean`,
at most :data:`HARDWARE_ID_MAX` characters): the monitor state does it once per model.

Every number is written with :func:`fmt` (``repr`` of a Python float), so ``float(value)`` gives
back exactly the float the margins core computed; an unbounded margin is ``"inf"``.

Levels (same values as the ``DiagnosticStatus`` constants):

* ``lambda_min``: ERROR when any tick of the window was inside the singular region
  D = {0 <= lambda_min < lambda_0} (eq. 5), OK otherwise, STALE when the window has no tick.
* ``joint margins`` (Theorem 1, eq. 9) / ``geometry margins`` (Theorem 2, eq. 14): WARN when
  a margin of the window fell below the user's stated uncertainty (the bound is not met: the
  real robot may be singular), OK otherwise, STALE when the window has no tick.
* ``inputs``: ERROR for an unusable URDF/chain (the message says why), STALE when no complete
  joint_states arrived within stale_timeout, WARN for rejected or incomplete joint_states.
"""
from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from singularity_monitor.core.certified import OUTCOMES, UNSAFE_FACTOR
from singularity_monitor.core.elements import Element
from singularity_monitor.core.extremes import bottleneck
from singularity_monitor.core.schema import OutputField
from singularity_monitor.live.input_health import InputHealth
from singularity_monitor.live.text import clean

OK = 0
WARN = 1
ERROR = 2
STALE = 3

#: Longest hardware_id (the URDF's robot name, cleaned once by the monitor state).
HARDWARE_ID_MAX = 120

#: Task names; the full status name is "<node name>: <task>".
LAMBDA_MIN = "lambda_min"
JOINT_MARGINS = "joint margins"
GEOMETRY_MARGINS = "geometry margins"
INPUTS = "inputs"
UNCERTAINTY_BOX = "uncertainty box"


@dataclass(frozen=True)
class Status:
    """One DiagnosticStatus: level, name, message, hardware_id and (key, value) strings."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: tuple[tuple[str, str], ...] = ()

    def value(self, key: str) -> str:
        """The value of ``key`` (KeyError when absent)."""
        for k, v in self.values:
            if k == key:
                return v
        raise KeyError(key)

    def as_dict(self) -> dict[str, str]:
        return dict(self.values)


def fmt(x: float) -> str:
    """A float as a string that ``float()`` parses back exactly ('inf' when unbounded)."""
    return repr(float(x))


def status_name(node_name: str, task: str) -> str:
    """diagnostic_updater's naming: '<node name>: <task>'."""
    return f"{node_name}: {task}"


def lambda_min_status(node_name: str, hardware_id: str, latest: float | None, lambda_0: float,
                      window_min: float, ticks: int, singular_ticks: int,
                      tick_values: Sequence[tuple[str, str]] = (),
                      late_s: float | None = None, late_warning: float = math.inf,
                      skipped: int = 0) -> Status:
    """The ``lambda_min`` status: latest lambda_min, lambda_0 and the window's minimum, then
    the latest tick's other tick fields (``tick_values``: key, formatted value).

    ``window_min`` is the smallest lambda_min of the ``ticks`` ticks since the previous
    publish, so a dip into D (eq. 5) between two publishes is never lost. ``late_s``: how
    long after its receipt the latest tick's message was evaluated (the ``late_s`` key);
    beyond ``late_warning`` the message says the data is late and the level is at least WARN.
    ``skipped``: complete states of the window not evaluated in full (the node fell behind
    and evaluated a newer one): their lambda_min is in ``window_min`` and in the singular
    count, their margins in no minimum; the message says so and the level is at least WARN.
    """
    name = status_name(node_name, LAMBDA_MIN)
    values = [("lambda_min", fmt(latest) if latest is not None else ""),
              ("lambda_0", fmt(lambda_0)),
              ("window_min", fmt(window_min) if ticks else ""),
              ("ticks", str(int(ticks)))] + list(tick_values)
    if late_s is not None:
        values.append(("late_s", fmt(late_s)))
    status = _lambda_min_level(name, hardware_id, latest, lambda_0, window_min, ticks,
                               singular_ticks, tuple(values), states=ticks + skipped)
    if skipped:
        values.append(("skipped", str(int(skipped))))
    late = bool(ticks) and late_s is not None and late_s > late_warning
    if not (late or skipped):
        return status
    message = status.message
    if late:
        message += (f"; data late: the latest tick's joint_states was evaluated {late_s:.3g} s "
                    "after its receipt")
    if skipped:
        message += (f"; {skipped} late states skipped (their lambda_min is in window_min, "
                    "their margins in no minimum)")
    return Status(max(status.level, WARN) if ticks else status.level, status.name, message,
                  hardware_id, tuple(values))


def _lambda_min_level(name: str, hardware_id: str, latest: float | None, lambda_0: float,
                      window_min: float, ticks: int, singular_ticks: int,
                      values: tuple[tuple[str, str], ...], states: int) -> Status:
    if ticks == 0:
        level, message = STALE, "no tick since the previous publish"
    elif singular_ticks:
        level = ERROR
        what = f"{ticks} ticks" if states == ticks else f"{states} states"
        message = (f"inside the singular region in {singular_ticks} of {what} "
                   f"(window_min {window_min:.6g} < lambda_0 {lambda_0:.6g})")
    else:
        level = OK
        message = f"outside the singular region (window_min {window_min:.6g})"
    return Status(level, name, message, hardware_id, tuple(values))


def margins_status(node_name: str, task: str, hardware_id: str, elements: Sequence[Element],
                   fields: Sequence[OutputField], latest: Mapping[str, np.ndarray] | None,
                   window_min: np.ndarray, window_min_outside: np.ndarray,
                   uncertainty: np.ndarray, ticks: int,
                   certified_min: np.ndarray | None = None) -> Status:
    """``joint margins`` (Theorem 1) or ``geometry margins`` (Theorem 2).

    Keys: for every element field with a status key (schema), one per element with the latest
    value (``<name>`` = first-order margin, ``dlambda/<name>``, ``certified/<name>``, and
    ``exact/<name>`` from the slow thread). The level is WARN when an element's stated
    uncertainty is not covered in the window: its certified radius (``certified_min``, over
    every tick) or, without certificates, its first-order margin (``window_min``) fell below
    it; OK only when every element is certified for its own uncertainty (a single-error
    guarantee: all errors at once are the uncertainty box status). The message names the
    window's bottleneck, sought over the ticks outside D (the shared bottleneck rule). Elements
    that cannot change J (``affects_jacobian`` False) are not counted; when the window entered
    D, where every margin is 0, the worst is the one closest to D outside it (:func:`_worst`).
    """
    values: list[tuple[str, str]] = []
    if latest is not None:
        for f in fields:
            if f.status_key is not None:
                values += [(f.key(e), fmt(v)) for e, v in zip(elements, latest[f.name])]
    full = status_name(node_name, task)
    if ticks == 0:
        return Status(STALE, full, "no tick since the previous publish", hardware_id,
                      tuple(values))
    # an element that cannot change J (the tool-frame errors: Element.affects_jacobian, from
    # ChainConstants.cannot_change) is 0 inside D like every margin but bears any error
    counted = np.array([e.affects_jacobian for e in elements], dtype=bool)
    below = np.flatnonzero((window_min < uncertainty) & counted)
    if below.size:
        worst = _worst(below, window_min - uncertainty, window_min_outside)
        message = (f"{below.size} first-order margin(s) fell below the stated uncertainty; "
                   + _worst_text(elements[worst], window_min[worst], window_min_outside[worst],
                                 uncertainty[worst], ""))
        return Status(WARN, full, message, hardware_id, tuple(values))
    if certified_min is not None:
        short = np.flatnonzero((certified_min < uncertainty) & (uncertainty > 0) & counted)
        if short.size:
            worst = _worst(short, certified_min - uncertainty, window_min_outside)
            message = (f"{short.size} element(s) not certified for the stated uncertainty "
                       "(first-order estimates above it are no guarantee); "
                       + _worst_text(elements[worst], certified_min[worst],
                                     window_min_outside[worst], uncertainty[worst],
                                     "certified radius "))
            return Status(WARN, full, message, hardware_id, tuple(values))
    if len(elements) == 0:
        return Status(OK, full, "no elements", hardware_id, tuple(values))
    b = bottleneck([e.key for e in elements], window_min_outside)
    if b is None:
        message = ("all margins unbounded" if np.isinf(window_min).all()
                   else "every tick inside the singular region: no bottleneck")
    else:
        certified = "certified for the stated uncertainties; " \
            if certified_min is not None and np.any(uncertainty > 0) else ""
        message = (f"{certified}smallest first-order margin in the window {b.key}: "
                   f"{b.value:.4g} {elements[b.index].unit}")
    return Status(OK, full, message, hardware_id, tuple(values))


def _worst(candidates: np.ndarray, shortfall: np.ndarray, outside: np.ndarray) -> int:
    """The candidate with the largest shortfall below its uncertainty; among equal shortfalls
    (inside D every margin is 0) the one with the smallest margin outside D, the shared
    bottleneck rule's choice, not whichever comes first in the chain."""
    order = np.lexsort((outside[candidates], shortfall[candidates]))
    return int(candidates[order[0]])


def _worst_text(e: Element, value: float, outside: float, uncertainty: float,
                what: str) -> str:
    """'worst <key>: ...', saying so when its value is the 0 of a tick inside D."""
    if value == 0.0 and outside > 0.0:
        where = (f"smallest outside D {outside:.4g} {e.unit}" if np.isfinite(outside)
                 else "unbounded outside D")
        return (f"worst {e.key}: {what}0 inside the singular region ({where}; uncertainty "
                f"{uncertainty:.4g} {e.unit})")
    return f"worst {e.key}: {what}{value:.4g} < {uncertainty:.4g} {e.unit}"


def box_status(node_name: str, hardware_id: str, model, *, latest: float | None,
               window_min: float, worst: int, ticks: int, slow, now: float,
               window_began: float | None = None) -> Status:
    """``uncertainty box``: every stated error at once (docs/derivation.md §4, issue 17 §2).

    Both ends are published: the box scaled by ``certified_scale`` is guaranteed outside the
    region, the box scaled by ``unsafe_scale`` (s_u, the slow thread's witness search within
    certified.UNSAFE_FACTOR = 2 times the box) has a point inside it. The level rule:

    * OK (``certified``): every tick of the window had a certified scale >= 1, i.e.
      lambda_min >= lambda_0 is guaranteed for every combination of errors within the stated
      uncertainties.
    * ERROR (``unsafe``): a tick was inside the region, or the witness search found a point of
      the stated box inside it (s_u <= 1; ``witness_*`` keys: the errors and lambda_min there,
      re-evaluated with the real kinematics).
    * WARN (``not_certified``): not certified, and the stated box is within the factor of a
      known unsafe point (1 < s_u <= UNSAFE_FACTOR), or no search has answered for this window
      yet, or the box has no certificate at all (``reason``).
    * OK (``not_certified``, said in the message): not certified, and the search found no
      point inside the region within UNSAFE_FACTOR times the box: safe up to at least the
      certified scale, no known danger nearby. ``outcome`` stays ``not_certified``: a user
      who wants the guarantee alone alarms on it.

    A slow result of a tick submitted before ``window_began`` (monotonic s, the slow thread's
    clock) is ignored: a witness of the previous window makes no window unsafe.
    Keys: ``certified_scale`` (latest), ``window_min_scale``, ``unsafe_scale``,
    ``unsafe_factor``, ``outcome``, ``witness_lambda_min``, ``witness_age_s``, ``witness``
    (element=error pairs), ``reason``.
    """
    full = status_name(node_name, UNCERTAINTY_BOX)
    if slow is not None and window_began is not None and slow.submitted_at < window_began:
        slow = None  # a tick of an earlier window: it says nothing of this one
    witness = slow.witness if slow is not None and slow.error is None else None
    # a point beyond the stated box (scale > 1) is s_u only: not a proof that the box is unsafe
    inside = witness is not None and bool(getattr(witness, "scale", 1.0) <= 1.0)
    outcome = max(worst, 2 if inside else worst)
    values = [("certified_scale", "" if latest is None else fmt(latest)),
              ("window_min_scale", fmt(window_min) if ticks else ""),
              ("unsafe_scale", fmt(getattr(witness, "scale", 1.0)) if witness is not None
               else ""),
              ("unsafe_factor", fmt(UNSAFE_FACTOR)),
              ("outcome", OUTCOMES[outcome] if outcome >= 0 else ""),
              ("reason", clean(model.certifier.box_reason or ""))]
    if witness is not None:
        errors = np.concatenate([witness.joints, witness.virtual_joints])
        pairs = [f"{e.key}={v:.6g}" for e, v in zip(model.elements, errors) if v != 0.0]
        values += [("witness_lambda_min", fmt(witness.lambda_min)),
                   ("witness_age_s", f"{now - slow.computed_at:.3g}"),
                   ("witness", clean("; ".join(pairs), 4000))]
    if ticks == 0:
        return Status(STALE, full, "no tick since the previous publish", hardware_id,
                      tuple(values))
    if outcome == 2:
        # outcome 2 with worst < 2 comes from ``inside``, which needs a witness
        why = ("a tick was inside the singular region" if worst == 2 or witness is None else
               f"a point of the box is inside the region (lambda_min {witness.lambda_min:.4g} "
               f"< lambda_0): the stated errors, all at once, can make the arm singular")
        return Status(ERROR, full, f"unsafe: {why}", hardware_id, tuple(values))
    if outcome == 1:
        reason = model.certifier.box_reason
        if reason:
            return Status(WARN, full, "not certified: " + reason, hardware_id, tuple(values))
        head = f"not certified: safe up to >= {window_min:.3g} of the stated uncertainties"
        if witness is not None:
            return Status(WARN, full, f"{head}, unsafe at {witness.scale:.3g} (a point of the "
                          f"box scaled by {witness.scale:.3g} is inside the region, within "
                          f"{UNSAFE_FACTOR:g}x)", hardware_id, tuple(values))
        if slow is None or slow.error is not None:
            return Status(WARN, full, f"{head}; no witness search has answered for this "
                          "window", hardware_id, tuple(values))
        return Status(OK, full, f"{head}; no point inside the region found within "
                      f"{UNSAFE_FACTOR:g}x the stated box", hardware_id, tuple(values))
    if not np.any(model.certifier.weights > 0):
        return Status(OK, full, "no uncertainty stated (joint_uncertainty, "
                      "translation_uncertainty, rotation_uncertainty)", hardware_id,
                      tuple(values))
    return Status(OK, full, f"certified: every combination of the stated errors stays outside "
                  f"the region (scale >= {window_min:.3g})", hardware_id, tuple(values))


def inputs_status(node_name: str, hardware_id: str, *, model_error: str | None,
                  model: str | None, stale: bool, stale_for: float | None, stale_timeout: float,
                  health: InputHealth, missing: Sequence[str], outside_limits: Sequence[str],
                  lag_warning: float) -> Status:
    """``inputs``: URDF/chain, and what joint_states did in the window (``health``).

    Level: ERROR (model_error, incl. ticks the kernel could not compute) > STALE (no complete
    joint_states within stale_timeout) > WARN (rejected, undecodable or lost messages, input
    lag beyond ``lag_warning``, chain joints never received, positions beyond the URDF
    limits) > OK. Every part of the message is bounded (names and reasons are cleaned and cut).
    """
    parts: list[str] = []
    level = OK
    if model_error:
        level = ERROR
        parts.append(clean(model_error))
    if stale:
        level = ERROR if level == ERROR else STALE
        age = "" if stale_for is None else f" for {stale_for:.3g} s"
        parts.append(f"no complete joint_states{age or ' yet'} (stale_timeout {stale_timeout:g} s)")
    warnings: list[str] = []
    if missing:
        warnings.append(f"joint_states lack joint(s): {clean(', '.join(missing))}")
    for reason, count in health.reasons.items():
        warnings.append(f"{count} joint_states rejected: {reason}")
    if health.other_rejections:
        warnings.append(f"{health.other_rejections} more rejected for other reasons")
    lost = health.lost
    if lost:
        warnings.append(f"{lost} joint_states lost (sequence gaps: {health.lost_gaps}, "
                        f"reported by the middleware: {health.lost_events})")
    if health.skipped:
        warnings.append(f"{health.skipped} joint_states skipped: received more than "
                        f"skip_backlog before they could be evaluated (the newest was)")
    if health.lag_max_s > lag_warning:
        warnings.append(f"input lagging: a message was processed {health.lag_max_s:.3g} s after "
                        f"it was sent (up to {health.burst_max} queued at once)")
    if outside_limits:
        shown = ", ".join(outside_limits[:4])
        more = f" and {len(outside_limits) - 4} more" if len(outside_limits) > 4 else ""
        warnings.append(f"positions beyond the URDF limits: {shown}{more}")
    if warnings and level == OK:
        level = WARN
    parts += warnings
    values = [("model", clean(model or "")), ("model_error", clean(model_error or "")),
              ("messages", str(health.messages)), ("ticks_total", str(health.ticks_total)),
              ("rejected", str(health.rejected)), ("undecodable", str(health.undecodable)),
              ("no_chain_joint", str(health.no_chain_joint)),
              ("lost", str(lost)), ("skipped", str(health.skipped)),
              ("lag_max_s", fmt(health.lag_max_s)),
              ("burst_max", str(health.burst_max)), ("publishers", str(health.publishers)),
              ("missing_joints", clean(",".join(missing))),
              ("outside_limits", clean("; ".join(outside_limits)))]
    message = "; ".join(parts) if parts else "URDF and joint_states OK"
    return Status(level, status_name(node_name, INPUTS), message, hardware_id,
                  tuple(values))


__all__ = ["ERROR", "GEOMETRY_MARGINS", "HARDWARE_ID_MAX", "INPUTS", "JOINT_MARGINS", "LAMBDA_MIN",
           "OK", "STALE", "Status", "WARN", "fmt", "inputs_status", "lambda_min_status",
           "margins_status", "status_name"]
