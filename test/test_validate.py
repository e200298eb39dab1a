"""validate on the reference bag: offsets of 1.1x and 2x the bounds checked against Pinocchio's
lambda_min of the offset trajectory (decoded independently with rosbags); summary and plots;
bad input."""
from __future__ import annotations

import json

import numpy as np
import pytest
from robots import PinArm, insert_virtual_chain, location_link, pin_lambda_min, pr2_arm_text
from test_replay import BASE, PR2_JOINTS, REFERENCE, TIP, rosbags_ticks, write_bag

ROWS = [0, 1, 2, 3, 4, 5]


@pytest.fixture(scope="module")
def validated(tmp_path_factory):
    if not (REFERENCE / "metadata.yaml").is_file():
        pytest.skip("no reference bag")
    from singularity_monitor.commands.main import main

    out = tmp_path_factory.mktemp("validate")
    assert main(["validate", "--out", str(out), "--exact-steps", "4"]) == 0
    return json.loads((out / "summary.json").read_text()), out


def test_offsets_against_pinocchio(validated, pr2_chain):
    s, _ = validated
    ticks, _ = rosbags_ticks(REFERENCE)
    q = np.array([t[2] for t in ticks])
    assert s["ticks"] == len(q)
    arm = PinArm(pr2_arm_text(), BASE, TIP, PR2_JOINTS)
    b = s["bottleneck_joint"]
    j = PR2_JOINTS.index(b["name"])
    for run in s["joint_offsets"]:
        if run["factor"] not in (1.1, 2.0):
            continue
        assert run["offset"] == pytest.approx(b["offset_sign"] * run["factor"] * b["margin"])
        qp = q.copy()
        qp[:, j] += run["offset"]
        lam = np.array([pin_lambda_min(arm, x, "spatial", ROWS) for x in qp])
        assert run["min_lambda_min"] == pytest.approx(lam.min(), rel=1e-7)
        assert run["enters_singular_region"] == bool((lam < s["lambda_0"]).any())
        assert run["ticks_inside"] == int((lam < s["lambda_0"]).sum())

    v = s["bottleneck_virtual_joint"]
    link = location_link(pr2_chain, v["location"])
    text, tip, vn = insert_virtual_chain(pr2_arm_text(), link, TIP)
    i = pr2_chain.location_index(v["location"])
    names = PR2_JOINTS[:i] + vn + PR2_JOINTS[i:]
    arm_v = PinArm(text, BASE, tip, names)
    real = [k for k, n in enumerate(names) if not n.startswith("virt_")]
    a = ("tx", "ty", "tz", "rx", "ry", "rz").index(v["axis"])
    for run in s["virtual_offsets"]:
        if run["factor"] not in (1.1, 2.0):
            continue
        alpha = np.zeros(6)
        alpha[a] = run["offset"]
        lam = np.array([pin_lambda_min(arm_v, np.concatenate([x[:i], alpha, x[i:]]), "spatial",
                                       ROWS, columns=real) for x in q])
        assert run["min_lambda_min"] == pytest.approx(lam.min(), rel=1e-7)
        assert run["enters_singular_region"] == bool((lam < s["lambda_0"]).any())


def test_summary_and_plots(validated):
    import matplotlib.image as mpimg

    s, out = validated
    assert [r["factor"] for r in s["joint_offsets"]] == [0.5, 0.9, 1.1, 2.0]
    # Theorem 1 to first order: below the bound the bottleneck step stays outside
    assert not s["joint_offsets"][0]["enters_singular_region"]
    ex = s["exact_at_bottlenecks"]["joint_bottleneck_step"]
    assert ex["step"] == s["bottleneck_joint"]["step"] and len(ex["joints"]) == 7
    assert len(ex["virtual_joints"]) == 48
    ov = s["exact_over_trajectory"]
    assert ov["subsampled"] and len(ov["steps"]) == 4 and ov["pairs"] == 4 * 55
    # the overall fraction is a count of optimistic (step, coordinate) pairs: the same count
    # as the per-coordinate fractions give, and optimistic pairs have first-order/exact > 1
    per, steps = ov["per_coordinate"], len(ov["steps"])
    assert len(per) * steps == ov["pairs"]
    n_opt = ov["fraction_optimistic"] * ov["pairs"]
    assert n_opt == pytest.approx(round(n_opt), abs=1e-9)
    assert round(n_opt) == sum(round(c["fraction_optimistic"] * steps) for c in per)
    assert (round(n_opt) > 0) <= (ov["ratio_max"] is not None and ov["ratio_max"] > 1.0)
    assert any("subsampled" in n for n in s["notes"])
    for f in ("offsets_joint.png", "offsets_geometry.png", "exact_ratio.png",
              "bottleneck_margins.png"):
        img = mpimg.imread(out / f)
        assert img[..., :3].std() > 0.05


