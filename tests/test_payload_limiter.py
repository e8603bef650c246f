"""The command limiter's payload stage: the payload target within its limits passes through untouched; a fast one
comes out within the linear and angular limits; and a cell's IK fed the limited payload holds one rigid payload,
where the joint limiter alone lets the arms' tools drift apart."""

import numpy as np
import pinocchio as pin
import pytest

from analysis.metrics import backward_derivative, payload_deformation_mm
from kinematics.cell_model import CellModel
from services.planner.core.limiter import JointLimiter
from services.planner.core.payload_limiter import PayloadLimiter
from services.planner.core.planner import Planner

DT = 1.0 / 144.0
LINEAR, ANGULAR = (0.5, 2.0, 20.0), (1.5, 6.0, 60.0)


def _pose(p, r):
    return pin.SE3(pin.exp3(np.asarray(r, dtype=float)), np.asarray(p, dtype=float))


def _chart(poses, r0):
    return np.array([np.concatenate([m.translation, pin.log3(m.rotation @ r0.T)]) for m in poses])


def test_a_slow_payload_passes_through_exactly():
    lim = PayloadLimiter(LINEAR, ANGULAR)
    home = _pose([0.0, 0.0, 0.3], [0.0, 0.0, 0.0])
    lim.reset(home)
    t = np.arange(1, 400) * DT
    s = (1.0 - np.cos(t)) ** 2  # starts at rest; speed and acceleration far inside the limits
    for k, sk in enumerate(s):
        goal = _pose([0.02 * sk, -0.01 * sk, 0.3], [0.0, 0.0, 0.05 * sk])
        out = lim(goal, DT)
        assert np.allclose(out.translation, goal.translation, atol=1e-12), k
        assert np.allclose(out.rotation, goal.rotation, atol=1e-12), k
    assert not lim.behind


def test_a_jump_comes_out_within_the_linear_and_angular_limits():
    lim = PayloadLimiter(LINEAR, ANGULAR)
    home = _pose([0.0, 0.0, 0.3], [0.0, 0.0, 0.0])
    lim.reset(home)
    goal = _pose([0.15, -0.1, 0.4], [0.3, -0.2, 0.6])
    out = [lim(goal, DT) for _ in range(500)]
    x = np.vstack([_chart([home] * 3, home.rotation), _chart(out, home.rotation)])
    t = np.arange(len(x)) * DT
    for order in (1, 2, 3):
        d = np.abs(backward_derivative(x, t, order))
        assert np.max(d[:, :3]) <= LINEAR[order - 1] * (1 + 1e-6)
        assert np.max(d[:, 3:]) <= ANGULAR[order - 1] * (1 + 1e-6)
    assert np.allclose(out[-1].translation, goal.translation) and np.allclose(out[-1].rotation, goal.rotation)
    assert lim.behind is False


def test_a_rotation_past_pi_takes_the_short_way():
    lim = PayloadLimiter(LINEAR, (3.0, 30.0, 600.0))
    lim.reset(_pose([0, 0, 0.3], [0.0, 0.0, 3.0]))
    out = lim(_pose([0, 0, 0.3], [0.0, 0.0, -3.0]), DT)  # 0.28 rad further on, across the wrap of log3
    turned = np.linalg.norm(pin.log3(out.rotation @ pin.exp3(np.array([0.0, 0.0, 3.0])).T))
    assert turned < 0.01


def test_refused_without_reset_and_with_bad_limits():
    with pytest.raises(ValueError, match="positive"):
        PayloadLimiter((0.5, 0.0, 1.0), ANGULAR)
    with pytest.raises(RuntimeError, match="reset"):
        PayloadLimiter(LINEAR, ANGULAR)(_pose([0, 0, 0], [0, 0, 0]), DT)


def test_the_payload_stage_keeps_the_tools_closer_to_one_rigid_payload_than_the_joint_stage_alone():
    """A fast reach of the payload (0.2 m at up to 1 m/s) for the UR5 trio under its joint limits: joints alone,
    the tools' arrangement deforms by ~10 mm; with the payload stage first (limits the joints still exceed now and
    then: measured 4.3 mm) by less than 0.6 of that."""
    cell = CellModel.load("ur5_trio")
    stage = PayloadLimiter(LINEAR, ANGULAR)
    t = np.arange(1, 2 * 144) * DT
    s = np.clip(t / 0.3, 0.0, 1.0)
    s = s * s * (3 - 2 * s)  # smoothstep over 0.3 s
    goals = [_pose(cell.home.translation + [0.2 * sk, 0.0, 0.0], [0.0, 0.0, 0.0]) for sk in s]
    drift = {}
    for with_stage in (False, True):
        planner = Planner(cell, "B")
        joints = JointLimiter(*cell.joint_limits(), lower=cell.lower, upper=cell.upper)
        joints.reset(planner.start())
        stage.reset(cell.home)
        tools, targets = [], []
        for g in goals:
            q = joints(planner.step(stage(g, DT) if with_stage else g, DT).q, DT).q
            tools.append([m.translation for m in cell.tool_poses(q)])
            targets.append([m.translation for m in cell.handle_targets(g)])
        drift[with_stage] = float(np.max(payload_deformation_mm(np.array(tools), np.array(targets))))
    assert drift[False] > 5.0
    assert drift[True] < 0.6 * drift[False]
