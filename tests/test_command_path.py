"""The command path on its own (services/planner/command_path.py: limiter, velocity guard, arm-against-arm and
own-link checks), with no bus and no planner service: what a real robot driver would be sent."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from kinematics.cell_model import CellModel
from services.planner.command_path import CommandPath, LimitsMissing
from services.planner.service import PlannerService, PlannerServiceConfig, PlannerServiceError

STEP_NS = round(1e9 / 144.0)
DT = STEP_NS * 1e-9  # the stamps' spacing exactly, as the path credits it


class NoBases:
    """The planner's side of a cell without differential-drive bases: never asked."""

    def bases_at(self, q: np.ndarray) -> None:
        raise AssertionError("a fixed cell has no bases to move")

    def turned(self, shift: np.ndarray) -> None:
        raise AssertionError("no arm here goes round its own links")


class Turns(NoBases):
    """A fixed cell's planner whose solution the command path may turn by whole turns: ``shift`` so far."""

    def __init__(self, nq: int):
        self.shift = np.zeros(nq)

    def turned(self, shift: np.ndarray) -> None:
        self.shift = self.shift + shift


def _path(cell: CellModel, limit: bool = True, frame_s: float = DT) -> CommandPath:
    return CommandPath(
        cell, velocity_factor=1.0, guard_mode="limit", guard_max_dt_s=0.05, frame_s=frame_s, limit_commands=limit
    )


def _walk(path: CommandPath, solution: np.ndarray, frames: int) -> np.ndarray:
    qs = [path.q.copy()]
    for k in range(frames):
        q, dq, _ = path.next(solution, (k + 1) * STEP_NS, NoBases())
        np.testing.assert_allclose(dq, (q - qs[-1]) / DT, rtol=1e-12, atol=1e-12)
        qs.append(q.copy())
    return np.array(qs)


