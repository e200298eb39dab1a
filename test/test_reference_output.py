"""The reference bag's replay output does not drift from version 0.1.0, on any CPU: the columns
0.1.0 wrote hold the numbers it wrote, whatever columns were added since; and summary.json's
duration is the bag's span, read independently with rosbags.

0.1.0's margins.csv is kept in test/data (xz; its sha256 is the one that release's test pinned).
The floats are compared as numbers, not bytes: the last of the %.10g digits depends on the
CPU's OpenBLAS kernel (an AMD Zen kernel and OPENBLAS_CORETYPE=Prescott round differently), so
a byte hash failed on every machine unlike the one that recorded it (issue 19). Each number
may differ from 0.1.0's by the printing's last digit plus 1e-12 (lambda_min and dlambda; the
eigen-solvers agree with the independent references to 1e-12), and a margin by that error
carried through margin = |lambda_0 - lambda_min| / |dlambda| (Theorems 1 and 2). The integer
columns (stamps, the repeated flag) are deterministic by construction and compared exactly."""
from __future__ import annotations

import csv
import hashlib
import io
import json
import lzma
from pathlib import Path

import numpy as np
import pytest
from cli_help import command_help

REPO = Path(__file__).resolve().parent.parent
REFERENCE = REPO / "bags" / "reference"
#: margins.csv written by singularity_monitor 0.1.0 (72c794b) for bags/reference
V010_MARGINS = Path(__file__).resolve().parent / "data" / "v010_reference_margins.csv.xz"
#: sha256 of that margins.csv, as 0.1.0's own test pinned it
V010_SHA256 = "f02e3e9fb4bc123d62bcac4990a9d78ee87af3d4712932f1422cfcf99e1f6cf6"
#: lambda_0 of that replay (0.1.0's default)
LAMBDA_0 = 0.01
#: the agreement of lambda_min and dlambda with the independent references
EPS = 1e-12
PR2_JOINTS = ["l_shoulder_pan_joint", "l_shoulder_lift_joint", "l_upper_arm_roll_joint",
              "l_elbow_flex_joint", "l_forearm_roll_joint", "l_wrist_flex_joint",
              "l_wrist_roll_joint"]
LOCATIONS = ["base"] + PR2_JOINTS
AXES = ["tx", "ty", "tz", "rx", "ry", "rz"]
INTEGER_COLUMNS = ["stamp_ns", "log_time_ns", "repeated"]


def v010_elements() -> list[str]:
    """The elements of 0.1.0's margins.csv (joints, then virtual joints), from its docs."""
    return PR2_JOINTS + [f"{loc}/{a}" for loc in LOCATIONS for a in AXES]


def v010_columns() -> list[str]:
    """The header of 0.1.0's margins.csv, written out from its documentation."""
    elements = v010_elements()
    joints, virtual = elements[:len(PR2_JOINTS)], elements[len(PR2_JOINTS):]
    return (["stamp_ns", "log_time_ns", "t", "lambda_min", "repeated"]
            + [f"dlambda/{j}" for j in joints] + [f"margin/{j}" for j in joints]
            + [f"dlambda/{v}" for v in virtual] + [f"margin/{v}" for v in virtual])


def read_columns(text: str, columns: list[str]) -> dict[str, list[str]]:
    rows = list(csv.reader(io.StringIO(text)))
    header = rows[0]
    missing = [c for c in columns if c not in header]
    assert not missing, f"columns 0.1.0 wrote are gone: {missing}"
    keep = [header.index(c) for c in columns]
    return {c: [r[k] for r in rows[1:]] for c, k in zip(columns, keep)}


def last_digit(x: np.ndarray) -> np.ndarray:
    """One unit in the 10th significant digit of x: what %.10g's rounding can change."""
    with np.errstate(divide="ignore"):
        exponent = np.floor(np.log10(np.abs(x)))
    return np.where(np.isfinite(exponent), 10.0 ** (exponent - 9), 0.0)


def assert_close(name: str, got: np.ndarray, want: np.ndarray, tol: np.ndarray) -> None:
    with np.errstate(invalid="ignore"):  # inf - inf: equal infinities pass on got == want
        same = (got == want) | (np.abs(got - want) <= tol)
    if not same.all():
        i = int(np.flatnonzero(~same)[0])
        pytest.fail(f"{name}: row {i + 1}: {got[i]!r} differs from 0.1.0's {want[i]!r} by more "
                    f"than {tol[i]:.3g} ({int((~same).sum())} rows)")


