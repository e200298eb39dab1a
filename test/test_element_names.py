"""Joint names that are hard for the outputs (issue 16, "Names"): names holding ``,``, ``"``, a
newline or any UTF-8 round-trip through margins.csv (RFC 4180 quoting, read back with Python's
``csv`` module) and margins.parquet (pyarrow); a joint whose name is also the key of another
element (``base/rz``, ``j1/tx``) or of a diagnostics value (``lambda_min``) is refused in one
line, since every output is keyed by element.

The expected column names are written out here from the joint names (never taken from the
package); the bags are real MCAP files (test/fast_bags.py), read back by csv and pyarrow.
"""
from __future__ import annotations

import csv
import json
from xml.sax.saxutils import quoteattr

import pytest
from cli_checks import one_line
from fast_bags import joint_states_bag, smooth_q

from singularity_monitor.commands.main import main

#: hard names: a comma, a quote, a newline (written as &#10; in the URDF: XML turns a literal
#: newline in an attribute into a space), a CR, non-ASCII letters, an emoji, a slash
HARD = ["sh,oulder", 'el"bow', "wr\nist", "ro\rll", "Gelenk-ü-ß", "関節", "🦾", "a/b"]


def _attr(name: str) -> str:
    return quoteattr(name, {"\n": "&#10;", "\r": "&#13;"})


def chain_urdf(joint_names: list[str]) -> str:
    links = ["base"] + [f"l{i}" for i in range(1, len(joint_names))] + ["tip"]
    joints = "".join(
        f'<joint name={_attr(name)} type="revolute"><parent link="{links[i]}"/>'
        f'<child link="{links[i + 1]}"/><origin xyz="0.02 0.01 0.1" rpy="0.2 0.1 0"/>'
        f'<axis xyz="{("0 0 1", "0 1 0", "1 0 0")[i % 3]}"/>'
        f'<limit lower="-3" upper="3" velocity="1"/></joint>'
        for i, name in enumerate(joint_names))
    return ('<robot name="names">' + "".join(f'<link name="{ln}"/>' for ln in links)
            + joints + "</robot>")


def _bag(tmp_path, names):
    return joint_states_bag(tmp_path / "bag", chain_urdf(names), names, 30, smooth_q(len(names)))


def _replay(bag, out, *extra) -> int:
    return main(["replay", str(bag), "--base", "base", "--tip", "tip", "--out", str(out),
                 "--no-plots", *extra])


def _expected_element_columns(names: list[str]) -> list[str]:
    virtual = [f"{loc}/{ax}" for loc in ["base"] + names for ax in
               ("tx", "ty", "tz", "rx", "ry", "rz")]
    return [f"margin/{n}" for n in names] + [f"margin/{v}" for v in virtual]


def test_margins_csv_header_is_quoted_and_reads_back(tmp_path):
    """Before: the header was joined with ',' unquoted: 'sh,oulder' split into two columns
    and the newline started a new row."""
    assert _replay(_bag(tmp_path, HARD), tmp_path / "out", "--csv") == 0
    with open(tmp_path / "out" / "margins.csv", newline="", encoding="utf-8") as fh:
        rows = list(csv.reader(fh))
    header, body = rows[0], rows[1:]
    assert len(body) == 30 and all(len(r) == len(header) for r in body)
    assert len(set(header)) == len(header)
    assert set(_expected_element_columns(HARD)) <= set(header)
    for name in HARD:
        assert f"dlambda/{name}" in header and f"certified/{name}" in header


def test_margins_parquet_columns_round_trip_any_utf8_name(tmp_path):
    import pyarrow.parquet as pq

    assert _replay(_bag(tmp_path, HARD), tmp_path / "out") == 0
    table = pq.read_table(tmp_path / "out" / "margins.parquet")
    assert table.num_rows == 30
    assert len(set(table.column_names)) == len(table.column_names)
    assert set(_expected_element_columns(HARD)) <= set(table.column_names)
    assert table.column(f"margin/{HARD[0]}").length() == 30


@pytest.mark.parametrize("names, words", [
    (["base/rz", "j2", "j3"], ["'base/rz'", "location 'base'"]),
    (["j1", "j1/tx", "j3"], ["'j1/tx'", "location 'j1'"]),
    (["j1", "lambda_min", "j3"], ["'lambda_min'", "rename"]),
    (["j1", "dlambda/j1", "j3"], ["'dlambda/j1'", "rename"]),
])
def test_a_joint_named_like_another_key_is_refused(tmp_path, capfd, names, words):
    """Before: margins.parquet got two columns 'margin/base/rz' (pyarrow: "Multiple matches
    for FieldRef"), analyze --json listed the key twice."""
    bag = _bag(tmp_path, names)
    one_line(_replay(bag, tmp_path / "out"), capfd.readouterr().err, *words)
    assert not (tmp_path / "out" / "margins.parquet").exists()
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(chain_urdf(names), encoding="utf-8")
    code = main(["analyze", "--urdf", str(urdf), "--base", "base", "--tip", "tip",
                 "--positions", "0.3,0.2,0.5", "--json"])
    one_line(code, capfd.readouterr().err, *words)


def test_leaving_the_colliding_location_out_is_accepted(tmp_path, capfd):
    """'base/rz' collides only with the base location's rz: without it the keys are unique."""
    urdf = tmp_path / "robot.urdf"
    urdf.write_text(chain_urdf(["base/rz", "j2", "j3"]), encoding="utf-8")
    code = main(["analyze", "--urdf", str(urdf), "--base", "base", "--tip", "tip",
                 "--positions", "0.3,0.2,0.5", "--locations", "j2", "--json"])
    out = capfd.readouterr().out
    assert code == 0

    def no_twice(pairs):
        keys = [k for k, _ in pairs]
        assert len(keys) == len(set(keys)), keys
        return dict(pairs)

    doc = json.loads(out, object_pairs_hook=no_twice)
    assert [j["name"] for j in doc["joints"]] == ["base/rz", "j2", "j3"]
