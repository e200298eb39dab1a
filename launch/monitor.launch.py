"""Run the singularity monitor beside a robot, robot_state_publisher style.

    python -m singularity_monitor describe --urdf arm.urdf.xacro --params-out my_arm.yaml
    ros2 launch singularity_monitor monitor.launch.py params_file:=my_arm.yaml \
        joint_states:=/my_robot/joint_states
    ros2 launch singularity_monitor monitor.launch.py urdf:=/path/to/arm.urdf.xacro \
        base_link:=base_link tip_link:=tool0

Arguments (`ros2 launch singularity_monitor monitor.launch.py --show-args`):

  urdf                     URDF or xacro file; xacro's output becomes the node's
                           robot_description parameter (a plain URDF passes through xacro
                           unchanged). Empty (default): the node takes the URDF from the
                           robot_description topic, as robot_state_publisher publishes it.
  xacro_args               xacro mappings for that file, e.g. "prefix:=left_ hand:=true"
  params_file              the node's parameters (default: the package's
                           config/monitor_template.yaml, for any arm: no chain, no stated
                           uncertainties); `describe --params-out` writes one for your arm.
                           config/monitor.yaml is the PR2 left arm of the paper's Sec. VI
  base_link, tip_link      the monitored chain, over the params file's (empty, the default:
                           the params file's)
  joint_states             topic the node's joint_states input is remapped to
  robot_description_topic  topic the node's robot_description input is remapped to
  node_name, namespace     the node's name (the statuses on /diagnostics are
                           "<node_name>: lambda_min" ...) and namespace

The node publishes /diagnostics, per tick ~/lambda_min, ~/joint_margins, ~/geometry_margins
and ~/scalars, and the latched ~/config (docs/monitor.md); config/plotjuggler_monitor.xml,
config/foxglove_monitor.json and config/diagnostic_aggregator.yaml in the package's share
directory display them (the certified radius beside the first-order estimate, and the
uncertainty box) for the default node name and the PR2 arm; `tools/make_layouts.py --params
my_arm.yaml --node-name NAME --namespace NS --out DIR` writes them for yours.
"""
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch.substitutions import Command, LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.parameter_descriptions import ParameterValue
from launch_ros.substitutions import FindPackageShare

from launch import LaunchDescription

PACKAGE = "singularity_monitor"
EXECUTABLE = "monitor"


def _monitor(context):
    parameters = [LaunchConfiguration("params_file")]
    if LaunchConfiguration("urdf").perform(context):
        # After the params file, so the URDF given here wins over its robot_description.
        xacro = Command(["xacro ", LaunchConfiguration("urdf"), " ",
                         LaunchConfiguration("xacro_args")])
        parameters.append({"robot_description": ParameterValue(xacro, value_type=str)})
    for link, value in (("base_link", LaunchConfiguration("base_link")),
                        ("tip_link", LaunchConfiguration("tip_link"))):
        if value.perform(context):  # given here: over the params file's
            parameters.append({link: ParameterValue(value, value_type=str)})
    return [Node(
        package=PACKAGE,
        executable=EXECUTABLE,
        name=LaunchConfiguration("node_name"),
        namespace=LaunchConfiguration("namespace"),
        output="screen",
        parameters=parameters,
        remappings=[("joint_states", LaunchConfiguration("joint_states")),
                    ("robot_description", LaunchConfiguration("robot_description_topic"))],
    )]


def generate_launch_description():
    return LaunchDescription([
        DeclareLaunchArgument(
            "urdf", default_value="",
            description="URDF or xacro file for robot_description (empty: the "
                        "robot_description topic)"),
        DeclareLaunchArgument(
            "xacro_args", default_value="", description="xacro mappings, name:=value ..."),
        DeclareLaunchArgument(
            "params_file",
            default_value=PathJoinSubstitution([FindPackageShare(PACKAGE), "config",
                                                "monitor_template.yaml"]),
            description="ROS 2 params file of the monitor node (default: the generic template; "
                        "describe --params-out writes one for your arm)"),
        DeclareLaunchArgument(
            "base_link", default_value="",
            description="first link of the monitored chain (empty: the params file's)"),
        DeclareLaunchArgument(
            "tip_link", default_value="",
            description="last link of the monitored chain (empty: the params file's)"),
        DeclareLaunchArgument(
            "joint_states", default_value="joint_states",
            description="joint_states topic (sensor_msgs/JointState)"),
        DeclareLaunchArgument(
            "robot_description_topic", default_value="robot_description",
            description="robot_description topic (std_msgs/String, transient_local)"),
        DeclareLaunchArgument(
            "node_name", default_value="singularity_monitor", description="node name"),
        DeclareLaunchArgument("namespace", default_value="", description="node namespace"),
        OpaqueFunction(function=_monitor),
    ])
