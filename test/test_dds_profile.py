"""config/fastdds_bounded_memory.xml, the Fast DDS profile docs/reliability.md recommends on a
network where joint_states may be flooded with large messages: it is valid for Fast DDS (no
XML parser error), it sets what it claims, and rclpy pub/sub on the monitor's joint_states QoS
works under it. What it changes in memory is measured by bench/soak_monitor.py --dds-profile
(a benchmark, not a timed test)."""
from __future__ import annotations

import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import pace
import pytest
from paths import REPO

pytestmark = pytest.mark.ros

PROFILE = REPO / "config" / "fastdds_bounded_memory.xml"
NS = {"f": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}

EXCHANGE = r'''
import time
import rclpy
from sensor_msgs.msg import JointState
from singularity_monitor.ros import qos
ctx = rclpy.Context(); rclpy.init(context=ctx)
node = rclpy.create_node("profile_check", context=ctx)
got = []
node.create_subscription(JointState, "profile_check_js", lambda m: got.append(len(m.name)),
                         qos.JOINT_STATES_QOS)
pub = node.create_publisher(JointState, "profile_check_js", qos.TICK_QOS)
end = time.monotonic() + 20
while not pub.get_subscription_count() and time.monotonic() < end:
    time.sleep(0.05)
msg = JointState()
for k in range(40):  # growing messages: the case the profile is for
    msg.name = [f"j{i}" for i in range(25 * (k + 1))]
    msg.position = [0.0] * len(msg.name)
    pub.publish(msg)
    time.sleep(0.005)
from rclpy.executors import SingleThreadedExecutor
ex = SingleThreadedExecutor(context=ctx); ex.add_node(node)
end = time.monotonic() + 20
while len(got) < 40 and time.monotonic() < end:
    ex.spin_once(timeout_sec=0.05)
print(len(got), max(got) if got else 0)
rclpy.shutdown(context=ctx)
'''


def test_profile_sets_dynamic_reader_memory():
    root = ET.parse(PROFILE).getroot()
    readers = root.findall("f:profiles/f:data_reader", NS)
    assert len(readers) == 1 and readers[0].get("is_default_profile") == "true"
    assert readers[0].findtext("f:historyMemoryPolicy", namespaces=NS) == "DYNAMIC"


def test_pub_sub_works_under_the_profile():
    env = dict(os.environ, PYTHONPATH=str(REPO), FASTRTPS_DEFAULT_PROFILES_FILE=str(PROFILE),
               RMW_FASTRTPS_USE_QOS_FROM_XML="1", AMENT_PREFIX_PATH=sys.prefix)
    out = subprocess.run([sys.executable, "-c", EXCHANGE], env=env, capture_output=True,
                         text=True, timeout=pace.timeout(120))
    assert out.returncode == 0, out.stderr[-2000:]
    assert "XMLPARSER" not in out.stderr and "Error" not in out.stderr, out.stderr[-2000:]
    count, largest = map(int, out.stdout.split())
    assert (count, largest) == (40, 1000)


def test_monitor_command_applies_the_profile_unless_told_otherwise():
    """The monitor command sets both variables to the shipped profile by default, and leaves
    the middleware alone when the user set either variable or runs another rmw."""
    from singularity_monitor.commands.monitor import dds_profile_environment

    env = dds_profile_environment({"PATH": "/usr/bin"})
    assert env == {"FASTRTPS_DEFAULT_PROFILES_FILE": str(PROFILE),
                   "RMW_FASTRTPS_USE_QOS_FROM_XML": "1"}
    assert dds_profile_environment({"RMW_IMPLEMENTATION": "rmw_fastrtps_cpp"}) == env
    assert dds_profile_environment({"RMW_FASTRTPS_USE_QOS_FROM_XML": "0"}) == {}
    assert dds_profile_environment({"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"}) == {}
    assert dds_profile_environment({"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}) == {}
