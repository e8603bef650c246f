"""follow_turn (schemas/cell.py, services/planner/core/heading.py): where a differential-drive base stands while
the payload turns relative to it; yumi_pair_diffdrive's scenario A on carry's quarter turn (docs/mobile_bases.md)."""

import numpy as np
import pinocchio as pin
import pytest

from kinematics.cell_model import CellModel, se3_from_xyz_quat
from kinematics.trajectory import load_trajectory
from schemas.cell import CellConfig, MobileBaseConfig, load_cell_file
from services.planner.core.heading import HeadingPlanner
from services.planner.core.planner import Planner

CELL = "yumi_pair_diffdrive"
DT = 1.0 / 144.0


def _without_follow_turn() -> CellModel:
    data = load_cell_file(CELL).model_dump(mode="json")
    for r in data["robots"]:
        r["mobile_base"]["follow_turn"] = None
    return CellModel(CellConfig.model_validate(data))


def _follow_turn_with(**change) -> CellModel:
    data = load_cell_file(CELL).model_dump(mode="json")
    for r in data["robots"]:
        r["mobile_base"]["follow_turn"].update(change)
    return CellModel(CellConfig.model_validate(data))


def _square2m_bases(cell: CellModel, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """The heading planner alone on square2m's first ``seconds``: the bases' poses (N, k, 3) and the payload's
    centre (N, 2)."""
    traj = load_trajectory("trajectories/square2m.csv")
    hp = HeadingPlanner.for_cell(cell)
    hp.reset(cell.rest_q[np.array([b.q_idx for b in cell.bases])])
    poses = []
    n = int(seconds * 144)
    for k in range(n):
        targets = cell.handle_targets(cell.home * se3_from_xyz_quat(traj.position[k], traj.quat_xyzw[k]))
        poses.append(hp.step_positions(np.array([t.translation for t in targets]), DT, targets))
    return np.array(poses), cell.home.translation[:2] + traj.position[:n, :2]


def _carry(cell: CellModel, seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Scenario A on carry's first ``seconds`` (the quarter turn and the start of its hold): per frame the
    handles' position errors [m] (N, A) and q (N, nq)."""
    traj = load_trajectory("trajectories/carry.csv")
    home = cell.home
    planner = Planner(cell, "A")
    planner.start()
    errs, qs = [], []
    for k in range(int(seconds * 144)):
        rel = se3_from_xyz_quat(traj.position[k], traj.quat_xyzw[k])
        out = planner.step(home * rel, DT)
        errs.append(out.pos_err)
        qs.append(out.q)
    return np.array(errs), np.array(qs)


@pytest.mark.slow
def test_scenario_a_holds_carrys_quarter_turn_that_the_handles_reference_lost():
    """Followed from its handles (the rest offset), a YuMi's base came to stand 0.43 m behind and 0.17 m beside the
    payload's centre at its quarter turn, out of A's reach: yumi_b_left lost its handle at t = 6 s (79.6 mm p99 over
    carry). With follow_turn the bases stand beside their handles and nearer (the cell file): every handle within
    0.5 mm over the whole of carry (measured 0.497 mm p99), no sideways motion, within the bases' bounds."""
    errs, qs = _carry(CellModel.load(CELL), 7.5)
    assert errs.max() < 1e-3
    cell = CellModel.load(CELL)
    for b in cell.bases:
        x = qs[:, b.q_idx]
        d = np.diff(x, axis=0)
        mid = x[:-1, 2] + 0.5 * d[:, 2]
        assert (np.abs(np.cos(mid) * d[:, 1] - np.sin(mid) * d[:, 0]) / DT).max() <= 1e-6
        assert (np.abs(d) / DT / cell.arms[b.arms[0]].velocity[:3]).max() <= 1.0
    old, _ = _carry(_without_follow_turn(), 7.5)
    assert old.max() > 20e-3


def test_a_payload_that_keeps_its_orientation_leaves_the_bases_as_without_it_to_the_bit():
    """A payload that never turns (square2m's, circle's) leaves the offsets at rest: the bases go where they went
    without follow_turn, to the bit, for as long as standing_window_deg does not bound their headings (it does at
    square2m's corners: their quarter turn overshot to 110 degrees)."""
    with_it, without = HeadingPlanner.for_cell(CellModel.load(CELL)), HeadingPlanner.for_cell(_without_follow_turn())
    cell = CellModel.load(CELL)
    start = cell.rest_q[np.array([b.q_idx for b in cell.bases])]
    for hp in (with_it, without):
        hp.reset(start)
    for k in range(600):
        payload = cell.home * pin.SE3(np.eye(3), np.array([0.3 * k * DT, 0.1 * np.sin(k * DT), 0.0]))
        targets = cell.handle_targets(payload)
        pos = np.array([t.translation for t in targets])
        np.testing.assert_array_equal(with_it.step_positions(pos, DT, targets), without.step_positions(pos, DT))


def test_a_payload_turning_in_place_moves_no_offset_and_travel_bounds_the_change():
    """The offset follows the payload's turn only as the handles travel (tan(slope_deg) times their planar travel a
    frame): turned in place, the bases' references stay; carried on, they move by no more than that."""
    cell = CellModel.load(CELL)
    hp = HeadingPlanner.for_cell(cell)
    hp.reset(cell.rest_q[np.array([b.q_idx for b in cell.bases])])
    rest = hp._offsets_now.copy()
    turned = cell.home * pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, np.pi / 2), np.zeros(3))
    targets = cell.handle_targets(turned)
    pos = np.array([t.translation for t in targets])
    for _ in range(50):
        hp.step_positions(pos, DT, targets)
    np.testing.assert_array_equal(hp._offsets_now, rest)
    np.testing.assert_allclose(hp._turned, np.pi / 2, atol=1e-9)
    slope = np.tan(np.deg2rad(cell.config.robots[0].mobile_base.follow_turn.slope_deg))
    for k in range(1, 700):
        moved = cell.home * pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, np.pi / 2), np.array([0.002 * k, 0.0, 0.0]))
        before = hp._offsets_now.copy()
        targets = cell.handle_targets(moved)
        hp.step_positions(np.array([t.translation for t in targets]), DT, targets)
        step = np.hypot(*(hp._offsets_now - before).T)
        assert np.all(step <= slope * 0.002 * (1 + 1e-9))
    # at a quarter turn: gain x the handles' sideways swing beside them, approach nearer the payload's centre
    f = cell.config.robots[0].mobile_base.follow_turn
    assert np.hypot(*(hp._offsets_now - rest).T) == pytest.approx(np.hypot((f.gain - 1) * hp._follow.r_h, f.approach))


