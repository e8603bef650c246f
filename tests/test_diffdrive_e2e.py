"""``make run CELL=ur5_trio_diffdrive`` end to end with the simulated headset carrying square2m to its second
corner (the launcher, real zenoh, pybullet, the recorder's MCAP): the heading planner turns the bases at the
first corner, and the commands in the log never move a base sideways and keep its bounds."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from test_e2e import _finish, env, launch_argv

from kinematics.cell_model import CellModel
from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory

CELL = "ur5_trio_diffdrive"
# of square2m: 1 s still, the first side (+x), the corner, the second (+y) to rest at (2, 2), where the third
# starts at once; the cut holds there HOLD_S instead (a test input: the bundled trajectory is as generated)
SECONDS = 1.0 + 2 * (2.0 / 0.3 + 1.5)
HOLD_S = 1.5


@pytest.mark.slow
def test_the_diffdrive_cell_turns_at_the_corner_and_its_commands_never_move_a_base_sideways(tmp_path):
    full = load_trajectory("square2m")
    n = round(SECONDS * full.rate_hz) + 1
    hold = round(HOLD_S * full.rate_hz)
    t = np.r_[full.t[:n], full.t[n - 1] + np.arange(1, hold + 1) / full.rate_hz]
    pos = np.r_[full.position[:n], np.repeat(full.position[n - 1 : n], hold, axis=0)]
    quat = np.r_[full.quat_xyzw[:n], np.repeat(full.quat_xyzw[n - 1 : n], hold, axis=0)]
    np.testing.assert_allclose(pos[-1, :2], [2.0, 2.0], atol=1e-9)
    cut = save_trajectory(Trajectory("square2m_cut", t, pos, quat), tmp_path / "square2m_cut.csv")
    argv = launch_argv(tmp_path, "--trajectory", str(cut))
    argv[argv.index("--cell") + 1] = CELL
    proc = subprocess.run(argv, cwd=tmp_path, env=env(), capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, f"launcher exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    log = _finish(proc, tmp_path).log
    cell = CellModel.from_meta(log.cell_meta, log.urdf_texts)
    v, _, _ = cell.joint_limits()
    summary = {}
    for arm in cell.arms:
        commands = list(log.messages("command", arm.name))
        b = np.array([[m.msg.q[m.msg.names.index(j)] for j in arm.joint_names[:3]] for m in commands])
        t = np.array([m.msg.header.stamp_ns for m in commands]) * 1e-9
        d, dt = np.diff(b, axis=0), np.diff(t)
        ok = dt > 0
        mid = b[:-1, 2] + 0.5 * d[:, 2]
        sideways = np.abs(np.cos(mid) * d[:, 1] - np.sin(mid) * d[:, 0])[ok] / dt[ok]
        # (no acceleration here: second differences over the commands' live stamps carry their jitter;
        # tests/test_diffdrive_commands.py checks it on the same command path)
        use = np.max(np.abs(d[ok]) / dt[ok, None] / v[arm.base_idx])
        summary[arm.name] = (float(sideways.max()), float(use), float(b[-1, 2] - b[0, 2]))
        assert sideways.max() <= 1e-6, (arm.name, summary)  # m/s, the bound
        assert use <= 1.0 + 1e-6, (arm.name, summary)
        # a quarter turn at the corner (and what it overshot correcting its drift, held once the payload stopped)
        assert abs(abs(b[-1, 2] - b[0, 2]) - np.pi / 2) < 0.3, (arm.name, summary)
        np.testing.assert_allclose(b[-1, :2] - b[0, :2], [2.0, 2.0], atol=0.05)  # and along with the payload
    print("per base: largest sideways speed [m/s], velocity use, yaw turned [rad]:", summary)
    tracking = {}
    for i, arm in enumerate(cell.arms):
        handles = list(log.messages("handle_target", arm.name))
        t_handle = np.array([m.log_time_ns for m in handles])
        xyz_handle = np.array([m.msg.pose.position.as_list() for m in handles])
        q, err, t = cell.rest_q.copy(), [], []
        for m in log.messages("state", arm.name):
            if m.log_time_ns < t_handle[0]:
                continue
            q[arm.q_idx] = [m.msg.q[m.msg.names.index(j)] for j in arm.joint_names]
            k = int(np.searchsorted(t_handle, m.log_time_ns, side="right")) - 1
            err.append(np.linalg.norm(cell.tool_poses(q)[i].translation - xyz_handle[k]))
            t.append(m.log_time_ns)
        mm, ts = np.array(err) * 1e3, (np.array(t) - t[0]) * 1e-9
        still = ts > ts[-1] - 0.5
        tracking[arm.name] = (float(mm.mean()), float(np.median(mm)), float(mm.max()), float(mm[still].max()))
    # while the payload moves, how far the simulated tools lag is the machine's load (the planner's frame rate,
    # the limiter); once it stops, every tool is back on its handle
    print("simulated tool to handle target, mm (mean, median, max, last 0.5 s max):", tracking)
    for name, (*_, last) in tracking.items():
        assert last < 1.0, (name, tracking)
