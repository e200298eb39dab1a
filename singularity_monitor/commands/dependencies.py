"""What to install when a third-party module the package needs is missing: one line naming
the package and where it comes from, instead of the import's traceback (issue 20: with pyarrow
unimportable, replay printed 20 lines and exited 1).

The table holds every third-party module the package imports (test_package_xml.py checks it
against the code, requirements.txt, requirements-jazzy.txt and package.xml). A module the
package imports only inside the function that needs it (pyarrow, dask, rosbags, matplotlib...)
is then missing only for the commands that use it.
"""
from __future__ import annotations

#: import name -> (pip requirement as in requirements.txt, rosdep key on Jazzy or None when
#: the Jazzy path installs it with pip from requirements-jazzy.txt)
DEPENDENCIES: dict[str, tuple[str, str | None]] = {
    "numpy": ("numpy", "python3-numpy"),
    "scipy": ("scipy", "python3-scipy"),
    "yaml": ("pyyaml", "python3-yaml"),
    "matplotlib": ("matplotlib", "python3-matplotlib"),
    "jinja2": ("jinja2", "python3-jinja2"),
    "xacro": ("xacro", "xacro"),  # the ROS package (ros-jazzy-xacro) on Jazzy, the wheel here
    "numba": ("numba", None),
    "osqp": ("osqp", None),
    "mcap": ("mcap", None),
    "mcap_ros2": ("mcap-ros2-support", None),
    "zstandard": ("zstandard", None),
    "lz4": ("lz4", None),
    "pyarrow": ("pyarrow", None),
    "rosbags": ("rosbags", None),
    "dask": ("dask[distributed]", None),
    "distributed": ("distributed", None),
    "fsspec": ("fsspec", None),
}
#: ROS packages: from apt on Jazzy (rosdep, package.xml), from the ros-jazzy-* wheels in the venv
ROS_PACKAGES = ("rclpy", "rcl_interfaces", "std_msgs", "sensor_msgs", "geometry_msgs",
                "diagnostic_msgs", "builtin_interfaces", "launch", "launch_ros")


def missing_message(exc: ModuleNotFoundError) -> str | None:
    """The one line for a missing dependency, or None when exc is not about one (a module of
    the package itself, or one the table does not know: a bug, whose traceback is wanted)."""
    top = (exc.name or "").split(".")[0]
    if top in ROS_PACKAGES:
        return (f"the ROS 2 package {top!r} is not importable: source /opt/ros/jazzy/setup.bash "
                f"(docs/install.md) or install the venv (make venv)")
    if top not in DEPENDENCIES:
        return None
    pip_name, rosdep_key = DEPENDENCIES[top]
    where = (f"rosdep key {rosdep_key}" if rosdep_key
             else "pip install -r requirements-jazzy.txt on a Jazzy install")
    return (f"this needs the Python package {pip_name!r}, which is not installed: make venv "
            f"(requirements.txt), or {where} (docs/install.md)")