def test_follow_turn_is_a_differential_drive_option_read_from_the_cell_file():
    with pytest.raises(ValueError, match="diff_drive bases only"):
        MobileBaseConfig(
            kind="omni",
            velocity=(1, 1),
            acceleration=(1, 1),
            weight=1,
            follow_turn={"gain": 2, "approach": 0.1, "slope_deg": 15, "window_deg": 85},
        )
    with pytest.raises(ValueError):
        MobileBaseConfig(
            kind="diff_drive",
            velocity=(1, 1),
            acceleration=(1, 1),
            weight=1,
            follow_turn={"gain": 0.5, "approach": 0.1, "slope_deg": 15, "window_deg": 85},
        )
    hp = HeadingPlanner.for_cell(CellModel.load(CELL))
    np.testing.assert_allclose(hp._follow.gain, 2.5)
    np.testing.assert_allclose(hp._follow.r_h, 0.2 * np.cos(np.deg2rad(30)), atol=1e-9)
    assert HeadingPlanner.for_cell(CellModel.load("ur5_trio_diffdrive"))._follow is None


@pytest.mark.parametrize("follow", [True, False])
def test_the_compiled_frame_from_the_ik_arrays_is_step_positions_to_the_bit(follow):
    """``step_arrays`` (the planner's: the targets as the IK takes them, one compiled call) drives the bases, turns
    the offsets and keeps the state as ``step_positions`` with the targets does, to the bit, while the payload
    turns and is carried (follow_turn's offsets and windows at work) and without follow_turn; a non-finite handle
    is refused with nothing moved."""
    cell = CellModel.load(CELL) if follow else _without_follow_turn()
    a, b = HeadingPlanner.for_cell(cell), HeadingPlanner.for_cell(cell)
    start = cell.rest_q[np.array([bs.q_idx for bs in cell.bases])]
    for hp in (a, b):
        hp.reset(start)
    for k in range(900):
        yaw = 0.6 * np.pi * min(1.0, k / 500)
        payload = cell.home * pin.SE3(pin.rpy.rpyToMatrix(0.0, 0.0, yaw), np.array([0.4 * k * DT, 0.0, 0.0]))
        targets = cell.handle_targets(payload)
        pos = np.array([t.translation for t in targets])
        rot_T = np.array([t.rotation.T for t in targets])
        np.testing.assert_array_equal(a.step_positions(pos, DT, targets), b.step_arrays(pos, rot_T, DT))
        for name in ("_state", "_ring", "_ring_dt", "_meta", "_turned", "_windows", "_offsets_now", "_handles"):
            np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
        if follow:
            np.testing.assert_array_equal(a._last_handles, b._last_handles)
    assert not follow or np.any(b._offsets_now != b.offsets)
    before = b.pose
    bad = pos.copy()
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        b.step_arrays(bad, rot_T, DT)
    with pytest.raises(ValueError, match="dt must be"):
        b.step_arrays(pos, rot_T, float("nan"))
    np.testing.assert_array_equal(b.pose, before)


