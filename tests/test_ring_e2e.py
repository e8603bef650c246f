"""``make run CELL=ur5_ring8`` end to end with the simulated headset (the launcher, real zenoh, pybullet with eight
arms, the recorder's MCAP): every arm commanded, simulated and back on its handle once the motion stops."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from test_e2e import _finish, env, launch_argv

from kinematics.cell_model import CellModel
from kinematics.self_contact import SelfContact
from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory

CELL = "ur5_ring8"
SECONDS = 6.0  # of teleop
HOLD_S = 1.5


@pytest.mark.slow
def test_the_eight_arm_cell_runs_end_to_end(tmp_path):
    full = load_trajectory("teleop")
    n, hold = round(SECONDS * full.rate_hz) + 1, round(HOLD_S * full.rate_hz)
    # then held still: the limiter's lag behind a moving target runs out
    t = np.concatenate([full.t[:n], full.t[n - 1] + np.arange(1, hold + 1) / full.rate_hz])
    position = np.concatenate([full.position[:n], np.repeat(full.position[n - 1 : n], hold, axis=0)])
    quat = np.concatenate([full.quat_xyzw[:n], np.repeat(full.quat_xyzw[n - 1 : n], hold, axis=0)])
    cut = save_trajectory(Trajectory("teleop_cut", t, position, quat), tmp_path / "teleop_cut.csv")
    argv = launch_argv(tmp_path, "--trajectory", str(cut))
    argv[argv.index("--cell") + 1] = CELL
    # D, the live default, kept on B's side of the grasp (cells/ur5_ring8.yaml: no side switches): switching sides,
    # its solutions took ur5_6's forearm into its wrist_2 on this cut and the self-contact check kept it 24-51 mm short
    argv[argv.index("--scenario") + 1] = "D"
    proc = subprocess.run(argv, cwd=tmp_path, env=env(), capture_output=True, text=True, timeout=400)
    assert proc.returncode == 0, f"launcher exited {proc.returncode}\n{proc.stdout}\n{proc.stderr}"
    log = _finish(proc, tmp_path).log
    cell = CellModel.from_meta(log.cell_meta, log.urdf_texts)
    assert len(cell.arms) == 8
    last_err, cmd_err = {}, {}
    for i, arm in enumerate(cell.arms):
        commands = list(log.messages("command", arm.name))
        states = list(log.messages("state", arm.name))
        handles = list(log.messages("handle_target", arm.name))
        assert len(commands) > 100 and len(states) > 100 and handles, arm.name
        q = cell.rest_q.copy()
        last = states[-1].msg
        q[arm.q_idx] = [last.q[last.names.index(j)] for j in arm.joint_names]
        target = np.array(handles[-1].msg.pose.position.as_list())
        last_err[arm.name] = float(np.linalg.norm(cell.tool_poses(q)[i].translation - target) * 1e3)
        qc = cell.rest_q.copy()
        qc[arm.q_idx] = commands[-1].msg.q
        cmd_err[arm.name] = float(np.linalg.norm(cell.tool_poses(qc)[i].translation - target) * 1e3)
    print("simulated tool to last handle target at the end, mm:", last_err)
    print("commanded tool to last handle target at the end, mm:", cmd_err)
    own = SelfContact(cell)
    holds = max(d.msg.self_contact_holds_total for d in log.messages("planner_diagnostics"))
    assert holds == 0, f"{holds} commands steered or held off an arm's own links: held D stays clear"
    for i, arm in enumerate(cell.arms):
        qc = cell.rest_q.copy()
        qc[arm.q_idx] = list(log.messages("command", arm.name))[-1].msg.q
        assert own.distances(qc)[own.pairs.arm == i].min() > 0.008, arm.name
    assert max(cmd_err.values()) < 1.0, cmd_err
    # the simulated arms follow (a ring where neighbours' links touched left one 10 mm short, blocked)
    assert max(last_err.values()) < 2.0, last_err
