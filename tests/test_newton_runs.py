"""The Newton system's shortcuts on a differential-drive YuMi's block (core/kernels.py, core/ik_loop.py) change no
double: a held base's block factored run by run (its held joints, each arm's own) gives the whole block's
Cholesky factor and step to the bit, and a block asked for its cost alone (COST: a trial point, or one whose
gradient has converged) gets FULL's cost and gradient norm to the bit. The solves' results over whole
trajectories are held to the Python reference loop's elsewhere (tests/test_ik_loop.py)."""

import numpy as np
import pytest

from bench.common import payload_poses
from kinematics.cell_model import CellModel
from services.planner.core import kernels
from services.planner.core.ik import CellIK
from services.planner.core.planner import Planner

DT = 1.0 / 144.0


def _evaluation(name: str, scenario: str, frames: int = 200):
    """A planner's IK and an evaluation on the way of its solve at frame ``frames`` of circle (its start point,
    off the solution: a Newton system with a step to take)."""
    cell = CellModel.load(name)
    planner = Planner(cell, scenario)
    planner.start()
    poses = payload_poses(cell, "circle", frames + 1)
    for pose in poses[:frames]:
        planner.step(pose, DT)
    ik: CellIK = planner.ik
    targets = cell.handle_targets(poses[frames])
    if planner.heading is not None:
        ik.hold = planner.heading.step_arrays(*ik.target_arrays(targets)[::-1], DT)
    q = ik.clip(planner._start_point())
    if ik.hold is not None:
        q[ik.diff_q] = ik.hold
    rot_T, pos_t = ik.target_arrays(targets)
    return ik, ik.evaluate(q, rot_T, pos_t), ik.regularization_target(cell.rest_q)


def _blocks(ik: CellIK, ev, q_ref: np.ndarray, free: bool, mode: np.ndarray):
    B, nq = ik.blocks.n, ik.cell.nq
    cost, gnorm, dec, step = np.full(B, np.nan), np.full(B, np.nan), np.full(B, np.nan), np.full(nq, np.nan)
    curv = ik.residual_curvature(ev, free) if ik._any_curved else ik._curv
    p = ik.params
    kernels.newton_blocks(
        ev.err, ev.jac, ev.q, q_ref, ik.block_start, ik.block_stop, ik.blocks.arm_ptr, ik.blocks.arms,
        ik.lo_m, ik.hi_m, p.w_err, ik.w_reg, p.w_lim, ik.held, free, p.free_bound, np.zeros(ik.A),
        np.zeros(ik.A), 0.0, np.zeros(ik.A), np.zeros(nq), ev.q, curv, ik._curved, cost, gnorm, dec, step, mode,
    )  # fmt: skip
    return cost, gnorm, dec, step


def test_a_held_bases_block_splits_into_its_held_joints_and_each_arms_own():
    ik, ev, _ = _evaluation("yumi_pair_diffdrive", "B")
    n = int(ik.block_stop[0] - ik.block_start[0])  # 3 + 7 + 7
    label, seg = np.empty(n, dtype=np.int64), np.empty(n + 1, dtype=np.int64)
    for b in range(ik.blocks.n):
        s = int(ik.block_start[b])
        m = kernels._segments(n, s, ik.held, ev.jac, ik.blocks.arm_ptr, ik.blocks.arms, b, label, seg)
        assert list(seg[: m + 1]) == [0, 1, 2, 3, 10, 17]
    # a base the IK solves (the omni YuMi) couples its arms: one run
    ik, ev, _ = _evaluation("yumi_pair_omni", "B")
    m = kernels._segments(n, int(ik.block_start[0]), ik.held, ev.jac, ik.blocks.arm_ptr, ik.blocks.arms, 0, label, seg)
    assert list(seg[: m + 1]) == [0, n]


def test_factoring_run_by_run_is_the_whole_blocks_factor_to_the_bit():
    rng = np.random.default_rng(3)
    seg = np.array([0, 1, 2, 3, 10, 17], dtype=np.int64)
    for _ in range(200):
        H = np.zeros((17, 17))
        H[[0, 1, 2], [0, 1, 2]] = 1.0
        for a, e in ((3, 10), (10, 17)):
            X = rng.normal(size=(e - a, e - a)) * rng.uniform(1e-3, 1e3)
            H[a:e, a:e] = X @ X.T + 0.02 * np.eye(e - a)
        g = rng.normal(size=17)
        g[:3] = 0.0
        whole, runs = H.copy(), H.copy()
        x_whole, x_runs = np.empty(17), np.empty(17)
        kernels._cholesky_solve(whole, g, x_whole)
        kernels._cholesky_solve_runs(runs, g, x_runs, seg, 5)
        assert np.array_equal(x_whole, x_runs)
        assert np.array_equal(np.tril(whole), np.tril(runs))  # zeros across the runs, the same entries within
        floor = np.full(17, 0.002)
        pd_whole, pd_runs = H.copy(), H.copy()
        assert kernels.cholesky_pd(pd_whole, floor) == kernels._cholesky_pd_runs(pd_runs, floor, seg, 5)
        assert np.array_equal(np.tril(pd_whole), np.tril(pd_runs))


@pytest.mark.parametrize("name", ["yumi_pair_diffdrive", "yumi_pair_omni", "yumi_pair", "ur5_trio_diffdrive"])
@pytest.mark.parametrize("free", [False, True])
def test_a_blocks_cost_alone_is_the_full_systems_cost_to_the_bit(name, free):
    ik, ev, q_ref = _evaluation(name, "B" if free else "A")
    B = ik.blocks.n
    cost, gnorm, _, step = _blocks(ik, ev, q_ref, free, np.full(B, kernels.FULL, dtype=np.int8))
    assert np.all(np.isfinite(step)) and np.any(step != 0.0)
    c, gn, d, st = _blocks(ik, ev, q_ref, free, np.full(B, kernels.COST, dtype=np.int8))
    assert np.array_equal(c, cost) and np.array_equal(gn, gnorm)
    assert np.all(d == np.inf) and np.all(st == 0.0)
    # and the reference statement of the system (newton_system, every block FULL) is the same
    ref = ik.newton(ev, q_ref, free)
    assert np.array_equal(ref[0], cost) and np.array_equal(ref[2], step)
    # a block skipped is left as it was
    skip = np.full(B, kernels.FULL, dtype=np.int8)
    skip[0] = kernels.SKIP
    c, gn, d, st = _blocks(ik, ev, q_ref, free, skip)
    assert np.isnan(c[0]) and np.array_equal(c[1:], cost[1:])
    rows = ik.block_of == 0
    assert np.all(np.isnan(st[rows])) and np.array_equal(st[~rows], step[~rows])
