# Two ABB YuMi 1.2 m apart, facing each other across the payload (paper, Sec. IV-A): four arms.
# yumi_body sits 0.1 m above the floor (the robot's foot, see robots/yumi). Each YuMi's two arms hold
# handles 30 degrees either side of the line to the robot. The tool frame is the servo-gripper TCP
# (0.1142 m past gripper_*_base) turned 90 degrees about z, so its x (the free axis) runs along the
# handle bar, across the finger travel. Rest pose: the MoveIt "home" posture (shared/robots/yumi, sec. 7).
# Command limiter bounds (the velocity bound is the URDF's: 180 deg/s on axes 1, 2, 7, 3 and 400 deg/s on 4, 5, 6,
# ABB's IRB 14000 figures, robots/yumi/yumi_kinematics.yaml). ABB publishes no joint acceleration or jerk
# limits for the IRB 14000 (its controller derives them from its dynamic model), and neither do the YuMi ROS
# packages (OrebroUniversity/yumi's MoveIt config disables acceleration limits). We use the UR5's rule instead:
# full speed reached in 0.63 s (5 rad/s^2 at 180 deg/s, 11.1 rad/s^2 at 400 deg/s), and the acceleration limit
# reached from zero in 50 ms (jerk 100 and 222 rad/s^3).
name: yumi_pair
description: 2 ABB YuMi 1.2 m apart facing the centre, payload sphere 0.3 m at 0.3 m height
robots:
  - name: yumi_a
    kind: yumi
    base: {xyz: [-0.6, 0.0, 0.1], rpy_deg: [0, 0, 0]}
    arms:
      - &left
        name: yumi_a_left
        tool_parent: gripper_l_base
        tool_offset: {xyz: [0.0, 0.0, 0.1142], rpy_deg: [0, 0, 90]}
        handle_azimuth_deg: 150
        rest_q: {yumi_joint_1_l: -1.2217, yumi_joint_2_l: -1.3963, yumi_joint_7_l: 1.7453, yumi_joint_3_l: 0.4363,
                 yumi_joint_4_l: 0.5236, yumi_joint_5_l: 0.6981, yumi_joint_6_l: 0.0}
        limits:
          acceleration: {yumi_joint_1_l: 5.0, yumi_joint_2_l: 5.0, yumi_joint_7_l: 5.0, yumi_joint_3_l: 5.0,
                         yumi_joint_4_l: 11.1, yumi_joint_5_l: 11.1, yumi_joint_6_l: 11.1}
          jerk: {yumi_joint_1_l: 100.0, yumi_joint_2_l: 100.0, yumi_joint_7_l: 100.0, yumi_joint_3_l: 100.0,
                 yumi_joint_4_l: 222.0, yumi_joint_5_l: 222.0, yumi_joint_6_l: 222.0}
      - &right
        name: yumi_a_right
        tool_parent: gripper_r_base
        tool_offset: {xyz: [0.0, 0.0, 0.1142], rpy_deg: [0, 0, 90]}
        handle_azimuth_deg: 210
        rest_q: {yumi_joint_1_r: 1.2217, yumi_joint_2_r: -1.3963, yumi_joint_7_r: -1.7453, yumi_joint_3_r: 0.4363,
                 yumi_joint_4_r: -0.5236, yumi_joint_5_r: 0.6981, yumi_joint_6_r: -3.1416}
        limits:
          acceleration: {yumi_joint_1_r: 5.0, yumi_joint_2_r: 5.0, yumi_joint_7_r: 5.0, yumi_joint_3_r: 5.0,
                         yumi_joint_4_r: 11.1, yumi_joint_5_r: 11.1, yumi_joint_6_r: 11.1}
          jerk: {yumi_joint_1_r: 100.0, yumi_joint_2_r: 100.0, yumi_joint_7_r: 100.0, yumi_joint_3_r: 100.0,
                 yumi_joint_4_r: 222.0, yumi_joint_5_r: 222.0, yumi_joint_6_r: 222.0}
  - name: yumi_b
    kind: yumi
    base: {xyz: [0.6, 0.0, 0.1], rpy_deg: [0, 0, 180]}
    arms:
      - <<: *left
        name: yumi_b_left
        handle_azimuth_deg: 330
      - <<: *right
        name: yumi_b_right
        handle_azimuth_deg: 30
payload:
  diameter: 0.3
  handle_offset: 0.05
  home: {xyz: [0.0, 0.0, 0.3], rpy_deg: [0, 0, 0]}
ik: {w_err: 1000.0, w_reg: 0.01, w_lim: 10000.0, max_iterations: 10, residual: 1.0e-5,
     limit_margin: 0.05, free_angle_bound_deg: 45.0, regularization: rest}
manipulability: {dt: 0.005, theta_m: 0.001, damping: 1.0e-4}
# Scenario D: ur5_trio's bounds, except the formulation and switching (see ur5_trio.yaml for why).
free_angle: {formulation: objective, objective_gain: 0.01, max_rate_deg_s: 60.0, max_accel_deg_s2: 120.0,
             max_jerk_deg_s3: 300.0, bound_margin_deg: 0.1, switching: false, switch_margin: 0.1,
             switch_valley: 0.15}
workspace: {min: [-0.25, -0.25, 0.15], max: [0.25, 0.25, 0.45]}
