"""Scenario D held to a range of the free angle (free_angle.range_deg): on the UR5 the side of the grasp where the
arm's own links meet under a tilting payload stays out of reach (docs/results.md, "Where a UR5's own links
meet"), and a bad range names its field."""

import numpy as np
import pytest
import yaml

from analysis.d_candidates import payload_poses
from kinematics import self_contact as sc
from kinematics.cell_model import CellModel
from schemas.cell import CellFileError, load_cell_file
from services.planner.core.planner import Planner

DT = 1.0 / 144.0


def _ur5_trio_held(span: tuple[float, float]) -> CellModel:
    cfg = load_cell_file("ur5_trio")
    fa = cfg.free_angle.model_copy(update={"range_deg": span, "switching": False})
    return CellModel(cfg.model_copy(update={"free_angle": fa}))


def test_d_held_to_bs_side_stays_there_and_clear_of_its_own_links_on_teleop():
    """Unheld, D's UR5 arms take the +45 degree side and bring forearm and wrist_2 into contact on teleop
    (the tables: under 0.5 mm in 245-274 frames on the UR5 cells); held to [-45, -40] every frame's free angle
    stays in the range and the pairs keep B's clearance, with D's tracking. That is the cell file's D."""
    cell = CellModel.load("ur5_trio")
    assert cell.config.free_angle.range_deg == (-45.0, -44.0) and not cell.config.free_angle.switching
    pairs = sc.cell_self_pairs(cell)
    d = Planner(cell, "D")
    d.start()
    lo, hi = np.deg2rad(-45.0), np.deg2rad(-40.0)
    closest, worst_err = np.inf, 0.0
    for pose in payload_poses(cell, "teleop")[::2]:
        out = d.step(pose, 2 * DT)
        assert np.all(out.free_angle >= lo - 1e-3) and np.all(out.free_angle <= hi + 1e-3), np.rad2deg(out.free_angle)
        closest = min(closest, float(sc.distances(pairs, out.q).min()))
        worst_err = max(worst_err, float(out.pos_err.max()))
    assert closest > 0.010  # B's side: 13.5 mm as meshes at the closest
    assert worst_err < 1e-4


def test_the_whole_bound_as_a_range_is_d_as_it_was():
    """A range equal to the IK's bound centres the controller on 0 with the bound's half width, so D's solutions
    are the same doubles as without one (the committed D figures stand), on circle's first second and a half."""
    cfg = load_cell_file("ur5_trio")
    plain_fa = cfg.free_angle.model_copy(update={"switching": False, "range_deg": None})
    plain = CellModel(cfg.model_copy(update={"free_angle": plain_fa}))
    whole = _ur5_trio_held((-45.0, 45.0))
    a, b = Planner(plain, "D"), Planner(whole, "D")
    assert b._phi_c == 0.0 and b.fa.bound == a.fa.bound
    a.start()
    b.start()
    for pose in payload_poses(plain, "circle")[72:288]:
        np.testing.assert_array_equal(a.step(pose, DT).q, b.step(pose, DT).q)


def _write(tmp_path, data) -> str:
    path = tmp_path / "cell.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


@pytest.mark.parametrize(
    ("free_angle", "message"),
    [
        ({"range_deg": [-45.0, -40.0], "switching": True}, "switching: false"),
        ({"range_deg": [-40.0, -45.0], "switching": False}, "low before high"),
        ({"range_deg": [-60.0, -40.0], "switching": False}, "ik.free_angle_bound_deg"),
        ({"range_deg": [-45.0], "switching": False}, "range_deg"),
        ({"range_deg": [-45.0, -40.0], "switching": False, "formulation": "objective"}, "formulation: state"),
    ],
)
def test_a_bad_range_names_its_field(tmp_path, free_angle, message):
    data = yaml.safe_load((load_cell_file.__globals__["CELLS_DIR"] / "ur5_trio.yaml").read_text())
    data["free_angle"].update(free_angle)
    with pytest.raises(CellFileError, match=message) as exc:
        load_cell_file(_write(tmp_path, data))
    assert "range_deg" in str(exc.value) or "free_angle" in str(exc.value)
