# Parameters of the tracer node (ROS 2 params file: --ros-args --params-file config/tracer.yaml).
# The node reads its defaults from this file, so it is the one place they are written down.
#
# Default curve (PR2 left arm, torso_lift_link -> l_gripper_tool_frame), found offline by
# bench/search_tracer_curve.py and documented in docs/tracer.md:
#   p(t) = c + (Ax sin(a t + delta), Ay sin(b t), Az sin(c' t)),  (a, b, c') = omega (1, 2, 3)
#   omega = 2 pi / 12 s: one period is 12 s of simulated time and the curve closes.
#   c is chosen so that p(0) = tip(start_positions) (center_at_start: true), which gives
#   c = (0.2153, 0.9381, -0.0374) m in torso_lift_link.
# Over one period every joint and velocity limit holds (closest joint-limit gap 0.14 rad),
# the elbow (l_elbow_flex_joint, 0.82 rad of travel) and wrist (l_wrist_flex_joint, 0.47 rad)
# move, and lambda_min (spatial J, full rows) spans 0.0125 .. 0.041: below 3 lambda_0 = 0.03
# for 57 % of the period, never below lambda_0 = 0.01. The elbow flex joint is the Theorem 1
# bottleneck (smallest margin ~0.086 rad, as the paper's 0.085); an offset of +0.1 rad on it
# (joint_offsets) takes lambda_min below lambda_0.
/**:
  ros__parameters:
    rate: 100.0                 # Hz: joint_states rate; each timer tick simulates 1/rate s
    duration: 0.0               # s of simulated time, then the node stops; 0 = forever
    robot_description: ""       # URDF text; empty = the package's PR2 left arm
    base_link: torso_lift_link
    tip_link: l_gripper_tool_frame
    start_positions: [1.489, 0.884, 0.107, -1.327, 0.115, -0.423, -0.55]   # rad, base to tip
    center_at_start: true       # c = tip(start_positions) - p(0) offset; false: use `center`
    center: [0.0, 0.0, 0.0]     # m, base_link axes (only with center_at_start: false)
    amplitude: [0.124, 0.13, 0.102]   # Ax, Ay, Az in m
    omega: 0.5235987755982988   # rad/s (2 pi / 12 s)
    harmonics: [1, 2, 3]        # a, b, c' = omega * harmonics (positive integers)
    phase: 5.435                # delta, rad
    gain: 10.0                  # k of eq. 17, 1/s
    feedforward: true           # add the target velocity to the task's right-hand side
    slack_weight: 10000.0       # penalty on the task slack (keeps the QP feasible)
    posture_weight: 0.01        # small pull towards start_positions (see docs/tracer.md)
    posture_gain: 0.5           # 1/s
    joint_offsets: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # rad/m added to published positions
    record: ""                  # bag directory to record into; empty = no recording
    # Topics recorded with `record` (raw, as received). Topics of other nodes (the monitor's)
    # are subscribed once a publisher appears; "~/" is this node's namespace.
    record_topics: [joint_states, robot_description, "~/target", /diagnostics,
                    /singularity_monitor/lambda_min, /singularity_monitor/joint_margins,
                    /singularity_monitor/geometry_margins]
