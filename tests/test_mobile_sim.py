"""The simulator's mobile bases (real pybullet): moved kinematically at their velocity bounds, a differential
drive never sideways, the arm on top where Pinocchio puts it."""

import numpy as np
import pytest

from kinematics.cell_model import CellModel
from services.simulator.world import World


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
