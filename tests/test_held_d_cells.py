"""The UR5 cells' D kept on B's side of the grasp (docs/mobile_bases.md, "D held to B's side"): the mobile trios
held to free_angle.range_deg [-45, -40], the ring without side switches; and on a base the heading planner holds
(the diff-drive trio), the free rotation is taken over the joints the IK moves."""

import numpy as np
import pytest

from analysis.d_candidates import DT, payload_poses
from kinematics import self_contact as sc
from kinematics.cell_model import CellModel
from services.planner.core.planner import Planner

CELLS = ("ur5_ring8", "ur5_trio_omni", "ur5_trio_diffdrive")


@pytest.mark.parametrize("name", CELLS)
def test_the_cells_keep_d_on_bs_side(name):
    fa = CellModel.load(name).config.free_angle
    assert not fa.switching
    if name == "ur5_ring8":  # no range: the objective climbs on the side it starts on (the cell file says why)
        assert fa.formulation == "objective" and fa.range_deg is None
    else:
        assert fa.formulation == "state" and fa.range_deg == (-45.0, -40.0)


def _run(cell: CellModel, scenario: str, trajectory: str, frames: slice) -> tuple[np.ndarray, np.ndarray, float]:
    """(free angles (N, A) [deg], the arms' own m (N, A), the smallest own-link distance [m])."""
    p = Planner(cell, scenario)  # type: ignore[arg-type]
    p.start()
    pairs = sc.cell_self_pairs(cell)
    fa, m, closest = [], [], np.inf
    for pose in payload_poses(cell, trajectory)[frames]:
        out = p.step(pose, DT * (frames.step or 1))
        fa.append(np.rad2deg(out.free_angle))
        m.append(out.manipulability if out.manipulability_arm is None else out.manipulability_arm)
        closest = min(closest, float(sc.distances(pairs, out.q).min()))
    return np.array(fa), np.array(m), closest


def test_on_held_bases_d_climbs_to_bs_m():
    """ur5_trio_diffdrive's bases are held by the heading planner while the IK solves the arms. Taken over the
    bases' columns too, the slope of log m pointed along a motion the arm cannot make, and D held to [-45, -40]
    climbed to -41..-40 degrees, 1.3 % of m under B's on circle; over the arm's joints it goes to -45 as B's."""
    cell = CellModel.load("ur5_trio_diffdrive")
    fa, m, _ = _run(cell, "D", "circle", slice(0, 1500))
    _, m_b, _ = _run(cell, "B", "circle", slice(0, 1500))
    assert np.all(fa >= -45.0 - 0.06) and np.all(fa <= -40.0 + 0.06)
    assert np.median(fa[300:]) < -44.0, np.median(fa[300:], axis=0)
    assert m.mean() >= 0.998 * m_b.mean(), (m.mean(), m_b.mean())


def test_d_on_the_ring_stays_on_bs_side_and_clear_of_its_own_links_on_teleop():
    """Switching sides, D's solution on the ring had ur5_6's forearm in its wrist_2 from frame 864 of teleop (the
    table: 0 mm); without switches every arm starts at -45 degrees, never crosses to the + side, and keeps B's
    clearance over the first 20 s."""
    cell = CellModel.load("ur5_ring8")
    fa, _, closest = _run(cell, "D", "teleop", slice(0, 2880, 2))
    assert np.all(fa[0] < -44.0) and np.all(fa < 0.0), fa.max(axis=0)
    assert closest > 0.010, closest
