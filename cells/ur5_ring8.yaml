# Eight UR5 (example-robot-data) on a ring of 2.2 m diameter around a payload sphere of 1.0 m, each facing the
# centre: a larger cell than the paper's (issue 10), for the planner's and the pipeline's scaling. Robot i sits at
# azimuth 45 i degrees, its base x axis pointing at the centre (yaw = azimuth + 180), and holds the handle on the
# payload equator that faces it, 0.55 m from its base axis as in ur5_trio. Neighbours' handles are 0.42 m apart
# (on a 1.9 m ring around a 0.8 m sphere, 0.34 m, two simulated arms touched under D). The payload centre is at
# 0.55 m, so the sphere clears the floor. Arms, rest pose, limits and solver parameters are ur5_trio's.
name: ur5_ring8
description: 8 UR5 on a 2.2 m ring facing the centre, payload sphere 1.0 m at 0.55 m height
robots:
  - name: ur5_0
    kind: ur5
    base: {xyz: [1.1, 0.0, 0.0], rpy_deg: [0, 0, 180]}
    arms:
      - &ur5arm
        name: ur5_0
        tool_parent: tool0
        handle_azimuth_deg: 0
        rest_q: {shoulder_pan_joint: 0.0, shoulder_lift_joint: -1.5707963, elbow_joint: 1.5707963,
                 wrist_1_joint: -1.5707963, wrist_2_joint: -1.5707963, wrist_3_joint: 0.0}
        limits:  # ur5_trio's (its comments say where they come from)
          acceleration: {shoulder_pan_joint: 5.0, shoulder_lift_joint: 5.0, elbow_joint: 5.0,
                         wrist_1_joint: 5.0, wrist_2_joint: 5.0, wrist_3_joint: 5.0}
          jerk: {shoulder_pan_joint: 100.0, shoulder_lift_joint: 100.0, elbow_joint: 100.0,
                 wrist_1_joint: 100.0, wrist_2_joint: 100.0, wrist_3_joint: 100.0}
  - name: ur5_1
    kind: ur5
    base: {xyz: [0.777817, 0.777817, 0.0], rpy_deg: [0, 0, 225]}
    arms:
      - <<: *ur5arm
        name: ur5_1
        handle_azimuth_deg: 45
  - name: ur5_2
    kind: ur5
    base: {xyz: [0.0, 1.1, 0.0], rpy_deg: [0, 0, 270]}
    arms:
      - <<: *ur5arm
        name: ur5_2
        handle_azimuth_deg: 90
  - name: ur5_3
    kind: ur5
    base: {xyz: [-0.777817, 0.777817, 0.0], rpy_deg: [0, 0, 315]}
    arms:
      - <<: *ur5arm
        name: ur5_3
        handle_azimuth_deg: 135
  - name: ur5_4
    kind: ur5
    base: {xyz: [-1.1, 0.0, 0.0], rpy_deg: [0, 0, 0]}
    arms:
      - <<: *ur5arm
        name: ur5_4
        handle_azimuth_deg: 180
  - name: ur5_5
    kind: ur5
    base: {xyz: [-0.777817, -0.777817, 0.0], rpy_deg: [0, 0, 45]}
    arms:
      - <<: *ur5arm
        name: ur5_5
        handle_azimuth_deg: 225
  - name: ur5_6
    kind: ur5
    base: {xyz: [0.0, -1.1, 0.0], rpy_deg: [0, 0, 90]}
    arms:
      - <<: *ur5arm
        name: ur5_6
        handle_azimuth_deg: 270
  - name: ur5_7
    kind: ur5
    base: {xyz: [0.777817, -0.777817, 0.0], rpy_deg: [0, 0, 135]}
    arms:
      - <<: *ur5arm
        name: ur5_7
        handle_azimuth_deg: 315
payload:
  diameter: 1.0
  handle_offset: 0.05
  home: {xyz: [0.0, 0.0, 0.55], rpy_deg: [0, 0, 0]}
ik: {w_err: 1000.0, w_reg: 0.01, w_lim: 10000.0, max_iterations: 10, residual: 1.0e-5,
     limit_margin: 0.05, free_angle_bound_deg: 45.0, regularization: rest}
manipulability: {dt: 0.007, theta_m: 0.0001, damping: 1.0e-4}
# Scenario D: the objective formulation without side switches, so it climbs m on the side it starts on, B's (-45
# deg, every arm, from the home grasp): switching took an arm's forearm into its wrist_2 on teleop (ur5_6 in
# contact, 33 commands steered off it). Not ur5_trio's state formulation held to [-45, -40] (range_deg): on this
# ring's square its arm ur5_5 passes a singularity and then its upper arm goes into the payload (41 mm as
# meshes), held or not (docs/mobile_bases.md, "D held to B's side").
free_angle: {formulation: objective, objective_gain: 0.01, max_rate_deg_s: 60.0, max_accel_deg_s2: 120.0,
             max_jerk_deg_s3: 600.0, switching: false, switch_margin: 0.1, switch_valley: 0.15}
workspace: {min: [-0.3, -0.3, 0.35], max: [0.3, 0.3, 0.75]}
