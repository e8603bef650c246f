# yumi_pair with each YuMi on a differential-drive base (no sideways velocity; schemas/cell.py, MobileBaseConfig),
# shared by the robot's two arms (one IK block of 3 + 7 + 7 joints: services/planner/core/ik.py). yumi_a faces +x
# and yumi_b -x, so both drive axes lie along x, the carry's direction (a YuMi has no pan joint that would turn it
# towards the payload on a base heading elsewhere). Base bounds: ur5_trio_diffdrive's (1.5 m/s and 2 rad/s,
# 1.5 m/s^2 and 3 rad/s^2, assumed). The bases are driven by the heading planner (services/planner/core/heading.py),
# each following the mean of its two handles; the IK solves the arms with the bases held there, so ``weight`` does
# not enter (kept at ur5_trio_diffdrive's). Measured with the IK solving the bases instead (carry, scenario B;
# largest base velocity over its bound; position error p99): weight 1: 22, 117 mm; 10: 21, 204 mm; 100: 12, 31 mm;
# 1000: 5.1, 406 mm; 1e4: 6.4, 24 mm: no weight both tracks and keeps the bounds (docs/mobile_bases.md).
# turn_tie: towards_handles: at square2m's corners a base facing across the payload's new direction turns a quarter
# turn either way; the way back to its start heading is no nearer, and the one it took by rounding (clockwise for
# both, so yumi_a drove backwards) made yumi_a's arc back off from its handles while the payload moved on, its right
# arm out of reach for 0.7 s (42 mm, square2m B p99 9.1 mm). Turning the way whose arc drives towards the handles
# (forwards here, the arc bending towards what a YuMi faces): B p99 0.18 mm (docs/mobile_bases.md).
# wind_deg: 113, not the heading planner's 135 (a UR5's pan takes the difference): on the bench's circle (0.2 m
# radius about home) the bases follow their references round, and turned to 135 degrees from their start headings
# the YuMis, which have no pan, lost the handles (B pooled: 1.46 mm mean, 33 mm p99; yumi_*_left at 94-131 deg of
# relative yaw); at 113, a quarter turn and square2m's overshoot at its corners (110 degrees, which carry and
# square2m never reach past), they turn back sooner: worst handle B 0.100 / 0.64 mm mean / p99, D 0.0011 / 0.0097 mm
# (docs/mobile_bases.md).
# follow_turn (scenario A, the full grasp): followed from its handles (the rest offset), a base stood 0.43 m behind
# and 0.17 m beside the payload's centre at carry's quarter turn, where A's arms lose their handles (carry A worst
# handle 18.3 / 79.6 mm mean / p99); analysis/yumi_reach.py's continued paths hold them both ways with the base
# gain 2.5 times the handles' sideways swing beside them and 0.1 m nearer (0.43 m beside, 0.33 m behind). The offset
# moves by at most tan(15 deg) of the handles' travel and the heading stays within 85 degrees of the payload's yaw
# while it is turned, 100 degrees of its start while not (A's right arms lost the handles past 105-113 degrees on
# square2m's corners and the circle): carry A 0.162 / 0.497, circle A 0.085 / 0.256, square2m A 0.467 / 5.42 mm;
# slope and windows chosen on the replays, a narrow ridge (docs/mobile_bases.md, "A differential-drive YuMi").
# band_m 0.03, band_side right: square2m A's 5.42 mm was yumi_a_right at the first corner (yumi_b_right at the
# third), its base turning counter-clockwise (forwards, turn_tie) with its handles coming to its right: the arc
# drove it 0.094 m into its handles and past 90 degrees (100, the window's clamp), out of its continued arms' reach
# (analysis/yumi_reach.py --corner: turned that way they hold the corner to 99.5-104.5 degrees within 0.02 m of
# the reference's distance, 97.5 at 0.05 and 89.5 at 0.1 m nearer; turned the other way, the handles coming to its
# left, to 115 at 0-0.1 m nearer, but not 0.15 m of lag along the payload's motion, which a band there costs). With
# the base's motion along its offset held within 0.03 m of its reference's while its handles are on its right
# (0.026 m, 94 degrees at most): square2m A 0.357 / 1.52 mm; band 0.02-0.10 alike, 0.15 never binds (docs).
# Two ABB YuMi 1.2 m apart, facing each other across the payload (paper, Sec. IV-A): four arms.
# yumi_body sits 0.1 m above the floor (the robot's foot, see robots/yumi). Each YuMi's two arms hold
# handles 30 degrees either side of the line to the robot. The tool frame is the servo-gripper TCP (0.1142 m past
# gripper_*_base) turned 90 degrees about z, so its x (the free axis) runs along the handle bar, across the finger
# travel. Rest pose: the MoveIt "home" posture (robots/yumi/yumi_kinematics.md, sec. 7: S9's SRDF "home"), except the
# right arms' axis 6 (yumi_joint_6_r) at 0 instead of -180 degrees, the gripper half a turn about its approach axis, and
# their tool frame turned -90 degrees about z (not +90) so that it is where home's was (to 7e-6 rad: home's -3.1416):
# the same handle targets, a grasp with the gripper the other way round (its two fingers are one part placed half a turn
# apart about that axis: sec. 4, gripper_*_joint at y -0.0065 m and its mimic gripper_*_joint_m at +0.0065 m turned pi
# about z). Axis 6 at 0 is the left arm's home, and the calibration posture's for both arms (sec. 7, S9 "calc", S4's
# HOME states); a mirror negates axis 6 modulo 180 degrees (sec. 6.3), so 0 mirrors the left arm as well as -180. Why:
# axis 6 turns +-229 degrees, and at -180 the right wrist had 49 degrees to its limit (46 within the IK's 0.05 rad
# margin), which B's free angle at home (on its -45 degree bound) and the payload's turn relative to a base that cannot
# turn with it (carry's +90) used up: followed from the start the arms lost a handle at +31.5 degrees of relative yaw
# with yumi_joint_6_r on its -4.0 limit (analysis/yumi_reach.py), carry B p99 135 mm. At 0 the wrist has 229 degrees
# either way: carry B-D and square2m B-D track every handle (docs/mobile_bases.md, "A differential-drive YuMi"). The
# same joint at +180 (home's pose exactly, 409 degrees of room the way carry turns, 49 the other) tracked carry B-D too,
# but not square2m D (yumi_*_right p99 23 mm).
# Command limiter bounds (the velocity bound is the URDF's: 180 deg/s on axes 1, 2, 7, 3 and 400 deg/s on 4, 5, 6,
# ABB's IRB 14000 figures, robots/yumi/yumi_kinematics.yaml). ABB publishes no joint acceleration or jerk
# limits for the IRB 14000 (its controller derives them from its dynamic model), and neither do the YuMi ROS
# packages (OrebroUniversity/yumi's MoveIt config disables acceleration limits). We use the UR5's rule instead:
# full speed reached in 0.63 s (5 rad/s^2 at 180 deg/s, 11.1 rad/s^2 at 400 deg/s), and the acceleration limit
# reached from zero in 50 ms (jerk 100 and 222 rad/s^3).
name: yumi_pair_diffdrive
description: 2 ABB YuMi on differential-drive bases heading along x, 1.2 m apart facing the centre, payload sphere 0.3 m at 0.3 m height
robots:
  - name: yumi_a
    kind: yumi
    base: {xyz: [-0.6, 0.0, 0.1], rpy_deg: [0, 0, 0]}
    mobile_base: &diff {kind: diff_drive, velocity: [1.5, 2.0], acceleration: [1.5, 3.0], weight: 10000.0,
                        turn_tie: towards_handles, wind_deg: 113.0,
                        follow_turn: {gain: 2.5, approach: 0.1, slope_deg: 15.0, window_deg: 85.0,
                                      standing_window_deg: 100.0, band_m: 0.03, band_side: right}}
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
        tool_offset: {xyz: [0.0, 0.0, 0.1142], rpy_deg: [0, 0, -90]}
        handle_azimuth_deg: 210
        rest_q: {yumi_joint_1_r: 1.2217, yumi_joint_2_r: -1.3963, yumi_joint_7_r: -1.7453, yumi_joint_3_r: 0.4363,
                 yumi_joint_4_r: -0.5236, yumi_joint_5_r: 0.6981, yumi_joint_6_r: 0.0}
        limits:
          acceleration: {yumi_joint_1_r: 5.0, yumi_joint_2_r: 5.0, yumi_joint_7_r: 5.0, yumi_joint_3_r: 5.0,
                         yumi_joint_4_r: 11.1, yumi_joint_5_r: 11.1, yumi_joint_6_r: 11.1}
          jerk: {yumi_joint_1_r: 100.0, yumi_joint_2_r: 100.0, yumi_joint_7_r: 100.0, yumi_joint_3_r: 100.0,
                 yumi_joint_4_r: 222.0, yumi_joint_5_r: 222.0, yumi_joint_6_r: 222.0}
  - name: yumi_b
    kind: yumi
    base: {xyz: [0.6, 0.0, 0.1], rpy_deg: [0, 0, 180]}
    mobile_base: *diff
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
# residual 1e-7, not yumi_pair's 1e-5: a block's 17 joints leave 5-7 directions the tasks do not see, held only by
# the regulariser (curvature 2 w_reg), where a gradient of 1e-5 leaves up to 5e-4 rad of slack; the solves stopped
# anywhere in it, frame by frame (yumi_pair_omni, square2m, the cell's joint jerk norm p99: A 1010, B 1280 rad/s^3 at
# 1e-5; 202 / - at 1e-6; 21 / 58 at 1e-7), at the same iterations (A 0.81 against 0.83 a frame) and step time.
ik: {w_err: 1000.0, w_reg: 0.01, w_lim: 10000.0, max_iterations: 10, residual: 1.0e-7,
     limit_margin: 0.05, free_angle_bound_deg: 45.0, regularization: rest}
manipulability: {dt: 0.005, theta_m: 0.001, damping: 1.0e-4}
# Scenario D: ur5_trio's values, except switching (see ur5_trio.yaml for why).
free_angle: {formulation: objective, objective_gain: 0.01, max_rate_deg_s: 60.0, max_accel_deg_s2: 120.0,
             max_jerk_deg_s3: 600.0, switching: false, switch_margin: 0.1, switch_valley: 0.15}
# The bases carry the reach along (travel 10 m).
workspace: {min: [-8.0, -8.0, 0.15], max: [8.0, 8.0, 0.45]}
