"""``CellIK.solve``'s Newton loop, compiled whole (numba): every evaluation, Newton system and line-search trial of
a solve in one native call.

A frame's solve is a few to a few dozen evaluations, each a handful of small kernels; entering each from Python
(the kinematics, the pose errors, the Newton system, and the numpy between them) cost ~80 us an evaluation on a
YuMi pair, where the arithmetic is a few. This is ``ik.CellIK._solve_reference`` statement for statement, calling
the same compiled kernels (tool_frames.tool_kinematics: pinocchio's pass compiled bit for bit;
so3_kernels.pose_errors; kernels.newton_system) and doing the loop's own arithmetic in the same order, so its
iterates and results are the reference loop's to the bit (tests/test_ik_loop.py holds them equal over the committed
trajectories, every scenario). The reference stays the readable statement and serves what this does not compile:
a model with joints joint_kernels does not cover, and the m term evaluated at every trial point (D's
``linearize: false`` candidate).

numba's on-disk cache keys a function by its own file only: the loop compiled here keeps the callees it was
compiled with (kernels.newton_system, curvature, the tool kinematics) until this file changes or __pycache__ is
cleared. A change to a callee's arithmetic therefore comes with a change here (this paragraph came with
newton_system's sparse accumulation over a shared block's arms), or a checkout runs the old callee.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)
from kinematics.so3_kernels import pose_errors
from kinematics.tool_frames import tool_kinematics

from .curvature import residual_curvature
from .kernels import COST, FULL, SKIP, newton_blocks

ARMIJO_REL = 1.0 + 1e-12  # a trial point is worse where its cost exceeds cost * ARMIJO_REL + ARMIJO_ABS
ARMIJO_ABS = 1e-18
HALVINGS = 8  # line-search trials before a block counts as at its minimum


@nb.njit(cache=True)
def _clip(x, lo, hi, out):
    # np.minimum(np.maximum(x, lo), hi), NaN kept as numpy keeps it
    for j in range(x.shape[0]):
        v = x[j]
        if v < lo[j]:
            v = lo[j]
        if v > hi[j]:
            v = hi[j]
        out[j] = v


@nb.njit(cache=True)
def extrapolate(
    q_guess, q, q_before, q_before2, carried, held_block, all_held, block_start, block_of, max_step, lo, hi, out
):
    """Planner._start_point's warm start in one call, numpy's operations in its order (the same doubles): q_guess
    plus the last motion q - q_before, with ``carried`` its change since (q_before - q_before2) added where
    ``held_block`` (everywhere with ``all_held``), a block whose largest motion exceeds ``max_step`` not moved,
    within lo..hi."""
    n = q.shape[0]
    motion = np.empty(n)
    for j in range(n):
        motion[j] = q[j] - q_before[j]
    if carried:
        for j in range(n):
            change = motion[j] - (q_before[j] - q_before2[j])
            motion[j] += change if all_held or held_block[j] else 0.0
    B = block_start.shape[0]
    jumped = np.zeros(B, dtype=np.bool_)
    for b in range(B):
        e = block_start[b + 1] if b + 1 < B else n
        mx = abs(motion[block_start[b]])
        nan = np.isnan(mx)
        for j in range(block_start[b] + 1, e):
            v = abs(motion[j])
            nan = nan or np.isnan(v)
            if v > mx:
                mx = v
        jumped[b] = not nan and mx > max_step  # np.maximum keeps a NaN, which exceeds nothing
    for j in range(n):
        if jumped[block_of[j]]:
            motion[j] = 0.0
        motion[j] = q_guess[j] + motion[j]
    _clip(motion, lo, hi, out)


@nb.njit(cache=True)
def _evaluate(q, tk, rot_T, pos_t, rot, pos, jac_local, err, jac, jinv):
    (parent, kind, idx_q, P_rot, P_trans, o_rot, o_trans, Jw, tool_joint, oMi, iMf, col_ptr, cols) = tk
    tool_kinematics(
        q,
        parent,
        kind,
        idx_q,
        P_rot,
        P_trans,
        o_rot,
        o_trans,
        Jw,
        tool_joint,
        oMi,
        iMf,
        col_ptr,
        cols,
        rot,
        pos,
        jac_local,
    )
    pose_errors(rot, pos, jac_local, rot_T, pos_t, err, jac, jinv)


@nb.njit(cache=True)
def _newton(q, err, jac, jac_local, rot, jinv, curv, ns, free, q_lin, block_of, cost, gnorm, dec, step, mode):
    """``CellIK.newton`` for the blocks ``mode`` asks for (kernels.newton_blocks): the residuals' curvature on the
    FULL blocks that take it, the system, the decrement floor, and no step for a block whose system is not
    finite."""
    (
        q_ref,
        block_start,
        block_stop,
        arm_ptr,
        block_arms,
        lo_m,
        hi_m,
        w_err,
        w_reg,
        w_lim,
        held,
        free_bound,
        w_phi,
        phi_ref,
        w_m,
        logm,
        grad_m,
        floor,
        curved,
        any_curved,
    ) = ns
    if any_curved:
        want = np.zeros(curved.shape[0], dtype=np.bool_)
        any_want = False
        for b in range(curved.shape[0]):
            want[b] = curved[b] and mode[b] == FULL
            any_want = any_want or want[b]
        if any_want:
            residual_curvature(
                err,
                jac,
                jac_local,
                rot,
                jinv,
                free,
                w_err,
                block_start,
                block_stop,
                arm_ptr,
                block_arms,
                want,
                held,
                curv,
            )
    newton_blocks(
        err,
        jac,
        q,
        q_ref,
        block_start,
        block_stop,
        arm_ptr,
        block_arms,
        lo_m,
        hi_m,
        w_err,
        w_reg,
        w_lim,
        held,
        free,
        free_bound,
        w_phi,
        phi_ref,
        w_m,
        logm,
        grad_m,
        q_lin,
        curv,
        curved,
        cost,
        gnorm,
        dec,
        step,
        mode,
    )
    B = cost.shape[0]
    for b in range(B):
        if mode[b] == FULL and dec[b] < floor:
            gnorm[b] = 0.0
    bad = np.zeros(B, dtype=np.bool_)
    any_bad = False
    for j in range(step.shape[0]):
        if mode[block_of[j]] == FULL and not np.isfinite(step[j]):
            bad[block_of[j]] = True
            any_bad = True
    if any_bad:
        for j in range(step.shape[0]):
            if bad[block_of[j]]:
                step[j] = 0.0
        for b in range(B):
            if bad[b]:
                gnorm[b] = 0.0


@nb.njit(cache=True)
def _trial(q, alpha, step, trial, q_n, rot_n, pos_n, jl_n, err_n, jac_n, jv_n, cost_n, gnorm_n, dec_n, step_n, fixed):
    """The line search's trial point into the ``_n`` buffers: q + alpha (per block) step, clipped to the limits,
    evaluated, and its cost and gradient norm per block (COST: whether the step is wanted there, and so its
    Hessian, the line search's verdict and the gradient tell: ``_settle``). ``fixed``: what stays over the loop
    (solve_loop's arguments, ``curv`` and the COST modes)."""
    block_of, lo, hi, tk, rot_T, pos_t, curv, ns, free, tangent, q_lin, costs = fixed
    for j in range(q.shape[0]):
        trial[j] = q[j] + alpha[block_of[j]] * step[j]
    _clip(trial, lo, hi, q_n)
    _evaluate(q_n, tk, rot_T, pos_t, rot_n, pos_n, jl_n, err_n, jac_n, jv_n)
    _newton(
        q_n,
        err_n,
        jac_n,
        jl_n,
        rot_n,
        jv_n,
        curv,
        ns,
        free,
        q_lin if tangent else q_n,
        block_of,
        cost_n,
        gnorm_n,
        dec_n,
        step_n,
        costs,
    )


@nb.njit(cache=True)
def _settle(
    q, err, jac, jac_local, rot, jv, curv, ns, free, q_lin, block_of, cost, gnorm, dec, step, converged, mode, res
):
    """At an accepted point whose cost and gradient norm are known (COST): the Newton system of the blocks that
    go on, i.e. neither converged nor under ``res`` by their gradient, whose decrement floor and step only the
    whole system gives; then every block's convergence. A block that stops here needs no step: its Hessian,
    curvature and factor are left out, and its cost and gradient norm are what FULL would give, to the bit."""
    any_full = False
    for b in range(cost.shape[0]):
        go_on = not converged[b] and not gnorm[b] < res
        mode[b] = FULL if go_on else SKIP
        any_full = any_full or go_on
    if any_full:
        _newton(q, err, jac, jac_local, rot, jv, curv, ns, free, q_lin, block_of, cost, gnorm, dec, step, mode)
    for b in range(cost.shape[0]):
        converged[b] = converged[b] or gnorm[b] < res


@nb.njit(cache=True)
def solve_loop(q_init, rot_T, pos_t, tk, ns, free, tangent, q_lin, block_of, lo, hi, residual, max_it, out):
    """The loop of ``CellIK._solve_reference`` from q_init (already clipped, held joints set). ``tk``: the tool
    kinematics' tables (ToolFrames.kernel_args); ``ns``: the Newton system's constants (CellIK._solve_compiled
    says which); with ``tangent`` the m term is linearised about ``q_lin``, else there is none. ``out`` = (q, rot,
    pos, jac_local, err, jac, cost, iterations, converged) receives the solution: its evaluation, its cost per
    block, and per block the iterations taken and whether it converged."""
    _, rot, pos, jac_local, err, jac, cost, iterations, converged = out
    nq = q_init.shape[0]
    B = cost.shape[0]
    A = rot_T.shape[0]
    nv = jac.shape[1]
    q = q_init.copy()
    gnorm, dec, step = np.empty(B), np.empty(B), np.empty(nq)
    curv = np.zeros((nq, nq))  # the curved blocks' entries, rewritten at every evaluation
    costs = np.full(B, COST, dtype=np.int8)
    mode = np.empty(B, dtype=np.int8)
    for b in range(B):
        iterations[b] = 0
        converged[b] = False
    jv, jv_n = np.empty((A, 3, 3)), np.empty((A, 3, 3))  # each arm's Jr^-1 of its rotation error
    _evaluate(q, tk, rot_T, pos_t, rot, pos, jac_local, err, jac, jv)
    _newton(
        q, err, jac, jac_local, rot, jv, curv, ns, free, q_lin if tangent else q, block_of, cost, gnorm, dec, step,
        costs,
    )  # fmt: skip
    _settle(
        q, err, jac, jac_local, rot, jv, curv, ns, free, q_lin if tangent else q, block_of, cost, gnorm, dec, step,
        converged, mode, residual,
    )  # fmt: skip
    # the trial point's buffers; swapped with the current ones when a trial is taken
    q_n = np.empty(nq)
    rot_n, pos_n, jl_n = np.empty((A, 3, 3)), np.empty((A, 3)), np.empty((A, 6, nv))
    err_n, jac_n = np.empty((A, 6)), np.empty((6 * A, nv))
    cost_n, gnorm_n, dec_n, step_n = np.empty(B), np.empty(B), np.empty(B), np.empty(nq)
    trial = np.empty(nq)
    active = np.empty(B, dtype=np.bool_)
    worse = np.zeros(B, dtype=np.bool_)
    alpha = np.empty(B)
    fixed = (block_of, lo, hi, tk, rot_T, pos_t, curv, ns, free, tangent, q_lin, costs)
    for _ in range(max_it):
        done = True
        for b in range(B):
            if not converged[b]:
                done = False
        if done:
            break
        for b in range(B):
            active[b] = not converged[b]
            alpha[b] = 1.0 if active[b] else 0.0
        found = False
        for _ls in range(HALVINGS):
            _trial(
                q, alpha, step, trial, q_n, rot_n, pos_n, jl_n, err_n, jac_n, jv_n, cost_n, gnorm_n, dec_n, step_n,
                fixed,
            )  # fmt: skip
            any_worse = False
            for b in range(B):
                worse[b] = (cost_n[b] > cost[b] * ARMIJO_REL + ARMIJO_ABS) and active[b]
                if worse[b]:
                    any_worse = True
            if not any_worse:
                found = True
                break
            for b in range(B):
                if worse[b]:
                    alpha[b] *= 0.5
        if not found:
            # no decrease even for tiny steps: those blocks sit at a minimum already (to rounding)
            for b in range(B):
                if worse[b]:
                    converged[b] = True
                    alpha[b] = 0.0
            _trial(
                q, alpha, step, trial, q_n, rot_n, pos_n, jl_n, err_n, jac_n, jv_n, cost_n, gnorm_n, dec_n, step_n,
                fixed,
            )  # fmt: skip
        for b in range(B):
            if active[b]:
                iterations[b] += 1
        q, q_n = q_n, q
        rot, rot_n = rot_n, rot
        pos, pos_n = pos_n, pos
        jac_local, jl_n = jl_n, jac_local
        jv, jv_n = jv_n, jv
        err, err_n = err_n, err
        jac, jac_n = jac_n, jac
        cost, cost_n = cost_n, cost
        gnorm, gnorm_n = gnorm_n, gnorm
        step, step_n = step_n, step
        _settle(
            q, err, jac, jac_local, rot, jv, curv, ns, free, q_lin if tangent else q, block_of, cost, gnorm, dec,
            step, converged, mode, residual,
        )  # fmt: skip
    # the solution into the caller's arrays (the swaps may have left it in the trial buffers)
    o_q, o_rot, o_pos, o_jl, o_err, o_jac, o_cost = out[0], out[1], out[2], out[3], out[4], out[5], out[6]
    o_q[:] = q
    o_rot[:] = rot
    o_pos[:] = pos
    o_jl[:] = jac_local
    o_err[:] = err
    o_jac[:] = jac
    o_cost[:] = cost
