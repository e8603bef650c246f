# ur5_trio with every UR5 on a differential-drive base (no sideways velocity; schemas/cell.py, MobileBaseConfig).
# All three bases head along +x, the carry's direction: a UR5 on such a base is mounted with its base x axis
# along the drive direction and turns towards the payload with its shoulder pan (rest pan = ur5_trio's base yaw
# minus its own yaw, the same arm geometry as ur5_trio's, since the pan axis passes through the robot's base origin).
# Base bounds: 1.5 m/s and 2 rad/s, 1.5 m/s^2 and 3 rad/s^2 (assumed, as ur5_trio_omni's).
# The bases are driven by the heading planner (services/planner/core/heading.py), which turns each towards its
# handle's motion within these bounds; the IK solves the arms with the bases held there, so ``weight`` (the base
# joints' regularisation, for bases the IK solves) does not enter. Measured before the heading planner, with the
# IK solving the bases (carry, scenario B; largest base velocity over its bound; position error p99):
# weight 1: 17 (bases spun at up to 34 rad/s), 1.4 mm; 100: 5.1, 8.3 mm; 1000: 1.4, 34.8 mm; 1e4: 0.34, 0.64 mm;
# square2m's second side asks for sideways motion, which no per-frame IK can give (docs/mobile_bases.md).
# Three UR5 (example-robot-data) on a circle of 1.5 m diameter, each facing the centre (paper, Sec. IV-A).
# Robot i sits at azimuth 90 + 120 i degrees; its base x axis points at the centre (yaw = azimuth + 180).
# Each holds the handle on the payload equator that faces it. Rest pose: the UR "home" posture
# (tool pointing down), the regulariser target and IK seed; DESIGN.md discusses its effect on B vs A.
name: ur5_trio_diffdrive
description: 3 UR5 on differential-drive bases heading along x, on a 1.5 m circle facing the centre, payload sphere 0.3 m at 0.3 m height
robots:
  - name: ur5_0
    kind: ur5
    base: {xyz: [0.0, 0.75, 0.0], rpy_deg: [0, 0, 0]}
    mobile_base: &diff {kind: diff_drive, velocity: [1.5, 2.0], acceleration: [1.5, 3.0], weight: 10000.0}
    arms:
      - &ur5arm
        name: ur5_0
        tool_parent: tool0
        handle_azimuth_deg: 90
        rest_q: {shoulder_pan_joint: -1.5707963, shoulder_lift_joint: -1.5707963, elbow_joint: 1.5707963,
                 wrist_1_joint: -1.5707963, wrist_2_joint: -1.5707963, wrist_3_joint: 0.0}
        # Command limiter bounds (the velocity bound is the URDF's 3.15 rad/s, the UR5's 180 deg/s).
        # Acceleration: 5 rad/s^2 on every joint, Universal Robots' own value in their ROS 2 driver
        # (Universal_Robots_ROS2_Driver, ur_moveit_config/config/joint_limits.yaml), which notes that the arm
        # has no joint acceleration limit of its own, only torque limits, and that the value is conservative.
        # Jerk: UR publishes none; 100 rad/s^3, i.e. the acceleration limit reached from zero in 50 ms (the
        # same rule for the YuMi; MoveIt's Ruckig smoothing, for comparison, assumes 20 rad/s^3 where none is given).
        limits:
          acceleration: {shoulder_pan_joint: 5.0, shoulder_lift_joint: 5.0, elbow_joint: 5.0,
                         wrist_1_joint: 5.0, wrist_2_joint: 5.0, wrist_3_joint: 5.0}
          jerk: {shoulder_pan_joint: 100.0, shoulder_lift_joint: 100.0, elbow_joint: 100.0,
                 wrist_1_joint: 100.0, wrist_2_joint: 100.0, wrist_3_joint: 100.0}
  - name: ur5_1
    kind: ur5
    base: {xyz: [-0.649519, -0.375, 0.0], rpy_deg: [0, 0, 0]}
    mobile_base: *diff
    arms:
      - <<: *ur5arm
        name: ur5_1
        handle_azimuth_deg: 210
        rest_q: {shoulder_pan_joint: 0.5235988, shoulder_lift_joint: -1.5707963, elbow_joint: 1.5707963,
                 wrist_1_joint: -1.5707963, wrist_2_joint: -1.5707963, wrist_3_joint: 0.0}
  - name: ur5_2
    kind: ur5
    base: {xyz: [0.649519, -0.375, 0.0], rpy_deg: [0, 0, 0]}
    mobile_base: *diff
    arms:
      - <<: *ur5arm
        name: ur5_2
        handle_azimuth_deg: 330
        rest_q: {shoulder_pan_joint: 2.6179939, shoulder_lift_joint: -1.5707963, elbow_joint: 1.5707963,
                 wrist_1_joint: -1.5707963, wrist_2_joint: -1.5707963, wrist_3_joint: 0.0}
payload:
  diameter: 0.3
  handle_offset: 0.05
  home: {xyz: [0.0, 0.0, 0.3], rpy_deg: [0, 0, 0]}
ik: {w_err: 1000.0, w_reg: 0.01, w_lim: 10000.0, max_iterations: 10, residual: 1.0e-5,
     limit_margin: 0.05, free_angle_bound_deg: 45.0, regularization: rest}
manipulability: {dt: 0.007, theta_m: 0.0001, damping: 1.0e-4}
# Scenario D: ur5_trio's (its cell file says why the state formulation), held to B's side of the grasp, [-45,
# -40] deg: the + side brings a UR5's forearm into its wrist_2 under a tilting payload. Held, D keeps B's m and
# clearance with D's tracking (docs/mobile_bases.md, "D held to B's side"). ur5_trio's narrower [-45, -44] gave
# the same figures to 4-5 digits here (D stays near -45 anyway): not taken.
free_angle: {formulation: state, objective_gain: 0.01, max_rate_deg_s: 60.0, max_accel_deg_s2: 120.0,
             max_jerk_deg_s3: 300.0, bound_margin_deg: 0.1, switching: false, range_deg: [-45.0, -40.0]}
# The bases carry the reach along (travel 10 m).
workspace: {min: [-8.0, -8.0, 0.1], max: [8.0, 8.0, 0.5]}
