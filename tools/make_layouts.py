"""Write the monitor's display files into config/ from one list (ROWS below) and the node's own
names, so a new topic or status is added here once and every file follows:

  config/plotjuggler_monitor.xml     PlotJuggler layout (JointState elements plotted by name)
  config/foxglove_monitor.json       Foxglove layout (JointState arrays plotted by index)
  config/diagnostic_aggregator.yaml  diagnostic_aggregator analyzers for the five statuses

The layouts lead with what is guaranteed: each margin plot of the first-order estimate
(position, eq. 9 and 14: not a guarantee) sits beside the certified radius of the same elements
(effort, docs/certified.md), and the uncertainty box's certified scale s and outcome (~/scalars)
sit beside lambda_min.

Topic names come from singularity_monitor.ros.monitor, status names from
singularity_monitor.live.diagnostics, the element and scalar names (joints, <after>/<axis>,
the tick fields) from the monitor's own state built for the package's default arm (PR2 left arm,
config/monitor.yaml). For another arm, another node name or a namespace (the launch file's
node_name and namespace), run this with --params (a params file, e.g. describe's) or --urdf,
--base, --tip, and --node-name / --namespace and --out.

  python tools/make_layouts.py                       # regenerate config/ (the tests check it)
  python tools/make_layouts.py --params my_arm.yaml --namespace /left --out my_layouts
  python tools/make_layouts.py --urdf arm.urdf --base base_link --tip tool0 --out my_layouts
  python tools/make_layouts.py --params config/pr2_both_arms.yaml --out pr2_layouts

A params file with ``chains: [left, right]`` (several chains in one monitor, docs/monitor.md)
gives one PlotJuggler tab and one Foxglove column per chain on ``~/<chain>/...``, and the
aggregator expects every chain's statuses (``<node>: <chain> <task>``).
"""
from __future__ import annotations

import argparse
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path
from xml.sax.saxutils import quoteattr

import yaml

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from singularity_monitor import resources  # noqa: E402
from singularity_monitor.errors import ConfigError  # noqa: E402
from singularity_monitor.live import diagnostics  # noqa: E402
from singularity_monitor.live.chains import chain_configs_from_params, status_task  # noqa: E402
from singularity_monitor.live.monitor_state import DEFAULT_NODE_NAME, MonitorConfig, MonitorState  # noqa: E402
from singularity_monitor.ros import monitor  # noqa: E402
from singularity_monitor.ros.chain_outputs import chain_topic  # noqa: E402

FILES = {"plotjuggler": "plotjuggler_monitor.xml", "foxglove": "foxglove_monitor.json",
         "aggregator": "diagnostic_aggregator.yaml"}

#: (plot title, topic, field, which elements): elements "joints" / "translations" /
#: "rotations" of a JointState topic, a tick field's name of ~/scalars ("scalar:<name>"), or
#: None for a scalar message's field. Each row's plots are side by side: the certified radius
#: (guaranteed) beside the first-order estimate of the same elements.
ROWS = [
    [("lambda_min of J J^T (mixed units)", monitor.LAMBDA_MIN_TOPIC, "data", None),
     ("uncertainty box: certified scale s (>= 1: the stated box is certified)",
      monitor.SCALARS_TOPIC, "position", "scalar:certified_scale"),
     ("uncertainty box outcome (0 certified, 1 not certified, 2 unsafe: inside D)",
      monitor.SCALARS_TOPIC, "position", "scalar:box_outcome")],
    [("joint certified radius, guaranteed [rad; m for prismatic]", monitor.JOINT_MARGINS_TOPIC,
      "effort", "joints"),
     ("joint margins, first-order estimate (eq. 9, not a guarantee)", monitor.JOINT_MARGINS_TOPIC,
      "position", "joints")],
    [("geometry certified radius, translations, guaranteed [m]", monitor.GEOMETRY_MARGINS_TOPIC,
      "effort", "translations"),
     ("geometry margins, translations, first-order estimate (eq. 14) [m]",
      monitor.GEOMETRY_MARGINS_TOPIC, "position", "translations")],
    [("geometry certified radius, rotations, guaranteed [rad]", monitor.GEOMETRY_MARGINS_TOPIC,
      "effort", "rotations"),
     ("geometry margins, rotations, first-order estimate (eq. 14) [rad]",
      monitor.GEOMETRY_MARGINS_TOPIC, "position", "rotations")],
    [("dlambda/dtheta", monitor.JOINT_MARGINS_TOPIC, "velocity", "joints")],
]
PLOTS = [plot for row in ROWS for plot in row]
#: the statuses the node publishes on /diagnostics: "<node name>: <task>".
TASKS = [diagnostics.LAMBDA_MIN, diagnostics.JOINT_MARGINS, diagnostics.GEOMETRY_MARGINS,
         diagnostics.UNCERTAINTY_BOX, diagnostics.INPUTS]