@pytest.mark.parametrize("cell_name", ["ur5_trio", "yumi_pair"])
def test_a_far_solution_is_reached_within_every_joint_bound(cell_name):
    """From rest, a solution 0.3 rad away on every arm joint: the commands get there, never faster, harder or
    jerkier than the cell's per-joint limits, never outside the joint limits, and ``behind`` says when."""
    cell = CellModel.load(cell_name)
    path = _path(cell)
    start = cell.rest_q.copy()
    path.reset(start, 0)
    span = cell.upper - cell.lower
    solution = np.clip(start + 0.3, cell.lower + 0.05 * span, cell.upper - 0.05 * span)
    qs = _walk(path, solution, 1200)
    assert not path.behind
    np.testing.assert_allclose(qs[-1], solution, atol=1e-9)
    assert (qs >= cell.lower - 1e-12).all() and (qs <= cell.upper + 1e-12).all()
    v_max, a_max, j_max = cell.joint_limits()
    v = np.diff(qs, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    j = np.diff(a, axis=0) / DT
    assert (np.abs(v) <= v_max * (1 + 1e-6)).all()
    assert (np.abs(a) <= a_max * (1 + 1e-6)).all()
    assert (np.abs(j) <= j_max * (1 + 1e-6)).all()
    assert path.contact_holds == 0 and path.self_contact_holds == 0


def test_without_the_limiter_the_guard_alone_bounds_the_steps():
    """``limit_commands=False``: a solution far away is approached at the velocity bound, the guard's cut counted
    and ``behind`` set until it is reached."""
    cell = CellModel.load("ur5_trio")
    path = _path(cell, limit=False)
    assert path.limiter is None
    path.reset(cell.rest_q.copy(), 0)
    solution = cell.rest_q + 0.2
    q, _, g = path.next(solution, STEP_NS, NoBases())
    assert g.limited and path.behind
    v_max, _, _ = cell.joint_limits()
    assert (np.abs(q - cell.rest_q) <= v_max * DT * (1 + 1e-9)).all()
    qs = _walk(path, solution, 400)
    np.testing.assert_allclose(qs[-1], solution, atol=1e-12)
    assert not path.behind


def test_no_command_before_a_reset():
    path = _path(CellModel.load("ur5_trio"))
    with pytest.raises(RuntimeError, match="start"):
        path.next(np.zeros(path.cell.nq), STEP_NS, NoBases())


def test_a_cell_without_acceleration_limits_names_what_is_missing():
    cell = CellModel.load("ur5_trio")
    cell.arms[1] = dataclasses.replace(cell.arms[1], acceleration=None)
    with pytest.raises(LimitsMissing, match=cell.arms[1].name):
        _path(cell)
    assert _path(cell, limit=False).limiter is None  # the guard alone needs none
    with pytest.raises(PlannerServiceError, match="--no-limit-commands"):
        PlannerService(PlannerServiceConfig(cell="ur5_trio", scenario="B"), cell=cell)


def test_the_service_sends_what_its_command_path_makes():
    """The planner service's commands are its command path's: the same q, bit for bit, as a path of its own fed
    the same solutions at the same stamps."""
    cell = CellModel.load("ur5_trio")
    svc = PlannerService(PlannerServiceConfig(cell="ur5_trio", scenario="B"), cell=cell)
    svc.settle(cell.rest_q.copy(), stamp_ns=0)
    path = _path(cell, frame_s=1.0 / svc.config.catch_up_rate_hz)  # the service's first frame's credit
    path.reset(cell.rest_q.copy(), 0)
    solution = svc.planner.q
    assert solution is not None
    for k in range(200):
        stamp = (k + 1) * STEP_NS
        ours, _, _ = svc.next_command(stamp)
        theirs, _, _ = path.next(solution, stamp, NoBases())
        assert np.array_equal(ours, theirs), k
    assert np.array_equal(svc.q_command, path.q) and svc.behind == path.behind


def test_an_arm_whose_way_back_closes_its_own_links_slides_off_them_at_pace_and_gets_there():
    """ur5_2 left turned and flipped (the upside-down target's aftermath, tests/test_arm_contact_live.py: pan -3.614,
    lift 2.565 rad): its straight way back takes its upper arm under the 3 mm minimum to its base. The steered steps
    slide it off the pair and it gets back in seconds; every command keeps every pair under the minimum no closer,
    within the joint limits and the guard's bound. Going on from rest after each steered step (as it did), the
    whole cell crawled (one synchronised limiter problem): 220 holds and still 4.1 rad off after 20 s. The path
    may turn the solution by whole turns of joints where the way round is clear (it does: the pan's way to -2 pi is
    nearer): the same pose."""
    cell = CellModel.load("ur5_trio")
    path = _path(cell)
    rest = cell.rest_q.copy()
    start = rest.copy()
    arm = cell.arms[2]
    start[arm.q_idx[:2]] = -3.614, 2.565
    own = path.self_contact
    assert own is not None and own.too_close(start, start + 0.01 * (rest - start)) is not None
    path.reset(start, 0)
    v_max, _, _ = cell.joint_limits()
    last = start
    planner = Turns(cell.nq)
    for k in range(144 * 20):
        solution = rest + planner.shift
        q, _, _ = path.next(solution, (k + 1) * STEP_NS, planner)
        assert own.too_close(last, q) is None
        assert (q >= cell.lower).all() and (q <= cell.upper).all()
        assert (np.abs(q - last) <= v_max * DT * (1 + 1e-9)).all()
        last = q
        if not path.behind:
            break
    np.testing.assert_allclose(q, solution, atol=1e-9)
    assert k < 144 * 5, f"back after {k / 144:.1f} s"
    assert 0 < path.self_contact_holds < 20 and path.turns <= 1
    turns = planner.shift / (2 * np.pi)
    assert np.array_equal(turns, np.round(turns)) and np.abs(turns).sum() <= 2
    print(f"\nback after {k / 144:.2f} s, {path.self_contact_holds} steers, turned by {turns[arm.q_idx]}")


def test_where_the_solution_itself_is_under_the_minimum_a_steered_arm_goes_on_from_rest_at_the_pair():
    """ur5_2 sent into its own base (lift 2.0 rad at pan -3.614: the pair 96-144 degrees of lift is under 3 mm
    there, A's and D's teleop solutions are such): the steered steps keep the pair at the minimum, no closer, and
    the steered joints go on from rest (at a steered step's pace they slid along the pair, away from the point
    nearest the solution); the arm waits there, steered again and again, not held for good."""
    cell = CellModel.load("ur5_trio")
    path = _path(cell)
    start = cell.rest_q.copy()
    arm = cell.arms[2]
    start[arm.q_idx[:2]] = -3.614, 2.565
    solution = start.copy()
    solution[arm.q_idx[1]] = 2.0
    own = path.self_contact
    assert own is not None and not own.clear(solution) and own.clear(start)
    path.reset(start, 0)
    last, steers = start, 0
    for k in range(144 * 3):
        q, _, _ = path.next(solution, (k + 1) * STEP_NS, NoBases())
        assert own.too_close(last, q) is None
        if path.self_contact_holds > steers:
            steers = path.self_contact_holds
            assert path.limiter is not None
            np.testing.assert_array_equal(path.limiter.v[arm.q_idx[:2]], 0.0)
        last = q
    assert steers > 10
    d = own.distances(q)[own.names.index("ur5_2/base_link-upper_arm_link")]
    assert own.min_distance[0] - 1e-4 <= d < own.min_distance[0] + 2e-3, d
    assert abs(q[arm.q_idx[0]] - start[arm.q_idx[0]]) < 0.05
