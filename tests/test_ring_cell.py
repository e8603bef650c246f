"""The 8-arm cell (cells/ur5_ring8.yaml): its layout, handles in reach, the solver on its grasp along the
bundled trajectories, and a replay of it measured by the report."""

import numpy as np
import pytest
from test_cells import test_handles_sit_on_the_equator_facing_their_arm as handles_face_their_arms

from analysis.report import analyze_path
from bench.common import DT, payload_poses
from kinematics.cell_model import CellModel
from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory
from services.planner.core.planner import Planner
from services.planner.replay import replay

NAME = "ur5_ring8"


@pytest.fixture(scope="module")
def ring() -> CellModel:
    return CellModel.load(NAME)


def test_eight_ur5_on_a_ring_facing_the_centre(ring):
    assert len(ring.arms) == 8 and ring.nq == 48
    bases = np.array([r.base.xyz[:2] for r in ring.config.robots])
    np.testing.assert_allclose(np.linalg.norm(bases, axis=1), 1.1, atol=1e-5)
    for robot, xy in zip(ring.config.robots, bases):
        yaw = np.deg2rad(robot.base.rpy_deg[2])
        assert np.array([np.cos(yaw), np.sin(yaw)]) @ (-xy / np.linalg.norm(xy)) == pytest.approx(1.0, abs=1e-6)
    gaps = np.linalg.norm(bases - np.roll(bases, 1, axis=0), axis=1)
    assert gaps.min() > 0.8  # neighbours' bases 0.84 m apart
    bottom = ring.config.payload.home.xyz[2] - ring.config.payload.diameter / 2
    assert bottom > 0.0  # the sphere clears the floor


def test_handles_face_their_arms(ring):
    handles_face_their_arms(ring)


@pytest.mark.parametrize("trajectory", ["circle", "teleop"])
@pytest.mark.parametrize("scenario", "ABCD")
def test_every_arm_holds_its_handle_from_home_along_the_trajectory(ring, scenario, trajectory):
    planner = Planner(ring, scenario)
    planner.start()
    poses = payload_poses(ring, trajectory)[::4][:600]  # every 4th frame of the first ~17 s: larger steps
    err = np.array([float(planner.step(p, 4 * DT).pos_err.max()) for p in poses])
    if scenario == "A" and trajectory == "teleop":
        # the full pose held (A) takes one arm through its wrist singularity on part of teleop (m -> 0): a few
        # frames miss by millimetres, as the YuMi's do on the circle; the free rotation of B-D avoids it
        assert np.mean(err > 1e-3) < 0.05 and err.max() < 0.02, f"A teleop: {np.mean(err > 1e-3):.3f}, {err.max()}"
        return
    assert err.max() < 1e-3, f"{scenario} {trajectory}: worst solver position error {err.max() * 1e3:.3f} mm"


def test_a_replay_of_it_is_measured_by_the_report(ring, tmp_path):
    full = load_trajectory("circle")
    n = 145
    cut = Trajectory("circle_1s", full.t[:n].copy(), full.position[:n].copy(), full.quat_xyzw[:n].copy())
    src = save_trajectory(cut, tmp_path / "circle_1s.csv")
    s = replay(src, NAME, "D", tmp_path / "ring.mcap", progress=False, limit_commands=True)
    assert s["frames"] == n and s["unreached_frames"] == 0
    run = analyze_path(tmp_path / "ring.mcap")
    assert run.cell == NAME and run.arms == [a.name for a in ring.arms] and run.frames == n
    assert run.to_json()["per_arm"].keys() == set(run.arms)
    assert max(v["pos_err_mm"]["mean"] for v in run.to_json()["per_arm"].values()) < 5.0
