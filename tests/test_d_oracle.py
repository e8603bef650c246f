"""The oracle behind the 1.05 x B statement (analysis/d_oracle.py): each frame's best fixed free angle within the
bound gives the UR5 more mean m than B (m along the UR5's free angle is highest at the bounds, which the grid
holds)."""

import numpy as np

from analysis import d_oracle
from kinematics.cell_model import CellModel


def test_the_best_fixed_free_angle_beats_b_on_a_short_stretch_of_the_circle(monkeypatch):
    full = d_oracle.payload_poses
    monkeypatch.setattr(d_oracle, "payload_poses", lambda cell, trajectory: full(cell, trajectory)[:60])
    r = d_oracle.oracle(CellModel.load("ur5_trio"), "circle", step_deg=15.0)
    assert r["ratio"] > 1.0 and r["oracle_m_mean"] > r["B_m_mean"] > 0.0


def test_b_rests_on_the_bound_so_a_wider_bound_lifts_b_with_the_oracle(monkeypatch):
    """Issue 9's question, on a short stretch: B's free angle sits at -bound (its rest-pose regulariser pulls past
    it), so widening the bound all scenarios share raises B's m by as much as the best fixed angle's, and the
    oracle's edge over B under the same bound does not grow."""
    full = d_oracle.payload_poses
    monkeypatch.setattr(d_oracle, "payload_poses", lambda cell, trajectory: full(cell, trajectory)[:60])
    cell = CellModel.load("ur5_trio")
    g = d_oracle.grid(cell, "circle", step_deg=15.0, span_deg=60.0)
    m_b60, phi_b60 = d_oracle.b_run(d_oracle.cell_with_bound("ur5_trio", 60.0), "circle")
    m_b45, phi_b45 = d_oracle.b_run(cell, "circle")
    np.testing.assert_array_equal(m_b45, g.m_b)
    assert np.all(np.abs(phi_b45 + 45.0) < 0.5) and np.all(np.abs(phi_b60 + 60.0) < 0.5)
    at45, at60 = d_oracle.at_bound(g, 45.0), d_oracle.at_bound(g, 60.0, m_b60)
    assert at60["B_same_bound_m_mean"] > 1.03 * at45["B_m_mean"]
    assert at60["oracle_m_mean"] > at45["oracle_m_mean"]
    assert at60["ratio_same_bound"] <= at45["ratio"] + 1e-3
    # B is the grasp held at -bound: the grid's solution there has B's m, at either bound
    for bound, m_b in ((45.0, m_b45), (60.0, m_b60)):
        k = int(np.argmin(np.abs(g.angles_deg + bound)))
        np.testing.assert_allclose(g.m[:, k], m_b, rtol=2e-3)