HEADER_STAMPED = {monitor.JOINT_MARGINS_TOPIC, monitor.GEOMETRY_MARGINS_TOPIC,
                  monitor.SCALARS_TOPIC}
COLORS = ["#1f77b4", "#d62728", "#1ac938", "#ff7f0e", "#f14cc1", "#9467bd", "#17becf",
          "#bcbd22"]


@dataclass(frozen=True)
class Names:
    """What the layouts name: the node (name, namespace), the chain ("" for the one-chain
    node) and its elements and scalars."""

    elements: dict[str, list[str]]
    node: str = DEFAULT_NODE_NAME
    namespace: str = ""
    chain: str = ""

    def resolve(self, topic: str) -> str:
        """A node-relative (~/x: the chain's ~/<chain>/x) or relative name as ROS resolves it
        for this node."""
        ns = "/" + self.namespace.strip("/") if self.namespace.strip("/") else ""
        if topic.startswith("~/"):
            return f"{ns}/{self.node}/{chain_topic(self.chain, topic)[2:]}"
        return topic if topic.startswith("/") else f"{ns}/{topic}"


def resolve(topic: str, node: str = DEFAULT_NODE_NAME, namespace: str = "") -> str:
    """A node-relative name as ROS resolves it for ``node`` in ``namespace``."""
    return Names({}, node, namespace).resolve(topic)


def _params(path: Path) -> dict:
    """The ros__parameters of a params file (the first node entry: /** or the node's name)."""
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
        entry = next(iter(doc.values()))["ros__parameters"]
    except OSError as exc:
        _fail(f"{path}: {exc.strerror}")
    except (yaml.YAMLError, AttributeError, StopIteration, KeyError, TypeError):
        _fail(f"{path}: not a params file (node: ros__parameters: ...)")
    return entry


def elements(urdf: Path | None = None, base: str | None = None, tip: str | None = None,
             params_file: Path | None = None) -> dict[str, list[str]]:
    """The element names the node puts in its JointState outputs (joints, virtual joints) and
    the tick fields of ~/scalars, from the node's own state (the first chain of a params file
    with ``chains``)."""
    return next(iter(chain_elements(urdf, base, tip, params_file).values()))


def chain_elements(urdf: Path | None = None, base: str | None = None, tip: str | None = None,
                   params_file: Path | None = None) -> dict[str, dict[str, list[str]]]:
    """:func:`elements` of every chain of the params file, by chain name ("" for a file
    without ``chains``), each chain's configuration by the node's own rule
    (live/chains.py); --base/--tip apply to a one-chain file only."""
    params = _params(params_file or resources.config_file("monitor.yaml"))
    try:
        configs = chain_configs_from_params(params)
    except (ConfigError, ValueError) as exc:
        _fail(str(exc))
    if base or tip:
        if "" not in configs:
            _fail("--base/--tip pick the chain of a one-chain params file; this one has chains "
                  f"({', '.join(configs)})")
        values = dict(configs[""].values(), **{k: v for k, v in (("base_link", base),
                                                                 ("tip_link", tip)) if v})
        try:
            configs = {"": MonitorConfig.from_values(values)}
        except (ConfigError, ValueError) as exc:
            _fail(str(exc))
    text = params.get("robot_description") or None
    return {name: _config_elements(config, urdf, text, name) for name, config in configs.items()}


def _config_elements(config: MonitorConfig, urdf: Path | None, text: str | None, chain: str
                     ) -> dict[str, list[str]]:
    from singularity_monitor.core.urdf import UrdfError, read_urdf_file

    state = MonitorState(config.with_values(robot_description=""))
    if urdf is not None or text is None:
        try:
            text = read_urdf_file(str(urdf or resources.pr2_urdf())).decode("utf-8")
        except (UrdfError, UnicodeDecodeError) as exc:
            _fail(str(exc))
    error = state.set_robot_description(text)
    if state.model is None:
        _fail(f"chain {chain!r}: {error}" if chain else str(error))
    virtual = list(state.model.virtual_keys)
    return {"joints": list(state.model.joint_names), "virtual": virtual,
            "translations": [v for v in virtual if v.rsplit("/", 1)[1].startswith("t")],
            "rotations": [v for v in virtual if v.rsplit("/", 1)[1].startswith("r")],
            "scalars": [f.name for f in state.model.tick_fields]}


