"""singularity_monitor: how far a manipulator is from its singular region, and how much joint and
geometry error it can bear (Theorems 1 and 2 of the seed paper), live in ROS 2 and from bags.

Layers (imports point down only; test_layers.py enforces it):

* :mod:`singularity_monitor.core` - URDF, chain, kinematics, margins, exact margins, tracer QP;
  no ROS, no file formats.
* :mod:`singularity_monitor.data` - rosbag2 MCAP bags, JointState decoding and merging, tables.
* :mod:`singularity_monitor.offline` - replay, validate, plots (no ROS runtime).
* :mod:`singularity_monitor.live` - the live monitor's state and diagnostics, without rclpy.
* :mod:`singularity_monitor.ros` - every module that imports rclpy: the nodes and the demo.
* :mod:`singularity_monitor.commands` - ``python -m singularity_monitor <command>``.

:mod:`singularity_monitor.errors` holds the one exception hierarchy.
"""


def _version() -> str:
    """The version of package.xml (the one place it is written): the installed
    distribution's metadata, else the package.xml of the share directory or source tree."""
    from importlib import metadata

    try:
        return metadata.version("singularity_monitor")
    except metadata.PackageNotFoundError:
        import re

        from singularity_monitor.resources import share_dir

        text = (share_dir() / "package.xml").read_text(encoding="utf-8")
        match = re.search(r"<version>([^<]+)</version>", text)
        return match.group(1) if match else "unknown"


def __getattr__(name: str) -> str:
    """``__version__``, read when first asked for (PEP 562): importlib.metadata costs ~0.2 s,
    which every command paid before its Ctrl-C handling was in place (issue 16)."""
    if name == "__version__":
        value = globals()["__version__"] = _version()
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
