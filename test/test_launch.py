"""launch/monitor.launch.py, read with Python's ast (the launch packages are not installable
here as wheels): it parses, its Node runs an executable that setup.py installs, its default
params file exists and is installed, its remappings are the node's input topic names, its
default node name is the node's, and setup.py installs the launch file itself."""
from __future__ import annotations

import ast
import re

import pytest
from paths import REPO

from singularity_monitor.live.monitor_state import DEFAULT_NODE_NAME
from singularity_monitor.ros import monitor

pytestmark = pytest.mark.ros

LAUNCH = REPO / "launch" / "monitor.launch.py"


def _tree() -> ast.Module:
    return ast.parse(LAUNCH.read_text(encoding="utf-8"), filename=str(LAUNCH))


def _constants(tree: ast.Module) -> dict[str, object]:
    return {t.id: node.value.value for node in tree.body if isinstance(node, ast.Assign)
            and isinstance(node.value, ast.Constant) for t in node.targets
            if isinstance(t, ast.Name)}


def _value(node: ast.AST, constants: dict[str, object]):
    if isinstance(node, ast.Constant):
        return node.value
    if isinstance(node, ast.Name):
        return constants.get(node.id, node)
    return node


def _calls(tree: ast.Module, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call)
            and getattr(n.func, "id", getattr(n.func, "attr", None)) == name]


def _arguments(tree: ast.Module) -> dict[str, ast.AST]:
    out = {}
    for call in _calls(tree, "DeclareLaunchArgument"):
        kw = {k.arg: k.value for k in call.keywords}
        out[call.args[0].value] = kw.get("default_value")
    return out


def _console_scripts() -> set[str]:
    return set(re.findall(r'f"(\w+) = \{PACKAGE\}\.[\w.]+:\w+"', (REPO / "setup.py").read_text()))


def test_launch_file_parses_and_has_generate_launch_description():
    tree = _tree()
    assert any(isinstance(n, ast.FunctionDef) and n.name == "generate_launch_description"
               for n in tree.body)
    compile(tree, str(LAUNCH), "exec")


def test_node_runs_an_installed_executable_of_this_package():
    tree = _tree()
    constants = _constants(tree)
    nodes = _calls(tree, "Node")
    assert len(nodes) == 1
    kw = {k.arg: _value(k.value, constants) for k in nodes[0].keywords}
    assert kw["package"] == "singularity_monitor"
    assert kw["executable"] in _console_scripts()
    assert kw["executable"] == "monitor"


def test_remappings_are_the_node_inputs():
    tree = _tree()
    node = _calls(tree, "Node")[0]
    remaps = next(k.value for k in node.keywords if k.arg == "remappings")
    sources = [_value(pair.elts[0], {}) for pair in remaps.elts]
    assert sorted(sources) == sorted([monitor.JOINT_STATES_TOPIC, monitor.ROBOT_DESCRIPTION_TOPIC])
    args = _arguments(tree)
    for pair in remaps.elts:  # each target is a declared argument, defaulting to no remap
        target = pair.elts[1]
        assert target.func.id == "LaunchConfiguration"
        name = target.args[0].value
        assert name in args
    assert _value(args["joint_states"], {}) == monitor.JOINT_STATES_TOPIC
    assert _value(args["robot_description_topic"], {}) == monitor.ROBOT_DESCRIPTION_TOPIC


def test_defaults_name_existing_installed_files():
    tree = _tree()
    args = _arguments(tree)
    assert _value(args["node_name"], {}) == DEFAULT_NODE_NAME
    assert _value(args["urdf"], {}) == ""  # the robot_description topic by default
    # params_file: PathJoinSubstitution([FindPackageShare(PACKAGE), "config",
    # "monitor_template.yaml"]): the generic template, not the PR2's monitor.yaml
    join = args["params_file"]
    assert join.func.id == "PathJoinSubstitution"
    first, *parts = join.args[0].elts
    assert first.func.id == "FindPackageShare"
    rel = "/".join(p.value for p in parts)
    assert (REPO / rel).is_file(), rel
    assert rel == "config/monitor_template.yaml"
    setup = (REPO / "setup.py").read_text()
    assert 'glob("config/*.yaml")' in setup  # installed into share/<package>/config
    # every LaunchConfiguration used is declared
    used = {c.args[0].value for c in _calls(tree, "LaunchConfiguration")}
    assert used <= set(args), used - set(args)


def test_setup_installs_the_launch_file():
    setup = (REPO / "setup.py").read_text()
    assert 'glob("launch/*.launch.py")' in setup


def test_base_and_tip_link_arguments_override_the_params_file():
    """Before: the chain could only be set in a params file. Now base_link:= and tip_link:=
    (empty by default: the params file's), passed after the params file so they win."""
    tree = _tree()
    args = _arguments(tree)
    for link in ("base_link", "tip_link"):
        assert _value(args[link], {}) == ""
    src = LAUNCH.read_text(encoding="utf-8")
    monitor_def = next(n for n in tree.body
                       if isinstance(n, ast.FunctionDef) and n.name == "_monitor")
    body = ast.get_source_segment(src, monitor_def)
    assert 'LaunchConfiguration("base_link")' in body and 'LaunchConfiguration("tip_link")' in body
    assert "parameters.append({link: ParameterValue(value" in body
    assert body.index("params_file") < body.index("base_link")


def test_default_params_file_is_generic():
    """Before: the default was the PR2's monitor.yaml, whose base/tip and the paper's 0.1 rad /
    10 cm stated uncertainties leaked into every other arm. The template names no link and
    states no uncertainty, every declared parameter is in it, and it is what describe's
    renderer writes (one source of its comments)."""
    import yaml

    from singularity_monitor.commands.describe import template_text
    from singularity_monitor.live.monitor_config import MonitorConfig

    text = (REPO / "config" / "monitor_template.yaml").read_text(encoding="utf-8")
    assert text == template_text(), "stale: regenerate config/monitor_template.yaml from " \
        "singularity_monitor.commands.describe.template_text()"
    values = yaml.safe_load(text)["/**"]["ros__parameters"]
    assert set(values) == {s.name for s in MonitorConfig.specs()}
    config = MonitorConfig.from_values(values)
    assert config.values() == MonitorConfig().values()  # the declaration's defaults, all
    assert config.base_link == config.tip_link == ""
    assert config.joint_uncertainty == config.translation_uncertainty == 0.0
    assert "length_scale" in text and "reach" in text  # explained where a user reads it
