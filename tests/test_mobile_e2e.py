"""``make run CELL=ur5_trio_omni`` (and ``yumi_pair_omni``: two arms on each base) end to end with the simulated
headset (the launcher, real zenoh, pybullet, the recorder's MCAP): the payload carried 2 m along x with a quarter
turn, the bases following in the simulator."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from test_e2e import _finish, env, launch_argv

from kinematics.cell_model import CellModel
from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory

SECONDS = 8.0  # of carry: 1 s still, then 1.9 m along x, turning +90 degrees from x = 0.5 m on


@pytest.mark.slow
@pytest.mark.parametrize("cell_name", ["ur5_trio_omni", "yumi_pair_omni"])
def test_the_omni_cell_runs_end_to_end_and_its_bases_carry_the_arms(tmp_path, cell_name):
    full = load_trajectory("carry")
    n = round(SECONDS * full.rate_hz) + 1
    cut = save_trajectory(
        Trajectory("carry_cut", full.t[:n].copy(), full.position[:n].copy(), full.quat_xyzw[:n].copy()),
        tmp_path / "carry_cut.csv",
    )
    argv = launch_argv(tmp_path, "--trajectory", str(cut))
    argv[argv.index("--cell") + 1] = cell_name
    proc = subprocess.run(argv, cwd=tmp_path, env=env(), capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, f"launcher exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    log = _finish(proc, tmp_path).log
    cell = CellModel.from_meta(log.cell_meta, log.urdf_texts)
    assert cell.mobile
    summary = {}
    for i, arm in enumerate(cell.arms):
        handles = list(log.messages("handle_target", arm.name))
        t_handle = np.array([m.log_time_ns for m in handles])
        xyz_handle = np.array([m.msg.pose.position.as_list() for m in handles])
        q = cell.rest_q.copy()
        err, base, t = [], [], []
        for m in log.messages("state", arm.name):
            if m.log_time_ns < t_handle[0]:
                continue
            assert m.msg.names[:3] == ["base_x", "base_y", "base_yaw"]  # the log carries the base's state
            q[arm.q_idx] = [m.msg.q[m.msg.names.index(j)] for j in arm.joint_names]
            k = int(np.searchsorted(t_handle, m.log_time_ns, side="right")) - 1
            err.append(np.linalg.norm(cell.tool_poses(q)[i].translation - xyz_handle[k]))
            base.append(q[arm.base_idx].copy())
            t.append(m.log_time_ns)
        mm, base, t = np.array(err) * 1e3, np.array(base), (np.array(t) - t[0]) * 1e-9
        still = t > t[-1] - 0.5  # after the headset stopped: the arms are back on their handles
        summary[arm.name] = (float(mm.mean()), float(np.median(mm)), float(mm.max()), float(mm[still].max()))
        assert base[-1, 0] - base[0, 0] > 1.0, arm.name  # every base went along the 1.9 m
        assert abs(base[-1, 2] - base[0, 2] - np.pi / 2) < 0.05, arm.name  # and turned with the payload
    # While the payload moves, how far the tools lag is the machine's load (the planner's frame rate, then the
    # limiter): two runs measured medians of 0.03 and 6.4-6.9 mm, maxima of 300-315 and 88-175 mm. Once it
    # stops, every tool is back on its handle.
    print("simulated tool to handle target, mm (mean, median, max, last 0.5 s max):", summary)
    for name, (*_, last) in summary.items():
        assert last < 1.0, (name, summary)
