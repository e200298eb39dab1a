"""URDF loading: every refusal is a UrdfError with one line naming the problem, never another
exception; entity tricks are refused before anything is expanded."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import pace
import pytest
from robots import GEN_BASE, GEN_TIP, generated_urdf, random_configurations, serial_urdf

from singularity_monitor.core import kinematics
from singularity_monitor.core.urdf import MAX_URDF_BYTES, UrdfError, load_urdf, parse_urdf

ARM = serial_urdf([("revolute", "0 0 0.1", "0 0 0", "0 0 1"),
                   ("revolute", "0 0 0.2", "0 0 0", "0 1 0")], name="two")

BILLION_LAUGHS = textwrap.dedent("""\
    <?xml version="1.0"?>
    <!DOCTYPE lolz [
     <!ENTITY lol "lol">
     <!ENTITY lol1 "&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;&lol;">
     <!ENTITY lol2 "&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;&lol1;">
     <!ENTITY lol3 "&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;&lol2;">
     <!ENTITY lol4 "&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;&lol3;">
     <!ENTITY lol5 "&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;&lol4;">
     <!ENTITY lol6 "&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;&lol5;">
     <!ENTITY lol7 "&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;&lol6;">
     <!ENTITY lol8 "&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;&lol7;">
     <!ENTITY lol9 "&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;&lol8;">
    ]>
    <robot name="&lol9;"><link name="a"/></robot>
    """)


def _joint(name, jtype, parent, child, extra=""):
    return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/>'
            f'<child link="{child}"/>{extra}</joint>')


LIMIT = '<limit lower="-1" upper="1" effort="1" velocity="1"/>'


def _robot(*joints, links=("a", "b", "c")):
    body = "".join(f'<link name="{name}"/>' for name in links) + "".join(joints)
    return f'<robot name="r">{body}</robot>'


def refusal(text, base="a", tip="c"):
    """The UrdfError raised by parsing text and extracting base -> tip."""
    with pytest.raises(UrdfError) as info:
        load_urdf(text).chain(base, tip)
    message = str(info.value)
    assert "\n" not in message and message
    return message.lower()


@pytest.mark.parametrize("text, words", [
    ("<robot><link name='a'></robot>", ["not well-formed"]),
    ('<robot name="r"><link name="&undefined;"/></robot>', ["not well-formed", "entity"]),
    ('<?xml version="1.0"?><!DOCTYPE robot><robot name="r"/>', ["doctype"]),
    ('<!DOCTYPE robot [<!ENTITY x "y">]><robot name="&x;"/>', ["doctype"]),
    ('<!DOCTYPE robot [<!ENTITY x SYSTEM "file:///etc/passwd">]><robot name="&x;"/>', ["doctype"]),
    (BILLION_LAUGHS, ["doctype"]),
    ("<model name='r'/>", ["root element", "<model>"]),
    ("   ", ["empty"]),
])
def test_xml_level_refusals(text, words):
    with pytest.raises(UrdfError) as info:
        parse_urdf(text)
    message = str(info.value).lower()
    assert "\n" not in message
    for word in words:
        assert word in message, message


def test_entity_bomb_is_refused_without_expansion_under_a_small_memory_budget():
    """Expanding the bomb needs ~3 GB; the child process may map at most 1 GB."""
    code = textwrap.dedent(f"""
        import resource, sys
        resource.setrlimit(resource.RLIMIT_AS, (1 << 30, 1 << 30))
        from singularity_monitor.core.urdf import UrdfError, parse_urdf
        try:
            parse_urdf({BILLION_LAUGHS!r})
        except UrdfError as exc:
            print("refused:", exc)
            sys.exit(0)
        sys.exit(3)
    """)
    env = {"PATH": "/usr/bin:/bin", "OPENBLAS_NUM_THREADS": "1",
           "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=pace.timeout(60), env=env)
    assert proc.returncode == 0, proc.stderr
    assert "DOCTYPE" in proc.stdout


def test_oversized_document_is_refused_as_text_and_as_file(tmp_path):
    big = _robot() + "<!--" + "x" * MAX_URDF_BYTES + "-->"
    with pytest.raises(UrdfError, match="limit"):
        parse_urdf(big)
    path = tmp_path / "big.urdf"
    path.write_text(big)
    with pytest.raises(UrdfError, match="limit"):
        load_urdf(path)


def test_missing_file_is_a_urdf_error(tmp_path):
    with pytest.raises(UrdfError, match="cannot read URDF"):
        load_urdf(tmp_path / "nope.urdf")
    with pytest.raises(UrdfError):
        load_urdf("")


@pytest.mark.parametrize("text, base, tip, words", [
    (ARM, "b", "nowhere", ["nowhere", "not in the urdf"]),
    (ARM, "nowhere", "tip", ["nowhere", "not in the urdf"]),
    (ARM, "tip", "b", ["no chain"]),
    (_robot(_joint("j1", "revolute", "a", "b", LIMIT), _joint("j2", "revolute", "a", "c", LIMIT)),
     "b", "c", ["no chain"]),
    (_robot(_joint("j1", "revolute", "a", "b", '<axis xyz="0 0 0"/>' + LIMIT),
            _joint("j2", "fixed", "b", "c")), "a", "c", ["j1", "zero axis"]),
    (_robot(_joint("j1", "revolute", "a", "b", '<axis xyz="0 0 1"/>' + LIMIT),
            _joint("j2", "revolute", "b", "c", '<mimic joint="j1"/>' + LIMIT)), "a", "c",
     ["j2", "mimic"]),
    (_robot(_joint("j1", "planar", "a", "b"), _joint("j2", "fixed", "b", "c")), "a", "c",
     ["j1", "planar"]),
    (_robot(_joint("j1", "floating", "a", "b"), _joint("j2", "fixed", "b", "c")), "a", "c",
     ["j1", "floating"]),
    (_robot(_joint("j1", "screw", "a", "b"), _joint("j2", "fixed", "b", "c")), "a", "c",
     ["j1", "unknown type"]),
    (_robot(_joint("j1", "revolute", "a", "b", '<origin xyz="0 zero 0"/>' + LIMIT),
            _joint("j2", "fixed", "b", "c")), "a", "c", ["j1", "origin xyz", "numbers"]),
    (_robot(_joint("j1", "revolute", "a", "b", '<origin xyz="0 0 0" rpy="nan 0 0"/>' + LIMIT)),
     "a", "b", ["j1", "rpy", "finite"]),
    (_robot(_joint("j1", "revolute", "a", "b", '<origin xyz="0 0"/>' + LIMIT)), "a", "b",
     ["j1", "3"]),
    (_robot(_joint("j1", "revolute", "a", "b"), _joint("j2", "fixed", "b", "c")), "a", "c",
     ["j1", "no <limit>"]),
    (_robot(_joint("j1", "prismatic", "a", "b", '<axis xyz="1 0 0"/>')), "a", "b",
     ["j1", "no <limit>"]),
    (_robot(_joint("j1", "revolute", "a", "b", '<limit lower="low" upper="1"/>')), "a", "b",
     ["j1", "lower", "not a number"]),
    (_robot(_joint("j1", "revolute", "a", "b", LIMIT), _joint("j1", "revolute", "b", "c", LIMIT)),
     "a", "c", ["j1", "twice"]),
    (_robot(_joint("j1", "revolute", "a", "c", LIMIT), _joint("j2", "revolute", "b", "c", LIMIT)),
     "a", "c", ["c", "child of two joints"]),
    (_robot(_joint("j1", "fixed", "a", "b"), _joint("j2", "fixed", "b", "c")), "a", "c",
     ["no moving joint"]),
    (_robot('<joint name="j1"><parent link="a"/><child link="b"/></joint>'), "a", "b",
     ["name or type"]),
    (_robot('<joint name="j1" type="fixed"><parent link="a"/></joint>'), "a", "b",
     ["j1", "child link"]),
])
def test_chain_level_refusals(text, base, tip, words):
    message = refusal(text, base, tip)
    for word in words:
        assert word.lower() in message, message


def test_mimic_and_planar_joints_off_the_chain_are_fine():
    text = _robot(_joint("j1", "revolute", "a", "b", '<axis xyz="0 0 1"/>' + LIMIT),
                  _joint("j2", "revolute", "a", "c", '<mimic joint="j1"/>' + LIMIT),
                  _joint("j3", "planar", "a", "d"), links=("a", "b", "c", "d"))
    chain = load_urdf(text).chain("a", "b")
    assert chain.names == ["j1"]


def test_non_unit_axes_are_normalised():
    skew = load_urdf(generated_urdf()).chain(GEN_BASE, GEN_TIP)
    unit = load_urdf(generated_urdf(unit_axes=True)).chain(GEN_BASE, GEN_TIP)
    np.testing.assert_allclose(skew.twists, unit.twists, atol=1e-15)
    for q in random_configurations(skew, np.random.default_rng(4), 5):
        np.testing.assert_allclose(kinematics.forward(skew, q)[2], kinematics.forward(unit, q)[2],
                                   atol=1e-14)
        np.testing.assert_allclose(kinematics.jacobian(skew, q), kinematics.jacobian(unit, q),
                                   atol=1e-14)


def test_chain_metadata_of_the_generated_chain():
    chain = load_urdf(generated_urdf()).chain(GEN_BASE, GEN_TIP)
    assert chain.names == ["g_j1", "g_j2", "g_j3", "g_j4", "g_j5", "g_j6", "g_j7"]
    assert list(chain.is_prismatic) == [False, True, False, False, False, True, False]
    assert chain.joints[3].type == "continuous" and not chain.joints[3].limited
    assert np.isinf(chain.lower[3]) and chain.joints[0].limited
    assert chain.lower[1] == -0.4 and chain.upper[1] == 0.4
    assert chain.locations == ["base"] + chain.names
    with pytest.raises(ValueError, match="unknown location"):
        chain.location_index("g_branch_nope")


def test_accepts_bytes_path_and_string(tmp_path):
    path = tmp_path / "arm.urdf"
    path.write_text(ARM)
    for source in (ARM, path, str(path)):
        assert load_urdf(source).chain("b", "tip").n == 2
    assert parse_urdf(ARM.encode()).name == "two"