def _fail(message: str) -> None:
    """Bad input: one line on stderr, exit 2."""
    print(f"make_layouts: error: {message}", file=sys.stderr)
    raise SystemExit(2)


def _curves(names: Names, topic: str, field: str, which: str | None):
    """[(label, PlotJuggler curve, Foxglove path)] of one plot."""
    full = names.resolve(topic)
    if which is None:
        return [(field, f"{full}/{field}", f"{full}.{field}")]
    if which.startswith("scalar:"):
        order, chosen = names.elements["scalars"], [which.split(":", 1)[1]]
        chosen = [n for n in chosen if n in order]  # a model without the box has no scale
    else:
        order = names.elements["joints" if which == "joints" else "virtual"]
        chosen = names.elements[which]
    index = {n: k for k, n in enumerate(order)}
    return [(n, f"{full}/{n}/{field}", f"{full}.{field}[{index[n]}]") for n in chosen]


def rows(names: Names):
    """Per row, per plot: (title, topic, [(label, PlotJuggler curve, Foxglove path)])."""
    for row in ROWS:
        yield [(title, topic, _curves(names, topic, field, which))
               for title, topic, field, which in row]


def _sizes(count: int) -> str:
    return ";".join([f"{1 / count:.6f}"] * count)


def plotjuggler(chains: Names | list[Names]) -> str:
    """The PlotJuggler layout: one tab per chain."""
    chains = chains if isinstance(chains, list) else [chains]
    lines = ["<?xml version='1.0' encoding='UTF-8'?>",
             "<!-- Generated by tools/make_layouts.py: edit ROWS there, not this file. -->",
             "<root>", ' <tabbed_widget name="Main Window" parent="main_window">']
    for names in chains:
        lines += _plotjuggler_tab(names)
    lines += [' <currentTabIndex index="0"/>', " </tabbed_widget>",
              " <use_relative_time_offset enabled=\"1\"/>", " <Plugins>",
              '  <plugin ID="ROS2 Topic Subscriber">', "   <selected_topics>"]
    topics = sorted({names.resolve(plot[1]) for names in chains for plot in PLOTS}
                    | {chains[0].resolve(monitor.DIAGNOSTICS_TOPIC)})
    lines += [f"    <topic name={quoteattr(t)}/>" for t in topics]
    lines += ["   </selected_topics>", "  </plugin>", " </Plugins>",
              ' <previouslyLoaded_Streamer name="ROS2 Topic Subscriber"/>', "</root>", ""]
    return "\n".join(lines)


def _plotjuggler_tab(names: Names) -> list[str]:
    layout = list(rows(names))
    tab = "singularity_monitor" + (f" {names.chain}" if names.chain else "")
    lines = [f' <Tab containers="1" tab_name={quoteattr(tab)}>', "  <Container>",
             f'   <DockSplitter orientation="-" count="{len(layout)}" '
             f'sizes="{_sizes(len(layout))}">']
    for row in layout:
        lines.append(f'    <DockSplitter orientation="|" count="{len(row)}" '
                     f'sizes="{_sizes(len(row))}">')
        for title, _, curves in row:
            lines += [f"     <DockArea name={quoteattr(title)}>",
                      '      <plot mode="TimeSeries" style="Lines" flip_x="false" '
                      'flip_y="false">', "       <limitY/>"]
            lines += [f"       <curve name={quoteattr(curve)} "
                      f"color=\"{COLORS[k % len(COLORS)]}\"/>"
                      for k, (_, curve, _) in enumerate(curves)]
            lines += ["      </plot>", "     </DockArea>"]
        lines.append("    </DockSplitter>")
    return lines + ["   </DockSplitter>", "  </Container>", " </Tab>"]


def foxglove(chains: Names | list[Names]) -> str:
    """The Foxglove layout: per chain a column of plot rows (side by side), above the
    diagnostics."""
    chains = chains if isinstance(chains, list) else [chains]
    config: dict[str, object] = {}
    columns = [_foxglove_rows(names, config, f"sm{c}_" if len(chains) > 1 else "sm")
               for c, names in enumerate(chains)]
    config["DiagnosticSummary!sm"] = {
        "topicToRender": chains[0].resolve(monitor.DIAGNOSTICS_TOPIC),
        "minLevel": 0, "pinnedIds": [], "hardwareIdFilter": ""}
    if len(columns) == 1:  # the rows in a column above the diagnostics
        layout = _nest(columns[0] + ["DiagnosticSummary!sm"], "column")
    else:  # each chain's rows in a column, the chains side by side, above the diagnostics
        chains_row = _nest([_nest(rows_, "column") for rows_ in columns], "row")
        layout = _nest([chains_row, "DiagnosticSummary!sm"], "column")
    doc = {"configById": config, "globalVariables": {}, "userNodes": {},
           "playbackConfig": {"speed": 1}, "layout": layout}
    return json.dumps(doc, indent=2) + "\n"


