"""The simulator's mobile bases (real pybullet): moved kinematically at their velocity bounds, a differential
drive never sideways, the arm on top where Pinocchio puts it."""

import numpy as np
import pytest

from kinematics.cell_model import CellModel
from services.simulator.world import LOST_TIME_SHARE, World


@pytest.mark.parametrize("name", ["ur5_trio_omni", "ur5_trio_diffdrive"])
def test_bases_go_to_their_command_at_their_bounds_and_carry_the_arm(name):
    cell = CellModel.load(name)
    with World(cell, gravity=False) as world:
        a = cell.arms[0]
        goal = cell.rest_q[a.q_idx].copy()
        goal[:3] += [0.3, 0.1, 0.4]
        world.command(a.name, goal)
        path = []
        for _ in range(1500):
            world.step()
            path.append(world.joint_state(a.name)[0][:3].copy())
        path = np.array(path)
        steps = np.diff(np.vstack([cell.rest_q[a.base_idx], path]), axis=0)
        v_lin, v_yaw = a.mobile_base.velocity
        assert np.abs(steps[:, :2]).max() <= v_lin * world.time_step * (1 + 1e-9)
        assert np.abs(steps[:, 2]).max() <= v_yaw * world.time_step * (1 + 1e-9)
        mid = path[:-1, 2] + 0.5 * np.diff(path[:, 2])
        sideways = np.cos(mid) * np.diff(path[:, 1]) - np.sin(mid) * np.diff(path[:, 0])
        if a.mobile_base.kind == "diff_drive":
            assert np.abs(sideways).max() < 1e-12
            assert path[-1, 2] == pytest.approx(goal[2], abs=1e-9)  # it turns to the commanded heading
        else:
            np.testing.assert_allclose(path[-1], goal[:3], atol=1e-9)
        q = cell.rest_q.copy()
        q[a.q_idx] = world.joint_state(a.name)[0]
        expected = cell.tool_poses(q)[0]
        np.testing.assert_allclose(world.tool_pose(a.name).translation, expected.translation, atol=2e-3)


def test_the_page_is_told_which_robots_ride_a_base_and_how_they_are_mounted():
    from services.input_bridge.config import BridgeConfig
    from services.input_bridge.site import cell_description

    cases = (
        ("ur5_trio_omni", "omni", 0.0),
        ("ur5_trio_diffdrive", "diff_drive", 0.0),
        ("ur5_trio", None, 0.0),
        ("yumi_pair_omni", "omni", 0.1),  # on its foot, both arms under one robot the base places
        ("yumi_pair_diffdrive", "diff_drive", 0.1),
    )
    for name, kind, height in cases:
        cell = CellModel.load(name)
        description, _, _ = cell_description(BridgeConfig.for_cell(cell.config), pairing_required=True)
        for robot in description["robots"]:
            assert robot.get("mobile_base") == kind
            if kind:
                assert robot["mount"] == {"xyz": [0.0, 0.0, height], "quat_xyzw": [0.0, 0.0, 0.0, 1.0]}
        for arm in description["arms"]:
            assert "base_x" not in arm["joint_names"]  # the URDF's joints; base joints arrive in the messages


