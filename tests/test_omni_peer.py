"""pink's OmniwheelTask peer on ur5_trio_omni (real pinocchio, real pink): its wheeled model has our tool frames,
every wheel rolls without slipping in pink's solution, the wheels leave the base free, and its runs are in the
mobile report."""

import json

import numpy as np
import pinocchio as pin
import pytest

from analysis import omni_peer
from analysis.omni_peer import WHEEL_RADIUS_M, OmniPeer, WheeledCell, pink_planner
from analysis.pink_peer import PinkPlanner
from bench.common import payload_poses
from kinematics.cell_model import CellModel
from services.planner.core.planner import Planner

FRAMES = 432  # 3 s of carry: 1 s still, then the bases speed up along x


@pytest.fixture(scope="module")
def omni():
    return CellModel.load("ur5_trio_omni")


@pytest.fixture(scope="module")
def q0(omni):
    return Planner(omni, "A").start()


def test_the_wheeled_model_has_our_frames_at_the_same_q(omni, rng, random_q):
    wheeled = WheeledCell(omni)
    assert wheeled.nq == omni.nq + 3 * len(omni.arms)
    ours, theirs = omni.model.createData(), wheeled.model.createData()
    for _ in range(5):
        q = random_q(omni, rng)
        pin.framesForwardKinematics(omni.model, ours, q)
        pin.framesForwardKinematics(wheeled.model, theirs, wheeled.q(q, rng.uniform(-10, 10, len(wheeled.wheels))))
        for i in range(len(omni.model.frames)):  # every frame of ours, the tools and the base mounts among them
            assert wheeled.model.frames[i].name == omni.model.frames[i].name
            np.testing.assert_allclose(theirs.oMf[i].homogeneous, ours.oMf[i].homogeneous, rtol=0, atol=1e-12)
        for a, M in zip(omni.arms, wheeled.tool_poses(wheeled.q(q))):
            np.testing.assert_allclose(M.homogeneous, ours.oMf[a.tool_frame].homogeneous, rtol=0, atol=1e-12)


def test_only_omnidirectional_bases_get_wheels():
    with pytest.raises(ValueError, match="every mobile base omnidirectional"):
        WheeledCell(CellModel.load("ur5_trio_diffdrive"))
    assert isinstance(pink_planner(CellModel.load("ur5_trio")), PinkPlanner)  # fixed cells keep their peer


def test_every_wheel_rolls_without_slipping_in_pinks_solution(omni, q0):
    """By OmniwheelTask's definition, checked with pinocchio's own frame velocities rather than pink's Jacobian:
    the wheel's point at the floor contact does not move along its floor frame's x (the rolling direction), the hub
    stays a wheel radius above the floor; along y (the axle, the rollers) it may move, and does."""
    peer = OmniPeer(omni, q0)
    model, data = peer.wheeled.model, peer.wheeled.model.createData()
    rolling_worst, lateral_best, spin_best = 0.0, 0.0, 0.0
    for pose in payload_poses(omni, "carry", FRAMES):
        peer.step(pose)
        q, v = peer.q_solved, peer.velocity
        pin.forwardKinematics(model, data, q, v)
        pin.updateFramePlacements(model, data)
        for wheel in peer.wheeled.wheels:
            hub = model.getFrameId(wheel.hub_frame)
            floor = data.oMf[model.getFrameId(wheel.floor_frame)]
            twist = pin.getFrameVelocity(model, data, hub, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            contact = twist.linear + np.cross(twist.angular, np.array([0.0, 0.0, -WHEEL_RADIUS_M]))
            in_floor = floor.rotation.T @ contact
            rolling_worst = max(rolling_worst, abs(in_floor[0]), abs(in_floor[2]))
            lateral_best = max(lateral_best, abs(in_floor[1]))
            spin_best = max(spin_best, abs(v[wheel.v_idx]))
            height = floor.actInv(data.oMf[hub]).translation[2]
            assert height == pytest.approx(WHEEL_RADIUS_M, abs=1e-12)
        assert peer.rolling_residual() < 1e-9
    assert peer.failures == 0
    assert rolling_worst < 1e-9  # m/s
    assert lateral_best > 0.05 and spin_best > 0.5  # the bases moved: wheels spun, rollers slid


def test_unbounded_wheels_leave_the_base_and_arms_free(omni, q0, monkeypatch):
    """A three-omniwheel base is holonomic: the same QP with no wheels at all gives the same cell q."""
    wheeled = OmniPeer(omni, q0)
    monkeypatch.setattr(omni_peer, "WHEELS_PER_BASE", 0)
    bare = OmniPeer(omni, q0)
    assert bare.wheeled.nq == omni.nq and not bare.rolling
    for pose in payload_poses(omni, "carry", FRAMES):
        wheeled.step(pose)
        bare.step(pose)
        np.testing.assert_allclose(wheeled.wheeled.cell_q(wheeled.configuration.q), bare.configuration.q, atol=1e-6)


def test_the_peer_runs_a_piece_of_carry_into_the_mobile_report(tmp_path):
    from analysis.mobile import write_report
    from analysis.report import analyze_path
    from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory
    from services.planner.replay import replay

    full = load_trajectory("carry")
    cut = Trajectory("carry_3s", full.t[:FRAMES].copy(), full.position[:FRAMES].copy(), full.quat_xyzw[:FRAMES].copy())
    csv = save_trajectory(cut, tmp_path / "carry_3s.csv")
    runs = []
    for scenario, factory in (("A", None), ("pink", pink_planner)):
        log = tmp_path / f"carry_3s_{scenario}.mcap"
        replay(csv, "ur5_trio_omni", scenario, log, progress=False, planner_factory=factory)
        runs.append(analyze_path(log))
    write_report(runs, tmp_path)
    report = json.loads((tmp_path / "mobile.json").read_text())
    (ours,) = [r for r in report["runs"] if r["scenario"] == "A"]
    (peer,) = [r for r in report["runs"] if r["scenario"] == "pink"]
    assert peer["cell"] == "ur5_trio_omni" and peer["frames"] == FRAMES
    assert peer["pos_err_mm"]["p99"] < 1.0 and peer["targets"] == {"mean_le_1mm": True, "p99_le_5mm": True}
    assert all(b["path_m"] > 0.2 for b in peer["bases"].values())  # its bases carried the arms
    assert all(use <= 1.0 + 1e-9 for use in peer["base_velocity_use"].values())
    assert peer["manipulability_with_base"]["mean"] > peer["manipulability"]["mean"] > 0
    for key in ("jerk", "frame_time_ms"):
        assert np.isfinite(peer[key]["p99"]) and np.isfinite(ours[key]["p99"])
    # the same task as our A (full pose, the same weight on the rest pose): the same m at the same targets
    assert peer["manipulability"]["mean"] == pytest.approx(ours["manipulability"]["mean"], rel=1e-3)
    table = (tmp_path / "mobile.md").read_text()
    assert "| ur5_trio_omni | carry_3s | pink |" in table
