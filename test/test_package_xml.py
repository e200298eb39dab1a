"""package.xml against the code and the docs: every ROS package the code or the launch file
imports is declared (found by reading every import with ast, a ROS package being one the
ament index of this environment knows), every key declared is one that docs/install.md lists
as checked against rosdistro, and requirements-jazzy.txt pins the same versions as
constraints.txt."""
from __future__ import annotations

import ast
import re
import xml.etree.ElementTree as ET

from ament_index_python.packages import get_packages_with_prefixes
from paths import REPO

PACKAGE = "singularity_monitor"


def _declared() -> dict[str, set[str]]:
    root = ET.parse(REPO / "package.xml").getroot()
    out: dict[str, set[str]] = {}
    for el in root:
        if el.tag.endswith("depend"):
            out.setdefault(el.tag, set()).add(el.text.strip())
    return out


def _imports(path) -> set[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            names.add(node.module.split(".")[0])
    return names


def test_every_imported_ros_package_is_declared():
    ros_packages = set(get_packages_with_prefixes()) - {PACKAGE}
    assert {"rclpy", "std_msgs"} <= ros_packages  # the index is the wheels' (conftest)
    imported = set()
    for path in (REPO / PACKAGE).rglob("*.py"):
        imported |= _imports(path)
    needed = imported & ros_packages
    assert "rcl_interfaces" in needed
    # the launch file: every import is a ROS package (launch, launch_ros), and it runs xacro
    launch = REPO / "launch" / "monitor.launch.py"
    needed |= _imports(launch)
    if '"xacro ' in launch.read_text():
        needed.add("xacro")
    # message definitions read from share/ at run time (bags): builtin_interfaces' Time
    needed.add("builtin_interfaces")
    missing = needed - _declared()["exec_depend"]
    assert not missing, f"package.xml lacks exec_depend {sorted(missing)}"


def test_every_declared_key_was_checked_in_docs():
    text = (REPO / "docs" / "install.md").read_text()
    section = text.split("### rosdep keys", 1)[1].split("\n## ", 1)[0]
    table = [line for line in section.splitlines() if line.startswith("| `")]
    checked = {key for line in table for key in re.findall(r"`([\w-]+)`", line.split("|")[1])}
    declared = set().union(*_declared().values())
    assert declared == checked, (declared - checked, checked - declared)


def test_jazzy_requirements_match_the_pins():
    pins = dict(re.findall(r"^([\w.-]+)==([^\s;]+)$", (REPO / "constraints.txt").read_text(),
                           re.M))
    jazzy = re.findall(r"^([\w.-]+)==(\S+)$", (REPO / "requirements-jazzy.txt").read_text(), re.M)
    assert jazzy
    for name, version in jazzy:
        assert pins.get(name) == version, name
    # nothing apt provides on Jazzy goes into the venv (numpy 2 would break ROS's messages)
    assert not {n.lower() for n, _ in jazzy} & {"numpy", "scipy", "matplotlib", "pyyaml"}


# -- the runtime dependencies are complete, on both documented paths (issue 20) -------------

#: package.xml's apt keys for Python packages -> the distribution each provides
APT_PYTHON = {"python3-numpy": "numpy", "python3-scipy": "scipy", "python3-yaml": "pyyaml",
              "python3-matplotlib": "matplotlib", "python3-numba": "numba",
              "python3-jinja2": "jinja2", "python3-joblib": "joblib",
              "python3-setuptools": "setuptools", "xacro": "xacro"}
#: only the tests, benchmarks and lint use these (requirements-dev.txt)
DEV_ONLY = ("pytest", "pinocchio", "example_robot_data", "yourdfpy", "roboticstoolbox",
            "colcon_core", "ruff", "mypy")
#: runtime dependencies imported only by the functions that use them, so that a command that
#: does not is not stopped by their absence (commands/dependencies.py names what to install)
IMPORTED_WHERE_USED = ("pyarrow", "dask", "distributed", "fsspec", "rosbags", "matplotlib")


def _norm(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def _requirements(name: str) -> set[str]:
    """The distributions a requirements file names for this Python (its -r includes followed;
    a line whose environment marker does not hold here, e.g. python_version < "3.12", is left
    out)."""
    from packaging.requirements import Requirement

    out = set()
    for line in (REPO / name).read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if line.startswith("-r "):
            out |= _requirements(line[3:].strip())
        elif line:
            req = Requirement(line)
            if req.marker is None or req.marker.evaluate():
                out.add(_norm(req.name))
    return out


def _third_party_imports() -> dict[str, str]:
    """Top-level module -> a file importing it, for every module outside the standard
    library and the package (module level and inside functions)."""
    import sys

    out = {}
    for path in sorted((REPO / PACKAGE).rglob("*.py")):
        for name in _imports(path) - set(sys.stdlib_module_names) - {PACKAGE, "__future__"}:
            out.setdefault(name, str(path.relative_to(REPO)))
    return out


def test_every_third_party_import_is_a_declared_runtime_dependency():
    from singularity_monitor.commands.dependencies import DEPENDENCIES, ROS_PACKAGES

    imported = _third_party_imports()
    unknown = {m: f for m, f in imported.items() if m not in DEPENDENCIES
               and m not in ROS_PACKAGES}
    assert not unknown, f"not in commands/dependencies.py's table: {unknown}"
    assert {"pyarrow", "rosbags", "distributed", "fsspec"} <= set(imported)
    runtime, jazzy = _requirements("requirements.txt"), _requirements("requirements-jazzy.txt")
    apt = {APT_PYTHON[k] for k in _declared()["exec_depend"] if k in APT_PYTHON}
    for module in imported.keys() & DEPENDENCIES.keys():
        pip_name, rosdep_key = DEPENDENCIES[module]
        assert _norm(pip_name.split("[")[0]) in runtime, f"{pip_name} not in requirements.txt"
        if rosdep_key:  # Jazzy: from apt, through rosdep
            assert rosdep_key in _declared()["exec_depend"], f"{rosdep_key} not in package.xml"
        else:  # Jazzy: pip, into the venv
            assert _norm(pip_name.split("[")[0]) in jazzy, \
                f"{pip_name} not in requirements-jazzy.txt"
        assert rosdep_key is None or APT_PYTHON[rosdep_key] in apt
    assert not _requirements("requirements.txt") & {_norm(n) for n in
                                                    ("pytest", "pin", "ruff", "mypy")}


def test_the_jazzy_pip_install_adds_nothing_unpinned():
    """Every dependency of what requirements-jazzy.txt installs (this Python's markers, the
    extras it asks for) is in that file or an apt package package.xml names."""
    import importlib.metadata as md

    from packaging.markers import default_environment
    from packaging.requirements import Requirement

    listed = _requirements("requirements-jazzy.txt")
    apt = {APT_PYTHON[k] for k in set().union(*_declared().values()) if k in APT_PYTHON}
    unpinned = {}
    for dist in sorted(listed):
        for text in md.distribution(dist).requires or []:
            req = Requirement(text)
            if req.marker is not None and not req.marker.evaluate(
                    dict(default_environment(), extra="")):
                continue
            if _norm(req.name) not in listed | apt:
                unpinned[req.name] = dist
    assert not unpinned, f"pulled in but not pinned in requirements-jazzy.txt: {unpinned}"


def test_every_module_imports_without_the_dev_tools():
    """Every module of the package imports with the test, bench and lint tools blocked, and
    without the runtime dependencies that only some commands use."""
    import subprocess
    import sys

    import pace

    script = (f"import pkgutil, importlib, sys\n"
              f"for name in {DEV_ONLY + IMPORTED_WHERE_USED!r}: sys.modules[name] = None\n"
              f"import {PACKAGE}\n"
              f"for m in pkgutil.walk_packages({PACKAGE}.__path__, '{PACKAGE}.'):\n"
              f"    if m.name != '{PACKAGE}.__main__':  # that one runs the CLI\n"
              f"        importlib.import_module(m.name)\n")
    proc = subprocess.run([sys.executable, "-c", script], cwd=REPO, capture_output=True,
                          text=True, timeout=pace.timeout(120))
    assert proc.returncode == 0, proc.stderr


def test_a_missing_dependency_is_one_line_naming_it(tmp_path):
    """replay with pyarrow unimportable: exit 2, one line naming pyarrow (before: exit 1 and a
    20-line traceback), and nothing written."""
    import subprocess
    import sys

    import pace
    from cli_checks import one_line

    out = tmp_path / "out"
    script = ("import sys; sys.modules['pyarrow'] = None\n"
              "from singularity_monitor.commands.main import main\n"
              f"sys.exit(main(['replay', {str(REPO / 'bags' / 'reference')!r}, '--out', "
              f"{str(out)!r}, '--no-plots']))\n")
    proc = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                          text=True, timeout=pace.timeout(120),
                          env={**__import__("os").environ, "PYTHONPATH": str(REPO)})
    line = one_line(proc.returncode, proc.stderr, "pyarrow", "requirements")
    assert "replay" in line
    assert not out.exists() or not any(out.iterdir())