def _nest(parts: list[object], direction: str) -> object:
    """Foxglove's binary split tree of ``parts`` in order along ``direction``."""
    layout = parts[-1]
    for part in reversed(parts[:-1]):
        layout = {"first": part, "second": layout, "direction": direction}
    return layout


def _foxglove_rows(names: Names, config: dict[str, object], prefix: str) -> list[object]:
    """One chain's plots into ``config``; the layout of each row (its plots side by side)."""
    row_layouts: list[object] = []
    k = 0
    for row in rows(names):
        panels = []
        for title, topic, curves in row:
            panel = f"Plot!{prefix}{k}"
            k += 1
            method = "headerStamp" if topic in HEADER_STAMPED else "receiveTime"
            config[panel] = {
                "title": f"{names.chain}: {title}" if names.chain else title,
                "paths": [{"value": path, "label": label, "enabled": True,
                           "timestampMethod": method} for label, _, path in curves],
                "showXAxisLabels": True, "showYAxisLabels": True, "showLegend": True,
                "legendDisplay": "left", "isSynced": True, "xAxisVal": "timestamp"}
            panels.append(panel)
        row_layout: object = panels[-1]
        for panel in reversed(panels[:-1]):  # side by side: certified | first-order
            row_layout = {"first": panel, "second": row_layout, "direction": "row"}
        row_layouts.append(row_layout)
    return row_layouts


def aggregator(node: str = DEFAULT_NODE_NAME, chains: tuple[str, ...] = ("",)) -> str:
    statuses = [diagnostics.status_name(node, status_task(chain, task))
                for chain in chains for task in TASKS]
    doc = {"analyzers": {"ros__parameters": {"path": "Aggregation", node: {
        "type": "diagnostic_aggregator/GenericAnalyzer",
        "path": "Singularity monitor",
        "expected": statuses,
        "remove_prefix": [node],
        "timeout": 5.0}}}}
    head = ("# diagnostic_aggregator analyzers for the singularity monitor's statuses.\n"
            "# ros2 run diagnostic_aggregator aggregator_node --ros-args --params-file "
            "diagnostic_aggregator.yaml\n"
            "# Generated by tools/make_layouts.py (status names from the node's code); for a\n"
            "# node not named " + node + ": tools/make_layouts.py --node-name NAME.\n")
    return head + yaml.safe_dump(doc, sort_keys=False, width=100)


def render(names: Names | dict[str, list[str]] | list[Names]) -> dict[str, str]:
    """Every file's text, for one chain or a list of chains of one node."""
    chains = names if isinstance(names, list) else [
        names if isinstance(names, Names) else Names(names)]
    return {FILES["plotjuggler"]: plotjuggler(chains), FILES["foxglove"]: foxglove(chains),
            FILES["aggregator"]: aggregator(chains[0].node, tuple(c.chain for c in chains))}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--params", type=Path, metavar="FILE",
                        help="the monitor's params file (base_link, tip_link, locations, and "
                        "its robot_description if set; default: config/monitor.yaml)")
    parser.add_argument("--urdf", type=Path, help="URDF or xacro file (default: the params "
                        "file's robot_description, else the package's PR2 left arm)")
    parser.add_argument("--base", help="chain base link (default: the params file's)")
    parser.add_argument("--tip", help="chain tip link (default: the params file's)")
    parser.add_argument("--node-name", default=DEFAULT_NODE_NAME,
                        help=f"the monitor node's name (default {DEFAULT_NODE_NAME}; the launch "
                        "file's node_name)")
    parser.add_argument("--namespace", default="",
                        help="the monitor node's namespace (default: none; the launch file's "
                        "namespace)")
    parser.add_argument("--out", type=Path, default=REPO / "config", help="output directory")
    args = parser.parse_args(argv)
    if not re.fullmatch(r"[A-Za-z][A-Za-z0-9_]*", args.node_name):
        _fail(f"--node-name {args.node_name!r} is not a ROS node name")
    if args.namespace and not re.fullmatch(r"/?[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*/?",
                                           args.namespace):
        _fail(f"--namespace {args.namespace!r} is not a ROS namespace")
    names = [Names(found, args.node_name, args.namespace, chain) for chain, found in
             chain_elements(args.urdf, args.base, args.tip, args.params).items()]
    args.out.mkdir(parents=True, exist_ok=True)
    for name, text in render(names).items():
        (args.out / name).write_text(text, encoding="utf-8")
        print(args.out / name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
