"""The monitor's configuration as a document recorded with its outputs, so a bag says how
its margins were computed and replay needs no flags for it.

The monitor publishes it latched on ``~/config`` (std_msgs/String, transient_local) whenever
its model changes; a recorder (the tracer's, ``record``, ``ros2 bag record``) keeps it; replay
and validate read it back with :func:`parse` and use it for every setting the command line
leaves open. The document is JSON with a ``singularity_monitor`` key (the format version).

A recorded value of the wrong type or range is not used. For most keys the command line or the
default then decides, with a note. The stated uncertainties are different: the certified box
is a claim about them, and a default of 0 would certify a box that is not the one the monitor
was given (issue 16: a recorded -0.1 replayed as 0, "certified" on every tick). A bad recorded
uncertainty is kept as :class:`NotUnderstood`, and a replay that would use it is refused
(exit 2, one line naming the option that overrides it).
"""
from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from singularity_monitor.core.kinematics import REFERENCES, ROWS

if TYPE_CHECKING:
    from singularity_monitor.core.margins import MarginModel

__all__ = ["CHECKS", "FORMAT", "KEYS", "NotUnderstood", "UNCERTAINTY_KEYS", "document", "parse",
           "parse_checked", "settings"]

FORMAT = 1
#: the settings a document carries (besides robot and format)
#: (``joint_uncertainty``: one number, or a list of one per joint)
KEYS = ("base_link", "tip_link", "lambda_0", "reference", "rows", "locations", "length_scale",
        "joint_uncertainty", "translation_uncertainty", "rotation_uncertainty",
        "translation_range")
#: the keys the certified box is a claim about: a bad value of one is never replaced by a default
UNCERTAINTY_KEYS = ("joint_uncertainty", "translation_uncertainty", "rotation_uncertainty")


@dataclass(frozen=True)
class NotUnderstood:
    """A recorded uncertainty that is not a valid value: the place of the value in a parsed
    document, so that using it is refused while a command-line value still overrides it."""

    key: str
    shown: str  # the recorded value as JSON, cut to 40 characters
    what: str   # what it should have been

    def __str__(self) -> str:
        return f"the recorded {self.key} {self.shown} is not {self.what}"


def document(robot: str, settings: dict[str, Any], fields: list[str]) -> str:
    """The JSON text of a configuration: ``settings`` holds the values of :data:`KEYS`;
    ``fields``: the names of the per-tick outputs the monitor published."""
    doc = {"singularity_monitor": FORMAT, "robot": robot,
           **{k: settings[k] for k in KEYS if k in settings}, "fields": list(fields)}
    for key in ("locations", "joint_uncertainty"):
        if isinstance(doc.get(key), tuple):
            doc[key] = list(doc[key])
    return json.dumps(doc, sort_keys=True)


def settings(model: MarginModel) -> dict[str, Any]:
    """The value of every key of :data:`KEYS` a MarginModel was built with (as a document
    carries them: lists, not tuples)."""
    st, c = model.settings, model.chain
    u = st.uncertainty
    values = {"base_link": c.base_link, "tip_link": c.tip_link, "lambda_0": float(st.lambda_0),
              "reference": st.reference, "rows": st.rows, "locations": list(model.locations),
              "length_scale": float(st.length_scale),
              "joint_uncertainty": [float(v) for v in u.joint] if isinstance(u.joint, tuple)
              else float(u.joint),
              "translation_uncertainty": float(u.translation),
              "rotation_uncertainty": float(u.rotation),
              "translation_range": float(u.translation_range)}
    if set(values) != set(KEYS):  # a key added to KEYS must be added here
        raise AssertionError(f"run_config.settings misses {sorted(set(KEYS) - set(values))}")
    return {k: values[k] for k in KEYS}


def _number(v: Any, low: float, strict: bool) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) \
        and (v > low if strict else v >= low)


def _nonneg(v: Any) -> bool:
    return _number(v, 0.0, strict=False)


def _positive(v: Any) -> bool:
    return _number(v, 0.0, strict=True)


def _name(v: Any) -> bool:
    return isinstance(v, str) and bool(v)


def _locations(v: Any) -> bool:
    return isinstance(v, str) or (isinstance(v, list) and all(isinstance(x, str) for x in v))


def _joint_uncertainty(v: Any) -> bool:
    return _nonneg(v) or (isinstance(v, list) and bool(v) and all(_nonneg(x) for x in v))


#: what each key's value must be, and how a note says it (the command line's rules)
CHECKS: dict[str, tuple[Callable[[Any], bool], str]] = {
    "base_link": (_name, "a link name"), "tip_link": (_name, "a link name"),
    "lambda_0": (_nonneg, "a finite number >= 0"),
    "reference": (lambda v: v in REFERENCES, f"one of {', '.join(REFERENCES)}"),
    "rows": (lambda v: v in ROWS, f"one of {', '.join(ROWS)}"),
    "locations": (_locations, "a string or a list of joint names"),
    "length_scale": (_positive, "a finite number > 0"),
    "joint_uncertainty": (_joint_uncertainty, "a finite number >= 0 or a list of them"),
    "translation_uncertainty": (_nonneg, "a finite number >= 0"),
    "rotation_uncertainty": (_nonneg, "a finite number >= 0"),
    "translation_range": (_positive, "a finite number > 0"),
}
assert set(CHECKS) == set(KEYS)


def parse(text: str) -> dict[str, Any] | None:
    """The configuration in ``text``, or None when it is not such a document (any other
    ``config`` topic in a bag is simply not ours); values of the wrong type or range left
    out (:func:`parse_checked`)."""
    return parse_checked(text)[0]


def parse_checked(text: str) -> tuple[dict[str, Any] | None, list[str]]:
    """(:func:`parse`'s result, one-line remarks on what was left out). A bag is untrusted
    input: a value of the wrong type or range (:data:`CHECKS`) is left out, so the command
    line or the default decides that setting, and the remark says which and why; a bad
    uncertainty is a :class:`NotUnderstood` in the result (refused where it would be used)."""
    try:
        doc = json.loads(text)
    except (ValueError, TypeError, RecursionError):
        return None, []
    if not isinstance(doc, dict) or not isinstance(doc.get("singularity_monitor"), int):
        return None, []
    robot = doc.get("robot", "")
    out: dict[str, Any] = {"robot": robot if isinstance(robot, str) else ""}
    ignored: list[str] = []
    for key in KEYS:
        if key not in doc:
            continue
        ok, what = CHECKS[key]
        try:
            good = bool(ok(doc[key]))
        except TypeError:  # an unhashable value tested against the choices
            good = False
        if good:
            out[key] = doc[key]
        else:
            shown = json.dumps(doc[key])
            shown = shown if len(shown) <= 40 else shown[:37] + "..."
            ignored.append(f"the recorded {key} {shown} is not {what}: ignored")
            if key in UNCERTAINTY_KEYS:  # never a default in its place (module docstring)
                out[key] = NotUnderstood(key, shown, what)
    return out, ignored
