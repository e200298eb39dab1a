"""An exact margin the search could not decide is its own status (issue 16): "unresolved" in
`analyze --json` and in the table, never null, which JSON uses for unbounded (inf).

The new exact search resolves every element of the test arms, so an undecided value is written
into a real result (as the stepping fallback publishes it: NaN) and the published forms are
checked; infinite values stay null and "not reached".
"""
from __future__ import annotations

import json
import math

import numpy as np

from singularity_monitor.commands.analyze import format_table
from singularity_monitor.core import schema
from singularity_monitor.core.margins import MarginModel, MarginSettings

Q = np.array([0.3, 0.2, 0.5, -1.2, 0.4, -0.8, 0.1])


def test_json_value_keeps_unresolved_apart_from_unbounded():
    exact = schema.field("exact")
    assert schema.json_value(math.nan, exact.nan_label) == "unresolved"
    assert schema.json_value(math.inf, exact.nan_label) is None  # unbounded / not reached
    assert schema.json_value(0.25, exact.nan_label) == 0.25
    assert schema.json_value(math.nan) is None  # a field without a NaN meaning


def test_an_unresolved_exact_margin_in_analyze_json_and_table(pr2_chain):
    model = MarginModel(pr2_chain, MarginSettings(exact=True))
    result = model.evaluate(Q)
    exact = result.values["exact"]
    finite = np.flatnonzero(np.isfinite(exact) & (exact > 0))
    unbounded = np.flatnonzero(np.isinf(exact))
    assert finite.size and unbounded.size
    k = int(finite[0])
    exact[k] = math.nan  # what an undecided search publishes
    out = json.loads(json.dumps(result.to_dict()))
    entries = out["joints"] + out["virtual_joints"]
    assert entries[k]["exact"] == "unresolved"
    assert entries[int(unbounded[0])]["exact"] is None
    rows = format_table(result).splitlines()
    key = model.elements[k].key
    (row,) = [r for r in rows if r.split() and r.split()[0] == key]
    assert "unresolved" in row and "unbounded" not in row