def test_validate_bad_input(tmp_path, capsys):
    from singularity_monitor.commands.main import main

    bag = write_bag(tmp_path / "bag", n=5, urdf=None, specials=False)
    assert main(["validate", str(bag), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "--urdf" in err


def test_bottleneck_outside_the_region_when_the_trajectory_dips_into_it(tmp_path):
    """On a trajectory that enters D the bottleneck comes from a tick outside it (a positive
    bound at a tick whose lambda_min, computed with Pinocchio, is >= lambda_0)."""
    import math

    from test_replay import _q

    from singularity_monitor.commands.main import main

    def q_dip(k):
        q = _q(k)
        q[3] = -0.6 - 0.5 * (1 + math.cos(k / 15)) / 2
        return q

    bag = write_bag(tmp_path / "bag", n=120, specials=False, qfun=q_dip)
    out = tmp_path / "out"
    assert main(["validate", str(bag), "--out", str(out), "--exact-steps", "2", "--no-plots",
                 "--locations", "none"]) == 0
    s = json.loads((out / "summary.json").read_text())
    ticks, _ = rosbags_ticks(bag)
    arm = PinArm(pr2_arm_text(), BASE, TIP, PR2_JOINTS)
    lams = [pin_lambda_min(arm, t[2], "spatial", ROWS) for t in ticks]
    assert min(lams) < s["lambda_0"]
    b = s["bottleneck_joint"]
    assert b["margin"] > 0 and lams[b["step"]] >= s["lambda_0"]
    assert any("enters the singular region" in n for n in s["notes"])


@pytest.fixture(scope="module")
def validated_box(tmp_path_factory):
    """The paper's Sec. VI errors (0.1 rad per joint; 2 cm, 0.02 rad per geometry axis)."""
    if not (REFERENCE / "metadata.yaml").is_file():
        pytest.skip("no reference bag")
    from singularity_monitor.commands.main import main

    out = tmp_path_factory.mktemp("validate_box")
    assert main(["validate", "--out", str(out), "--exact-steps", "4", "--no-plots",
                 "--joint-uncertainty", "0.1", "--translation-uncertainty", "0.02",
                 "--rotation-uncertainty", "0.02"]) == 0
    return json.loads((out / "summary.json").read_text())


def _independent(pr2_chain):
    from independent import IndependentArm

    return IndependentArm(pr2_arm_text(), BASE, TIP, pr2_chain.locations)


def test_certified_and_exact_at_the_bottleneck_against_independent_kinematics(validated_box,
                                                                           pr2_chain):
    """At the joint bottleneck's tick, for every joint: lambda_min (independent kinematics)
    stays >= lambda_0 on a fine grid of the certified radius on both sides, and reaches
    lambda_0 at the published exact margin, on its side."""
    s = validated_box
    ticks, _ = rosbags_ticks(REFERENCE)
    ex = s["exact_at_bottlenecks"]["joint_bottleneck_step"]
    q = np.array(ticks[ex["step"]][2])
    arm, lam0 = _independent(pr2_chain), s["lambda_0"]
    nv = 6 * len(pr2_chain.locations)
    checked = 0
    for j, row in enumerate(ex["joints"]):
        c = row["certified"]  # None: unbounded (lambda_min does not depend on this joint)
        assert not row["certified_above_exact"]
        if c is None:
            assert row["exact"] is None
            c = np.pi
        assert c >= 0
        d = np.linspace(-c, c, 201)
        qs = np.repeat(q[None], len(d), axis=0)
        qs[:, j] += d
        assert arm.lambda_min(qs, np.zeros((len(d), nv))).min() >= lam0
        for side, sign in (("exact_plus", 1.0), ("exact_minus", -1.0)):
            e = row[side]
            if e is None:
                continue
            assert c <= e
            qe = q.copy()
            qe[j] += sign * e
            lam = float(arm.lambda_min(qe[None], np.zeros((1, nv)))[0])
            assert lam == pytest.approx(lam0, abs=1e-8)
            checked += 1
    assert checked >= 2
    c = s["exact_over_trajectory"]["certified"]
    assert c["pairs_compared"] > 0 and c["above_exact"] == 0


def test_box_counts_and_first_unsafe_witness(validated_box, pr2_chain):
    """Every tick has one outcome; the first tick called unsafe has a witness within the
    stated box where the independent kinematics give lambda_min < lambda_0."""
    s = validated_box
    box = s["box"]
    assert box["stated"] and sum(box["outcome_counts"].values()) == s["ticks"]
    u = box["first_unsafe"]
    assert u is not None and box["outcome_counts"]["unsafe"] >= 1
    ticks, _ = rosbags_ticks(REFERENCE)
    q = np.array(ticks[u["tick"]][2])
    keys = list(pr2_chain.names) + [f"{a}/{x}" for a in pr2_chain.locations
                                    for x in ("tx", "ty", "tz", "rx", "ry", "rz")]
    delta = np.array([u["witness"].get(k, 0.0) for k in keys])
    assert set(u["witness"]) <= set(keys)
    w = np.array([0.1] * 7 + [0.02, 0.02, 0.02, 0.02, 0.02, 0.02] * len(pr2_chain.locations))
    assert np.all(np.abs(delta) <= w * (1 + 1e-12))
    lam = float(_independent(pr2_chain).lambda_min((q + delta[:7])[None], delta[None, 7:])[0])
    assert lam < s["lambda_0"] and lam == pytest.approx(u["lambda_min"], abs=1e-10)


def _rows_with(png, rgb, left=0.62) -> tuple[int, int]:
    """(pixels of exactly ``rgb`` in the plot area left of the legend, distinct rows they
    span)."""
    from PIL import Image

    with Image.open(png) as im:
        px = np.asarray(im.convert("RGB")).astype(int)
    hit = np.all(px[:, : int(px.shape[1] * left)] == rgb, axis=2)
    return int(hit.sum()), len(np.unique(np.nonzero(hit)[0]))


def test_three_margins_plot_shows_every_series(tmp_path):
    """A first-order estimate that shoots up to 730 rad beside a certified radius and an
    exact margin of a few 0.01 rad: on the log axis the certified curve (its own green) spans
    many pixel rows instead of lying flat at 0, the first-order curve is visible too, and the
    ticks inside D are shaded."""
    from singularity_monitor.offline.validate_plots import three_margins_plot

    t = np.linspace(0.0, 10.0, 60)
    exact = 0.05 + 0.04 * np.sin(t)
    cert = exact / 3
    first = np.where(np.abs(t - 5) < 0.3, 730.0, exact * 1.2)
    inside = (t > 7) & (t < 7.6)
    for v in (exact, cert, first):
        v[inside] = 0.0
    png = tmp_path / "three.png"
    three_margins_plot(png, t, {"j1": (first, cert, exact, "rad")}, {"j1": 0.01}, inside)
    green, green_rows = _rows_with(png, (44, 160, 44))
    orange, _ = _rows_with(png, (255, 127, 14))
    assert green > 100 and green_rows > 40, (green, green_rows)
    assert orange > 50
    d, _ = _rows_with(png, (249, 227, 227))  # D's red at alpha 0.13 on white: the shading
    assert d > 1000


def test_offset_runs_are_told_apart(tmp_path):
    """Offsets that move λmin by 1e-6 (curves that coincide at the line width): each run keeps
    its own visible pixels, in the panel of λmin minus the nominal λmin."""
    import argparse

    from singularity_monitor.commands.common import build_model
    from singularity_monitor.offline.validate_plots import offset_plot

    model = build_model(argparse.Namespace(urdf=None, base=None, tip=None, lambda0=None,
                                           reference="spatial", rows="full", locations="none"))
    t = np.linspace(0.0, 5.0, 200)
    nominal = 0.02 + 0.005 * np.cos(t)
    runs = {f"{f:g} × bound": nominal - f * 1e-6 * (1 + 0.2 * np.sin(t))
            for f in (0.5, 0.9, 1.1, 2.0)}
    png = tmp_path / "offsets.png"
    offset_plot(png, t, nominal, runs, 0.01, "offsets", model)
    for rgb in ((31, 119, 180), (255, 127, 14), (148, 103, 189), (140, 86, 75)):
        n, rows = _rows_with(png, rgb, left=0.72)
        assert n > 300 and rows > 20, (rgb, n, rows)
