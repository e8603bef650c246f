"""The replay's log writer (services/planner/replay_writer.py) builds a block of frames' messages at a time from
arrays; each must be what the message models and the Foxglove stream, a frame at a time, write of the same
planner outputs."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from mcap.reader import make_reader

from analysis.report import main as report_main
from foxglove_scene.stream import FoxgloveStream
from kinematics.cell_model import CellModel
from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory
from schemas.geometry import Pose
from schemas.messages import ArmDiagnostics, HandleTarget, Header, JointCommand, PayloadTarget, PlannerDiagnostics
from schemas.topics import topic
from services.planner import replay_writer
from services.planner.pose_conversions import MANIP_STEP
from services.planner.replay import _frames_from_trajectory, replay
from services.runtime.mcap_log import LogWriter


def _short(name: str, n: int, d) -> str:
    full = load_trajectory(name)
    cut = Trajectory(f"{name}_{n}", full.t[:n].copy(), full.position[:n].copy(), full.quat_xyzw[:n].copy())
    return str(save_trajectory(cut, d / f"{name}_{n}.csv"))


def _frame_by_frame(cell: CellModel, frames, blocks, scenario: str, limited: bool) -> list[tuple[str, int, bytes]]:
    """Every frame's messages as the models write them and the Foxglove stream answers a step at a time."""
    name = cell.config.name
    fox = FoxgloveStream(cell)
    out = []
    for rows in blocks:
        for i in range(len(rows["q"])):
            k = rows["k0"] + i
            stamp = int(frames.t_ns[k])
            h = Header(seq=k, stamp_ns=stamp)
            payload = frames.position[k].tolist() + frames.quat_xyzw[k].tolist()
            pt = PayloadTarget(header=h, pose=Pose.from_xyz_quat(payload[:3], payload[3:]), source="replay")
            out.append((topic("payload_target").key(name), stamp, pt.model_dump_json().encode()))
            targets = []
            for a, arm in enumerate(cell.arms):
                m = rows["targets"][i, a]
                pose = m[:3, 3].tolist() + pin.Quaternion(m[:3, :3]).coeffs().tolist()
                targets.append(pose)
                ht = HandleTarget(header=h, arm=arm.name, pose=Pose.from_xyz_quat(pose[:3], pose[3:]), step=k)
                out.append((topic("handle_target").key(name, arm.name), stamp, ht.model_dump_json().encode()))
                q, dq = rows["q"][i][arm.q_idx].tolist(), rows["dq"][i][arm.q_idx].tolist()
                jc = JointCommand(
                    header=h, arm=arm.name, names=list(arm.joint_names), q=q, dq=dq, scenario=scenario, step=k
                )
                out.append((topic("command").key(name, arm.name), stamp, jc.model_dump_json().encode()))
            qs = [rows["q"][i][a.q_idx] for a in cell.arms]
            out += [(t, lt, d) for t, d, lt in fox.feed_step(k, stamp, payload, targets, qs, stamp)]
            solve_us = float(rows["solve_s"][i] * 1e6)
            arms = [
                ArmDiagnostics(
                    arm=arm.name,
                    manipulability=float(rows["m"][i, a]),
                    pos_err_m=float(rows["pos_err"][i, a]),
                    rot_err_rad=float(rows["rot_err"][i, a]),
                    free_angle_rad=float(rows["free_angle"][i, a]),
                    iterations=int(rows["iterations"][i, a]),
                    solve_time_us=solve_us,
                    manip_step=MANIP_STEP[int(rows["choice"][i, a])],
                )
                for a, arm in enumerate(cell.arms)
            ]
            diag = PlannerDiagnostics(
                header=h,
                step=k,
                scenario=scenario,
                frame_time_us=float(rows["frame_s"][i] * 1e6),
                arms=arms,
                limiter_lag_rad=float(rows["lag"][i]) if limited else None,
            )
            out.append((topic("planner_diagnostics").key(name), stamp, diag.model_dump_json().encode()))
    return out


@pytest.mark.parametrize(("cell_name", "scenario", "limited"), [("ur5_trio", "D", True), ("yumi_pair", "C", False)])
def test_every_message_of_a_replay_is_what_the_models_and_the_stream_write(
    cell_name, scenario, limited, tmp_path, monkeypatch
):
    traj = _short("teleop", 700, tmp_path)  # three blocks of frames (256 a block), the last one short
    blocks = []
    write = replay_writer.FrameWriter.write

    def keep(self, rows):  # the planner outputs the writer was given: the diagnostics hold wall-clock times
        blocks.append(rows)
        write(self, rows)

    monkeypatch.setattr(replay_writer.FrameWriter, "write", keep)
    path = tmp_path / "run.mcap"
    replay(traj, cell_name, scenario, path, progress=False, limit_commands=limited, separate_writer=False)
    assert [len(b["q"]) for b in blocks] == [256, 256, 188]
    cell = CellModel.load(cell_name)
    frames = _frames_from_trajectory(traj, cell.home, None)
    with open(path, "rb") as f:
        logged = [
            (c.topic, m.log_time, m.data)
            for _, c, m in make_reader(f).iter_messages(log_time_order=False)
            if c.topic not in ("/foxglove/scene", "/foxglove/tf/static")
        ]
    expected = _frame_by_frame(cell, frames, blocks, scenario, limited)
    assert len(logged) == len(expected) == 700 * (2 + 2 * len(cell.arms) + 3)
    assert logged == expected
    assert np.isfinite(blocks[0]["q"]).all()
    _the_report_is_that_of_the_frame_by_frame_log(path, cell, expected, tmp_path)


def _the_report_is_that_of_the_frame_by_frame_log(path, cell: CellModel, expected, tmp_path) -> None:
    """teleop-report of the replay's log and of a log of the same registry messages written one frame at a time
    through LogWriter (the frame-by-frame writer's way) give the same report, its JSON and its markdown."""
    with open(path, "rb") as f:
        run_meta = next(m.metadata for m in make_reader(f).iter_metadata() if m.name == "run")
    reference = tmp_path / "reference" / path.name  # the same file name: the report names its logs
    reference.parent.mkdir()
    registry = [(key, t, d) for key, t, d in expected if not key.startswith("/foxglove/")]
    with LogWriter(reference, cell.meta(), dict(run_meta), cell.urdf_texts()) as log:
        for key, stamp, data in registry:
            log.write_json(key, data, stamp)
    outputs = []
    for log_path in (path, reference):
        out = log_path.parent / "report"
        code = report_main([str(log_path), "--json", str(out / "r.json"), "--md", str(out / "r.md"), "--no-progress"])
        assert code == 0
        texts = [(out / name).read_text().replace(str(log_path.parent), "<dir>") for name in ("r.json", "r.md")]
        outputs.append(texts)
    assert outputs[0] == outputs[1]
