<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>singularity_monitor</name>
  <version>0.1.0</version>
  <description>
    Live and offline singularity margins for serial manipulators: lambda_min of J J^T, the
    per-joint bound on joint-angle errors and the per-virtual-joint bound on link-geometry
    errors (Theorems 1 and 2 of "Applicability analysis of generalized inverse kinematics
    algorithms with respect to manipulator geometric uncertainties"), a QP IK Lissajous tracer,
    rosbag2-compatible MCAP recording and replay.
  </description>
  <maintainer email="dev@singularity-monitor.invalid">singularity_monitor developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- Not in rosdep's keys on every platform: installed with pip (requirements.txt). -->
  <exec_depend>python3-numba-pip</exec_depend>
  <exec_depend>python3-osqp-pip</exec_depend>
  <exec_depend>python3-mcap-pip</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
