"""Collision clearance in the simulator's world (analysis/clearance.py), and the UR5 geometry behind keeping the
free-angle bound at 45 degrees (docs/results.md, "Would a wider bound help?"): turning the grasp about the bar
towards positive angles brings the wrist into the payload within ~60 degrees, the negative side stays clear to
~100."""

import numpy as np
import pinocchio as pin
import pytest

from analysis.clearance import Checker, MeshPayload, along
from kinematics.cell_model import CellModel
from services.planner.core.ik import CellIK


@pytest.fixture(scope="module")
def cell():
    return CellModel.load("ur5_trio")


def turned(cell: CellModel, ik: CellIK, q0: np.ndarray, angles_deg) -> np.ndarray:
    """The fully constrained IK at home with each handle target turned about its bar, walked out from q0."""
    targets, q, out = cell.handle_targets(cell.home), q0, []
    for a in angles_deg:
        turn = pin.SE3(pin.rpy.rpyToMatrix(np.deg2rad(a), 0, 0), np.zeros(3))
        r = ik.solve([t * turn for t in targets], q, cell.rest_q, free=False, max_iterations=100)
        assert r.pos_err.max() < 1e-3
        q = r.q
        out.append(q)
    return np.array(out)


def test_the_grasp_turned_past_60_degrees_puts_a_ur5_wrist_into_the_payload_and_minus_90_does_not(cell):
    ik = CellIK(cell)
    q0 = ik.solve(cell.handle_targets(cell.home), cell.rest_q, cell.rest_q, free=False, max_iterations=300).q
    plus = turned(cell, ik, q0, range(10, 71, 10))  # +10 .. +70
    minus = turned(cell, ik, q0, range(-10, -91, -10))  # -10 .. -90
    checker = Checker(cell)
    try:
        at0, where0 = checker.frame(q0, cell.home)
        at70, where70 = checker.frame(plus[-1], cell.home)
        at90, _ = checker.frame(minus[-1], cell.home)
    finally:
        checker.close()
    # the nominal grasp: the wrist's flange sits handle_offset (50 mm) off the sphere, less the mesh's lip
    assert np.all((at0["payload"] > 0.03) & (at0["payload"] < 0.05)), at0["payload"]
    assert set(where0["payload"]) == {"wrist_3_link"}
    assert np.all(at70["payload"] < -0.01) and set(where70["payload"]) == {"wrist_1_link"}
    assert np.all(at90["payload"] > 0.0)
    # the three arms stay far apart, and nothing reaches the floor, on either side
    for d in (at0, at70, at90):
        assert np.all(d["arms"] > 0.05) and np.all(d["floor"] > 0.0)
    # the exact meshes (coal) agree where the links are convex, and the +70 grasp is inside the payload with them too
    mesh = MeshPayload(cell)
    m0, w0 = mesh.frame(q0, cell.home)
    np.testing.assert_allclose(m0, at0["payload"], atol=0.003)
    assert set(w0) == {"wrist_3_link"}
    m70, w70 = mesh.frame(plus[-1], cell.home)
    assert np.all(m70 < 0.0) and np.all(m70 >= at70["payload"]) and set(w70) == {"wrist_1_link"}
    assert np.all(mesh.frame(minus[-1], cell.home)[0] > 0.0)


def test_clearance_along_a_run_reports_the_worst_frame_and_link(cell):
    ik = CellIK(cell)
    q0 = ik.solve(cell.handle_targets(cell.home), cell.rest_q, cell.rest_q, free=False, max_iterations=300).q
    q = np.vstack([q0[None], turned(cell, ik, q0, range(10, 71, 10))])
    c = along(cell, q, [cell.home] * len(q), every=2)  # frames 0, 2, 4, 6 (+60)
    assert c.dist["payload"].shape == (4, 3)
    frame, arm, link = c.worst["payload"]
    assert frame == 6 and link == "wrist_1_link" and arm in {a.name for a in cell.arms}
    assert c.dist["payload"][0].min() > c.dist["payload"][-1].min()
    with pytest.raises(ValueError, match="payload poses"):
        along(cell, q, [cell.home])
