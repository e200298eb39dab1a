<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>singularity_monitor</name>
  <version>0.3.0</version>
  <description>
    Live and offline singularity margins for serial manipulators: lambda_min of J J^T, the
    per-joint bound on joint-angle errors and the per-virtual-joint bound on link-geometry
    errors (Theorems 1 and 2 of "Applicability analysis of generalized inverse kinematics
    algorithms with respect to manipulator geometric uncertainties"), a QP IK Lissajous tracer,
    rosbag2-compatible MCAP recording and replay.
  </description>
  <maintainer email="dev@singularity-monitor.invalid">singularity_monitor developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every key below resolves with rosdep on Ubuntu 24.04 (noble) for Jazzy: the ROS packages
       are released in rosdistro's jazzy/distribution.yaml, the python3-* keys have an ubuntu
       entry in rosdep/python.yaml (docs/install.md lists each with where it was checked). -->
  <buildtool_depend>python3-setuptools</buildtool_depend>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <!-- builtin_interfaces: its .msg files are read at run time for the bags' message definitions -->
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <!-- launch/monitor.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>xacro</exec_depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Ubuntu's numba; the tested version (numba==0.68.1) is the one in requirements-jazzy.txt -->
  <exec_depend>python3-numba</exec_depend>
  <!-- what osqp (pip) needs from the system -->
  <exec_depend>python3-jinja2</exec_depend>
  <exec_depend>python3-joblib</exec_depend>

  <!-- No rosdep key on noble, so not listed here: osqp, mcap, zstandard, lz4, pyarrow
       (replay's Parquet output), dask, distributed and fsspec (fleet): rosdistro has no key
       for them; mcap-ros2-support and rosbags (SQLite bags): their keys are pip-only, and
       rosdep's pip install into Ubuntu 24.04's system Python is refused by PEP 668. They are
       installed with pip into a venv: requirements-jazzy.txt, see docs/install.md. -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
