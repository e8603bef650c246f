"""The limiter's fast paths (core/limiter.py: a plan proven out of the frame's reach is not made, a stop proven
within the position limits is not planned) change no command: the planner's solutions on the committed
trajectories, through the limiter with and without them, give the same commands bit for bit, with the same
counts, and those commands stay within every limit."""

import numpy as np
import pinocchio as pin
import pytest

from analysis.metrics import backward_derivative
from kinematics.cell_model import CellModel
from kinematics.trajectory import load_trajectory
from services.planner.core.limiter import JointLimiter
from services.planner.core.planner import Planner

DT = 1.0 / 144.0


def _solutions(cell: CellModel, trajectory: str, frames: int) -> np.ndarray:
    """The planner's (scenario D) solutions over the first ``frames`` of a committed trajectory, the start first;
    the limiter's joints (the arms' q in the planner service's order)."""
    traj = load_trajectory(trajectory)
    p, q = traj.in_cell_frame(cell.home.translation, pin.Quaternion(cell.home.rotation).coeffs())
    planner = Planner(cell, "D")
    out = [planner.start().copy()]
    for pos, quat in list(zip(p, q))[:frames]:
        planner.step(pin.XYZQUATToSE3(np.concatenate([pos, quat])), DT)
        assert planner.q is not None
        out.append(planner.q.copy())
    idx = np.concatenate([a.q_idx for a in cell.arms])
    return np.array(out)[:, idx]


def _limiter(cell: CellModel, fast: bool) -> JointLimiter:
    idx = np.concatenate([a.q_idx for a in cell.arms])
    v, a, j = (x[idx] for x in cell.joint_limits())
    return JointLimiter(v, a, j, lower=cell.lower[idx], upper=cell.upper[idx], fast=fast)


def _run(lim: JointLimiter, targets: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    lim.reset(targets[0])
    steps = [lim(q, DT) for q in targets[1:]]
    return (
        np.array([s.q for s in steps]),
        np.array([s.lag for s in steps]),
        np.array([s.limited for s in steps]),
        np.array([s.duration_s for s in steps]),
    )


# (cell, trajectory, frames): the UR5 trio's carry whole; the YuMi's teleoperation run past its first frames the
# stop is planned for (a joint near its limit, 1384 on): both kinds of frame
CASES = [("ur5_trio", "carry", 2000), ("yumi_pair", "teleop", 1600)]


@pytest.mark.parametrize(("cell_name", "trajectory", "frames"), CASES)
def test_the_fast_paths_give_the_full_paths_commands_bit_for_bit(cell_name, trajectory, frames):
    cell = CellModel.load(cell_name)
    targets = _solutions(cell, trajectory, frames)
    full, fast = _limiter(cell, fast=False), _limiter(cell, fast=True)
    for a, b in zip(_run(full, targets), _run(fast, targets)):
        np.testing.assert_array_equal(a, b)
    assert (full.steps, full.limited_steps, full.braked, full.position_clipped) == (
        fast.steps,
        fast.limited_steps,
        fast.braked,
        fast.position_clipped,
    )
    assert full.plans_skipped == full.brakes_skipped == full.fused_frames == 0
    # the fused frame (one compiled call before ruckig's, one after) was most frames whose plans were skipped
    assert 2 * fast.fused_frames <= fast.plans_skipped and fast.fused_frames > 0.4 * fast.limited_steps
    # both fast paths were taken: the plan on most frames that did not reach their target, the stop on most
    # frames; and the stop was still planned where it is not proven
    assert fast.plans_skipped > 0.5 * fast.limited_steps and fast.brakes_skipped > 0.5 * fast.steps
    if cell_name == "yumi_pair":
        assert fast.braked > 0 and fast.brakes_skipped < fast.steps


@pytest.mark.parametrize(("cell_name", "trajectory", "frames"), CASES)
def test_fast_commands_stay_within_every_limit(cell_name, trajectory, frames):
    cell = CellModel.load(cell_name)
    targets = _solutions(cell, trajectory, frames)
    lim = _limiter(cell, fast=True)
    commands = _run(lim, targets)[0]
    assert np.all(commands >= lim.lower) and np.all(commands <= lim.upper)
    q = np.vstack([targets[:1]] * 3 + [commands])  # from the start at rest
    t = np.arange(len(q)) * DT
    for order, bound in ((1, lim.v_max), (2, lim.a_max), (3, lim.j_max)):
        assert np.max(np.abs(backward_derivative(q, t, order)) / bound) <= 1.0 + 1e-6


def test_a_jump_that_stays_is_reached_exactly_as_without_the_fast_paths():
    # once the fit says the target is at rest, its time-optimal move is ruckig's to plan, never skipped
    v, a, j = np.full(6, 3.0), np.full(6, 5.0), np.full(6, 100.0)
    goal = np.linspace(-0.3, 0.3, 6)
    runs = []
    for fast in (False, True):
        lim = JointLimiter(v, a, j, lower=np.full(6, -3.0), upper=np.full(6, 3.0), fast=fast)
        lim.reset(np.zeros(6))
        runs.append(np.array([lim(goal, DT).q for _ in range(300)]))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert runs[1][-1].tolist() == goal.tolist()
    assert lim.plans_skipped <= 1 and lim.brakes_skipped > 0  # (the one: the frame after the jump, still moving)
