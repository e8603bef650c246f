"""The oracle behind the 1.05 x B statement (analysis/d_oracle.py): each frame's best fixed free angle within the
bound gives the UR5 more mean m than B (m along the UR5's free angle is highest at the bounds, which the grid
holds)."""

from analysis import d_oracle
from kinematics.cell_model import CellModel


def test_the_best_fixed_free_angle_beats_b_on_a_short_stretch_of_the_circle(monkeypatch):
    full = d_oracle.payload_poses
    monkeypatch.setattr(d_oracle, "payload_poses", lambda cell, trajectory: full(cell, trajectory)[:60])
    r = d_oracle.oracle(CellModel.load("ur5_trio"), "circle", step_deg=15.0)
    assert r["ratio"] > 1.0 and r["oracle_m_mean"] > r["B_m_mean"] > 0.0