def test_the_band_keeps_a_base_turning_with_its_handles_to_its_right_from_driving_into_them():
    """square2m's first corner: yumi_a turns counter-clockwise (forwards), its handles coming to its right. Without
    the band its arc took it 0.094 m nearer its handles than its reference (the rest distance, 0.6 m to the
    payload's centre) and its heading to 100 degrees; with band_m (band_side right) no nearer than the band and no
    further round than 95 degrees. yumi_b, its handles on its left there, goes as without it, to the bit."""
    cell = CellModel.load(CELL)
    band = cell.config.robots[0].mobile_base.follow_turn.band_m
    poses, centre = _square2m_bases(cell, 20.0)
    old, _ = _square2m_bases(_follow_turn_with(band_m=None), 20.0)
    corner = slice(int(9.3 * 144), 13 * 144)

    def nearer(p: np.ndarray) -> float:
        return float((0.6 - (centre[corner, 0] - p[corner, 0, 0])).max())

    assert nearer(poses) <= band
    assert np.degrees(poses[corner, 0, 2]).max() <= 95.0
    assert nearer(old) > 0.09
    assert np.degrees(old[corner, 0, 2]).max() > 100.0
    np.testing.assert_array_equal(poses[:, 1], old[:, 1])


@pytest.mark.slow
def test_scenario_a_holds_square2ms_first_corner():
    """The real planner, scenario A, square2m to past its first corner (13 s): without the band yumi_a_right lost
    its handle there (5.9 mm, joints 2_r and 5_r on their margins, the whole run's p99 5.42 mm); with it every
    handle within 1.6 mm (the whole run's worst handle p99 1.52 mm, docs/mobile_bases.md)."""

    def run(cell: CellModel) -> np.ndarray:
        traj = load_trajectory("trajectories/square2m.csv")
        planner = Planner(cell, "A")
        planner.start()
        return np.array(
            [
                planner.step(cell.home * se3_from_xyz_quat(traj.position[k], traj.quat_xyzw[k]), DT).pos_err
                for k in range(13 * 144)
            ]
        )

    assert run(CellModel.load(CELL)).max() < 1.6e-3
    assert run(_follow_turn_with(band_m=None))[:, 1].max() > 5e-3
