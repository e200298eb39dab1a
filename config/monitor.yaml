# singularity_monitor node parameters: PR2 left arm (the paper's Sec. VI set-up).
# ros2 run singularity_monitor monitor --ros-args --params-file config/monitor.yaml
# The URDF comes from the robot_description topic (robot_state_publisher) while
# robot_description below is empty; or pass it with -p robot_description:="$(cat arm.urdf)".
/**:
  ros__parameters:
    robot_description: ""
    base_link: torso_lift_link
    tip_link: l_gripper_tool_frame
    chains: []                # [left, right]: several chains, <chain>.base_link ... (config/pr2_both_arms.yaml)
    lambda_0: 0.01            # singular region: lambda_min(J J^T) < lambda_0 (eq. 5)
    reference: spatial        # spatial | end_effector
    rows: full                # full | translation (with end_effector) | rotation
    length_scale: 1.0         # m: J's linear rows are divided by it (docs/core.md)
    locations: [all]          # [all] | [none] | [base, l_shoulder_pan_joint, ...]
    # Stated errors: an element not certified for its own (the joint / geometry margins
    # statuses) and the box of all of them at once (the uncertainty box status). The values
    # are the offsets of the paper's Sec. VI (0.1 rad joint offset, 10 cm geometry offset).
    joint_uncertainty: 0.1        # rad (m for a prismatic joint)
    joint_uncertainties: []       # one per joint, base to tip; [] = joint_uncertainty for all
    translation_uncertainty: 0.1  # m
    rotation_uncertainty: 0.1     # rad
    translation_range: 1.0        # m, search range of exact margins (rotations: pi)
    exact_rate: 10.0              # Hz, exact margins and box witness on their own thread
    publish_period: 1.0       # s, /diagnostics period
    stale_timeout: 1.0        # s, inputs STALE without complete joint_states for this long
    input_lag_warning: 0.1    # s, inputs WARN when a message is processed this late (local clock)
    tick_period: 0.01         # s, joint_states taken and evaluated in batches this often (0: every message)
    tick_topics: newest       # newest | every: per-tick topics for the newest tick of a batch or every tick
    skip_backlog: 0.25        # s, states later than tick_period + this are skipped (counted) for a newer one
    limit_tolerance: 0.05     # rad or m, inputs WARN for positions this far beyond a URDF limit
