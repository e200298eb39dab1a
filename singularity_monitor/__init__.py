"""singularity_monitor: how far a manipulator is from its singular region, and how much joint and
geometry error it can bear (Theorems 1 and 2 of the seed paper), live in ROS 2 and from bags.

The core (urdf, chain, lie, kinematics, margins, tracer QP, bag I/O) imports no rclpy; the ROS
adapters live in :mod:`singularity_monitor.nodes`.
"""
__version__ = "0.1.0"