@pytest.fixture(scope="module")
def v010_text() -> str:
    raw = lzma.decompress(V010_MARGINS.read_bytes())
    assert hashlib.sha256(raw).hexdigest() == V010_SHA256  # the release's file, unaltered
    return raw.decode()


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    from singularity_monitor.commands.main import main

    out = tmp_path_factory.mktemp("ref")
    args = ["replay", str(REFERENCE), "--out", str(out), "--no-plots"]
    if "--csv" in _replay_options():
        args.append("--csv")
    assert main(args) == 0
    return out


def _replay_options() -> str:
    return command_help("replay")


def test_v010_columns_hold_v010s_numbers(replayed, v010_text):
    columns = v010_columns()
    got = read_columns((replayed / "margins.csv").read_text(), columns)
    want = read_columns(v010_text, columns)
    assert len(got["stamp_ns"]) == len(want["stamp_ns"]) == 1200
    for c in INTEGER_COLUMNS:
        assert got[c] == want[c], c
    g = {c: np.array(v, dtype=float) for c, v in got.items()}
    w = {c: np.array(v, dtype=float) for c, v in want.items()}
    assert_close("t", g["t"], w["t"], last_digit(w["t"]))
    lam_tol = last_digit(w["lambda_min"]) + EPS
    assert_close("lambda_min", g["lambda_min"], w["lambda_min"], lam_tol)
    gap = np.abs(LAMBDA_0 - w["lambda_min"])
    for e in v010_elements():
        d_got, d_want = g[f"dlambda/{e}"], w[f"dlambda/{e}"]
        d_tol = last_digit(d_want) + EPS
        assert_close(f"dlambda/{e}", d_got, d_want, d_tol)
        m_got, m_want = g[f"margin/{e}"], w[f"margin/{e}"]
        # dlambda within its rounding noise of 0: the element cannot move lambda to first
        # order, and the margin is gap / noise in both, which only has to stay that large
        flat = np.abs(d_want) <= d_tol
        assert (m_got[flat] >= gap[flat] / (2 * d_tol[flat])).all(), f"margin/{e}"
        with np.errstate(divide="ignore", invalid="ignore"):
            carried = m_want * ((lam_tol / gap) + d_tol / np.abs(d_want))
        m_tol = np.where(flat, np.inf, last_digit(m_want) + np.nan_to_num(carried, posinf=0))
        assert_close(f"margin/{e}", m_got, m_want, m_tol)


def test_duration_is_the_bags_span(replayed):
    """0.1.0 wrote the time of the last minimum (10.86 s for this 12 s bag)."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    stamps = []
    with Reader(REFERENCE) as reader:
        conns = [c for c in reader.connections if c.topic == "/joint_states"]
        for conn, _t, raw in reader.messages(connections=conns):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            stamps.append(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec)
    s = json.loads((replayed / "summary.json").read_text())
    assert s["time_base"] == "header.stamp"
    assert s["duration_s"] == pytest.approx((max(stamps) - min(stamps)) * 1e-9, abs=1e-9)


def test_a_run_mostly_inside_the_region_is_noted(tmp_path):
    """lambda_0 = 0.1 is far above this bag's lambda_min (at most 0.041, read from the
    recorded /singularity_monitor/lambda_min with rosbags): every tick is inside, and the
    summary says lambda_0 and the scale do not fit."""
    from rosbags.rosbag2 import Reader
    from rosbags.typesys import Stores, get_typestore

    from singularity_monitor.commands.main import main

    store = get_typestore(Stores.ROS2_JAZZY)
    with Reader(REFERENCE) as reader:
        conns = [c for c in reader.connections if c.topic == "/singularity_monitor/lambda_min"]
        recorded = [store.deserialize_cdr(raw, c.msgtype).data
                    for c, _t, raw in reader.messages(connections=conns)]
    assert max(recorded) < 0.1
    out = tmp_path / "r"
    assert main(["replay", str(REFERENCE), "--out", str(out), "--no-plots", "--lambda0",
                 "0.1"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["lambda_min"]["singular_ticks"] == s["ticks"]
    assert any("100% of the ticks are inside" in n and "length_scale" in n for n in s["notes"])
