"""A planner step's compiled pieces are the numpy statements they replace, to the bit: the warm start's
extrapolation (ik_loop.extrapolate: Planner._start_point's numpy), and log m with the arms' own m in one call
(manip_gradient.log_manipulability_and_own), whose sums skip a shared block's other arm's zero columns."""

import numpy as np
import pytest

from kinematics.cell_model import CellModel
from services.planner.core import ik_loop, kernels, manip_gradient
from services.planner.core.ik import CellIK
from services.planner.core.planner import MAX_PREDICTED_STEP


def _numpy_start_point(q_guess, q, q_before, q_before2, held_block, block_start, block_of, lo, hi):
    """Planner._start_point's statements as they were in numpy."""
    motion = q - q_before
    if q_before2 is not None and held_block.any():
        change = motion - (q_before - q_before2)
        motion += change if held_block.all() else np.where(held_block, change, 0.0)
    jumped = np.maximum.reduceat(np.abs(motion), block_start) > MAX_PREDICTED_STEP
    motion[jumped[block_of]] = 0.0
    return np.minimum(np.maximum(q_guess + motion, lo), hi)


@pytest.mark.parametrize("name", ["yumi_pair_diffdrive", "ur5_trio_diffdrive", "yumi_pair", "yumi_pair_omni"])
def test_the_compiled_extrapolation_is_the_numpy_statements_to_the_bit(name):
    cell = CellModel.load(name)
    ik = CellIK(cell)
    held = np.zeros(ik.blocks.n, dtype=bool)
    held[ik.block_of[ik.diff_q.ravel()]] = True
    held_block = held[ik.block_of]
    rng = np.random.default_rng(11)
    lo, hi = ik.lo, ik.hi
    mid = np.clip(cell.rest_q, lo, hi)
    for k in range(400):
        q_guess, q = (mid + rng.normal(0, 0.3, cell.nq) for _ in range(2))
        q_before = q - rng.normal(0, 0.02 if k % 3 else 0.2, cell.nq)  # a jump past MAX_PREDICTED_STEP a third
        q_before2 = None if k % 5 == 0 else q_before - rng.normal(0, 0.02, cell.nq)
        if k % 7 == 0:
            q[rng.integers(cell.nq)] = np.nan  # a NaN exceeds nothing: its block is extrapolated
        want = _numpy_start_point(q_guess, q, q_before, q_before2, held_block, ik.block_start, ik.block_of, lo, hi)
        out = np.empty(cell.nq)
        ik_loop.extrapolate(
            q_guess, q, q_before, q_before if q_before2 is None else q_before2,
            q_before2 is not None and bool(held_block.any()), held_block, bool(held_block.all()), ik.block_start,
            ik.block_of, MAX_PREDICTED_STEP, lo, hi, out,
        )  # fmt: skip
        np.testing.assert_array_equal(out, want)


@pytest.mark.parametrize("name", ["yumi_pair_diffdrive", "yumi_pair_omni", "ur5_trio_omni", "yumi_pair"])
def test_log_m_and_the_arms_own_m_in_one_call_are_the_separate_calls_to_the_bit(name):
    cell = CellModel.load(name)
    ik = CellIK(cell)
    own_start = ik.arm_start + np.array([a.n_base for a in cell.arms])
    rng = np.random.default_rng(5)
    for _ in range(100):
        q = np.clip(cell.rest_q + rng.normal(0, 0.4, cell.nq), ik.lo, ik.hi)
        jl = ik.tools.compute(q)[2]
        logm, grad, own = manip_gradient.log_manipulability_and_own(jl, ik.arm_start, ik.arm_stop, own_start)
        want_own = np.empty(ik.A)
        kernels.manipulability(jl, own_start, ik.arm_stop, want_own)
        np.testing.assert_array_equal(own, want_own)
        lm, g = manip_gradient.log_manipulability(jl, ik.arm_start, ik.arm_stop)
        np.testing.assert_array_equal(lm, logm)
        np.testing.assert_array_equal(g, grad)
        # each arm's log m and gradient from its own chain's columns alone, the block's zeros cut out: the same
        for a in range(ik.A):
            cols = ik.blocks.columns[a]
            lm_a, g_a = manip_gradient.log_manipulability(
                np.ascontiguousarray(jl[a : a + 1][:, :, cols]), np.array([0]), np.array([len(cols)])
            )
            assert lm_a[0] == logm[a]
            if ik.blocks.arm_ptr[ik.blocks.arm_block[a] + 1] - ik.blocks.arm_ptr[ik.blocks.arm_block[a]] == 1:
                np.testing.assert_array_equal(g_a, grad[cols])