@pytest.mark.parametrize("name", ["ur5_trio_omni", "yumi_pair_omni"])
def test_the_rerun_view_and_the_report_follow_the_bases(tmp_path, name):
    from analysis.report import analyze_path
    from analysis.view import view
    from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory
    from services.planner.replay import replay
    from services.runtime.mcap_log import read_log
    from tests.test_view import column, rrd

    full = load_trajectory("carry")
    n = 600  # 4.2 s: the payload 0.8 m along x, starting its turn
    cut = Trajectory("carry_4s", full.t[:n].copy(), full.position[:n].copy(), full.quat_xyzw[:n].copy())
    log = tmp_path / "carry_4s_B.mcap"
    replay(save_trajectory(cut, tmp_path / "carry_4s.csv"), name, "B", log, progress=False)
    run = analyze_path(log)
    assert run.metrics["pos_err_mm"]["p99"] < 1.0
    assert all(b["path_m"] > 0.5 for b in run.metrics["bases"].values())
    assert run.metrics["manipulability_with_base"]["mean"] > run.metrics["manipulability"]["mean"]
    out = tmp_path / "run.rrd"
    view(log, out)
    _, _, batches = rrd(out)
    cell = CellModel.load(name)
    commands = read_log(log).by_arm("command")
    for a in cell.arms:
        sticks = column(batches[f"/world/arms/{a.name}/links"], "LineStrips3D:strips")
        for k in (0, len(sticks) - 1):
            start = np.array(sticks[k][0][0])
            np.testing.assert_allclose(start[:2], commands[a.name][k].q[:2], atol=1e-6)  # the stick rides the base


def test_a_diff_drive_base_behind_its_commands_still_reaches_them_without_moving_sideways():
    """A simulator that fell behind (its newest command several arcs on along a turning path) drives along the arc
    through the commanded position and turns there; dropping the chord's sideways part instead left the base
    beside its path for good (live, up to 0.11 m)."""
    cell = CellModel.load("ur5_trio_diffdrive")
    with World(cell, gravity=False) as world:
        a = cell.arms[0]
        q = cell.rest_q[a.q_idx].copy()
        start = q[:3].copy()
        # 0.3 s of a base at 0.3 m/s turning ever faster (up to 2 rad/s), commanded in one go
        t = np.linspace(0, 0.3, 44)
        yaw = start[2] + t**2 / 0.3
        q[:3] = [start[0] + np.trapezoid(0.3 * np.cos(yaw), t), start[1] + np.trapezoid(0.3 * np.sin(yaw), t), yaw[-1]]
        world.command(a.name, q)
        path = [start]
        for _ in range(1000):
            world.step()
            path.append(world.joint_state(a.name)[0][:3].copy())
        path = np.array(path)
        np.testing.assert_allclose(path[-1], q[:3], atol=1e-9)
        d = np.diff(path, axis=0)
        mid = path[:-1, 2] + 0.5 * d[:, 2]
        assert np.abs(np.cos(mid) * d[:, 1] - np.sin(mid) * d[:, 0]).max() < 1e-12
        v_lin, v_yaw = a.mobile_base.velocity
        assert np.abs(d[:, :2]).max() <= v_lin * world.time_step * (1 + 1e-9)
        assert np.abs(d[:, 2]).max() <= v_yaw * world.time_step * (1 + 1e-9)


def test_a_base_makes_up_the_time_its_stalled_loop_dropped_and_no_more():
    """The service tells the world the real time an overrun dropped (World.lost): the bases drive it on top of the
    next steps, at most LOST_TIME_SHARE more a step, so a base behind its command catches up that much sooner."""
    cell = CellModel.load("ur5_trio_diffdrive")
    a = cell.arms[0]
    goal = cell.rest_q[a.q_idx].copy()
    goal[0] += 0.3  # straight ahead: 0.2 s at its 1.5 m/s
    arrived = {}
    for lost in (0.0, 0.1):
        with World(cell, gravity=False) as world:
            world.command(a.name, goal)
            world.lost(lost)
            xs = [cell.rest_q[a.q_idx][0]]
            for _ in range(400):
                world.step()
                xs.append(world.joint_state(a.name)[0][0])
            xs = np.array(xs)
            v_lin = a.mobile_base.velocity[0]
            assert np.diff(xs).max() <= (1 + LOST_TIME_SHARE) * v_lin * world.time_step * (1 + 1e-9)
            assert xs[-1] == pytest.approx(goal[0], abs=1e-12)
            arrived[lost] = int(np.argmax(xs >= goal[0] - 1e-12))
    # 0.1 s made up at 1.5 m/s: 0.1 s sooner
    assert arrived[0.0] - arrived[0.1] == pytest.approx(0.1 / world.time_step, abs=2)
