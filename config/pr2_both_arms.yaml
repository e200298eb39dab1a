# singularity_monitor node parameters: both PR2 arms in one node (issue 20 §2, docs/monitor.md
# "Several chains"). One joint_states, one model per chain, topics ~/left/... and ~/right/...,
# statuses "singularity_monitor: left lambda_min", ... ("right ...").
#   ros2 run singularity_monitor monitor --ros-args --params-file config/pr2_both_arms.yaml
# The URDF (the full PR2, both arms) comes from the robot_description topic while
# robot_description is empty. Every parameter not set here or per chain has its declared
# default (config/monitor_template.yaml); a per-chain value overrides the top-level one.
/**:
  ros__parameters:
    robot_description: ""
    chains: [left, right]
    base_link: torso_lift_link        # shared by both chains (each may set its own)
    lambda_0: 0.01
    joint_uncertainty: 0.1            # rad: the paper's Sec. VI offsets, for both arms
    translation_uncertainty: 0.1      # m
    rotation_uncertainty: 0.1         # rad
    left:
      tip_link: l_gripper_tool_frame
    right:
      tip_link: r_gripper_tool_frame
      # any model parameter may be set per chain, e.g. a stricter threshold on this arm:
      # lambda_0: 0.02
