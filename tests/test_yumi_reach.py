"""analysis/yumi_reach.py: a YuMi's arms, its differential-drive base held on its rest line, against the payload's
turn relative to it, pose by pose and continued from the planner's start (docs/mobile_bases.md)."""

import numpy as np

from analysis.yumi_reach import R_REST, Reach, continued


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


def test_continued_from_the_start_the_right_wrist_stops_the_turn_at_about_a_third():
    c = continued(Reach("B"), 0.18, 1.0)
    assert 20.0 <= c["lost_at_deg"] <= 45.0
    assert "yumi_joint_6_r" in c["joints_at_limits"]
