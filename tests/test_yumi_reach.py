"""analysis/yumi_reach.py: a YuMi's arms, its differential-drive base held on its rest line, against the payload's
turn relative to it, pose by pose and continued from the planner's start (docs/mobile_bases.md)."""

import numpy as np

from analysis.yumi_reach import R_REST, Reach, continued, corner


def test_the_rest_geometry_is_held_and_the_quarter_turn_is_reached_pose_by_pose_nearer_the_payload():
    reach = Reach("B")
    e, _ = reach.solve(R_REST, 0.0, [reach.start])
    assert e < 1e-3
    # at a quarter turn the payload's centre 0.42 m away: some start (a seeded search) holds both handles
    rng = np.random.default_rng(0)
    seeds = [
        np.clip(reach.rest + rng.normal(0, 0.8, reach.rest.shape), reach.cell.lower, reach.cell.upper)
        for _ in range(40)
    ]
    e90, _ = reach.solve(0.42, np.pi / 2, seeds, iterations=200)
    assert e90 < 1e-3
    # at the rest distance it is out of reach
    far, _ = reach.solve(R_REST, np.pi / 2, seeds, iterations=200)
    assert far > 5e-3


def test_continued_from_the_start_the_arms_take_the_quarter_turn():
    """Followed from the planner's start, 0.1 m nearer at a quarter turn: with the right wrists at rest at -180
    degrees (MoveIt home's, the cell file before) yumi_joint_6_r reached its limit at +32 degrees and the arms were
    620 mm off at +90; at rest at 0 they hold both handles there (0.79 mm)."""
    c = continued(Reach("B"), 0.1, 1.0)
    assert c["err_at_90_mm"] < 1.0


def test_turned_with_its_handles_coming_to_its_right_a_base_driven_into_them_loses_the_corner():
    """square2m's corners (analysis/yumi_reach.py's corner paths): in A, the base turned counter-clockwise with the
    payload's orientation kept, the continued arms hold past 100 degrees within 0.02 m of the rest distance and
    lose a handle before 95 at 0.1 m nearer (the heading planner's arc without follow_turn's band: 0.094 m)."""
    reach = Reach("A")
    near = corner(reach, 0.02, 1.0, step_deg=1.0)
    assert near["lost_at_deg"] is None or near["lost_at_deg"] > 100.0
    assert near["err_mm"]["100"] < 1.0
    into = corner(reach, 0.1, 1.0, step_deg=1.0)
    assert into["lost_at_deg"] is not None and into["lost_at_deg"] < 95.0
