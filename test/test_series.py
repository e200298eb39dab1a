"""offline.series: the decimated series the plots and report.html draw. Every point stands for
the ticks from its time up to the next point's, and its value must be its field's rule (min,
max, absmax) over exactly those ticks: checked against the raw ticks with numpy, for blocks
longer than the stride whose leftover ticks hold the dip, and blocks shorter than it."""
from __future__ import annotations

import numpy as np

from singularity_monitor.core.schema import FIELDS
from singularity_monitor.offline.series import Series

BY_NAME = {f.name: f for f in FIELDS}
PICKED = [BY_NAME[n] for n in ("lambda_min", "box_outcome", "dlambda")]  # min, max, absmax


def _rule(rule: str, v: np.ndarray):
    if rule == "min":
        return v.min(axis=0)
    if rule == "max":
        return v.max(axis=0)
    return np.take_along_axis(v, np.abs(v).argmax(axis=0)[None], axis=0)[0]


def _check(series: Series, t: np.ndarray, values: dict[str, np.ndarray]) -> None:
    """Each point: the rule over the raw ticks in [its t, the next point's t)."""
    assert np.all(np.diff(series.t) > 0)
    assert series.t[0] == t[0]
    edges = np.searchsorted(t, series.t)
    assert np.array_equal(t[edges], series.t)  # every point sits at a tick
    bounds = list(edges) + [len(t)]
    for f in PICKED:
        got = series[f.name]
        assert len(got) == len(series.t)
        for i in range(len(series.t)):
            want = _rule(f.reduce, values[f.name][bounds[i]:bounds[i + 1]])
            np.testing.assert_array_equal(got[i], want, err_msg=f"{f.name} point {i}")


def _feed(series: Series, lengths, rng, dip_last: bool = False, t0: int = 0):
    ts, vals = [], {f.name: [] for f in PICKED}
    for n in lengths:
        t = np.arange(t0, t0 + n, dtype=float)
        t0 += n
        lam = rng.uniform(1.0, 2.0, n)
        if dip_last:
            lam[-1] = 0.001  # the dip in the block's last tick (its leftover part)
        block = {"lambda_min": lam, "box_outcome": rng.integers(0, 2, n),
                 "dlambda": rng.normal(size=(n, 3))}
        if dip_last:
            block["box_outcome"][-1] = 2
        series.add(t, block)
        ts.append(t)
        for k, v in block.items():
            vals[k].append(v)
    return np.concatenate(ts), {k: np.concatenate(v) for k, v in vals.items()}


def test_leftover_ticks_of_a_block_keep_their_dip():
    # Before: stride 4, a 7-tick block whose last tick is 0.001: the leftover 3 ticks kept
    # only their first (>= 1.0), so the plotted minimum missed the dip.
    rng = np.random.default_rng(1)
    s = Series(PICKED, cap=16)
    t, v = _feed(s, [64], rng)  # 64 ticks into 16 points: 4 ticks a point
    assert s.stride == 4 and len(s.t) == 16
    t2, v2 = _feed(s, [7], rng, dip_last=True, t0=64)
    t = np.concatenate([t, t2])
    v = {k: np.concatenate([v[k], v2[k]]) for k in v}
    assert s["lambda_min"].min() == 0.001 and s["box_outcome"].max() == 2
    _check(s, t, v)


def test_long_and_short_blocks_every_point_is_its_ticks_rule():
    rng = np.random.default_rng(7)
    s = Series(PICKED, cap=64)
    lengths = [1000, 7, 3, 1, 333, 2, 4097, 5, 61]
    t, v = _feed(s, lengths, rng, dip_last=True)
    assert s.stride > 1 and len(s.t) <= 64
    assert s["lambda_min"].min() == 0.001  # every block's last tick is a dip
    _check(s, t, v)
