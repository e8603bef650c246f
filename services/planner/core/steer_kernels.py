"""Scenario D's per-frame steering arithmetic for the ``state`` formulation, compiled (numba): log m and its
gradient, the slope of log m along each arm's free rotation, and the rate each arm's profile is asked for.

Entering each of these from Python (``manip_gradient.log_manipulability``, ``free_angle.free_angle_slope`` with
its numpy reductions, ``FreeAngleController.wanted_rates``' loop of float arithmetic) cost about as much as B's
whole step on a UR5 trio; here they are one call. It computes what those compute, operation for operation and in
their order, numpy's summation included (``reduceat_sum``), so the doubles are theirs to the bit
(tests/test_steer_kernels.py holds them equal on the cells' trajectories). Only blocks of one arm: a coupled
block's slope is a matrix product, which numpy hands to BLAS, whose order this does not reproduce.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

from .ik_loop import _clip, solve_loop
from .kernels import free_rotation_step
from .manip_gradient import log_m_and_grad

PAIRWISE_BLOCK = 128  # numpy's PW_BLOCKSIZE: longer runs are summed as two halves


@nb.njit(cache=True)
def _pairwise_sum(x, i0, n):
    """numpy's pairwise summation of x[i0 : i0 + n] (the inner loop of its float add reductions)."""
    if n < 8:
        res = -0.0
        for i in range(n):
            res += x[i0 + i]
        return res
    if n <= PAIRWISE_BLOCK:
        r = np.empty(8)
        for k in range(8):
            r[k] = x[i0 + k]
        i = 8
        while i < n - (n % 8):
            for k in range(8):
                r[k] += x[i0 + i + k]
            i += 8
        res = ((r[0] + r[1]) + (r[2] + r[3])) + ((r[4] + r[5]) + (r[6] + r[7]))
        while i < n:
            res += x[i0 + i]
            i += 1
        return res
    n2 = n // 2
    n2 -= n2 % 8
    return _pairwise_sum(x, i0, n2) + _pairwise_sum(x, i0 + n2, n - n2)


@nb.njit(cache=True)
def reduceat_sum(x, start, out):
    """np.add.reduceat(x, start) to the bit: each run's first element plus numpy's pairwise sum of the rest (a
    run that does not go forward is its first element alone)."""
    B = start.shape[0]
    for b in range(B):
        i0 = start[b]
        i1 = start[b + 1] if b + 1 < B else x.shape[0]
        res = x[i0]
        if i1 > i0 + 1:
            res += _pairwise_sum(x, i0 + 1, i1 - i0 - 1)
        out[b] = res


@nb.njit(cache=True)
def wanted_rates(phi, omega, slope, gain, rate_max, acc_max, jerk_max, taper, bound, out):
    """``FreeAngleController.wanted_rates``: per arm, the rate up the slope (tanh-saturated), tapered near the
    bound it heads for and no faster than can still stop before it. Python's min and max as written there."""
    for a in range(phi.shape[0]):
        phi_a = phi[a]
        want = rate_max * math.tanh(gain * slope[a] / rate_max)
        if want != want:  # NaN slope (an exact singularity): no rate, as the controller's
            want = 0.0
        room = bound - phi_a if want > 0 else bound + phi_a
        x = room / taper
        if x < 0.0:
            x = 0.0
        if x > 1.0:
            x = 1.0
        want *= x * x * (3.0 - 2.0 * x)
        left = room - abs(omega[a]) * acc_max / jerk_max
        if left < 0.0:
            left = 0.0
        stop = math.sqrt(2.0 * acc_max * left)
        if -stop > want:
            want = -stop
        if stop < want:
            want = stop
        out[a] = want


@nb.njit(cache=True)
def state_frame(
    jac_local,
    held,
    arm_start,
    arm_stop,
    arm_ptr,
    block_arms,
    block_start,
    damping,
    phi,
    omega,
    gain,
    rate_max,
    acc_max,
    jerk_max,
    taper,
    bound,
    logm,
    grad,
    slope,
    rates,
):
    """Into ``logm`` (A,), ``grad`` (nq,, zeroed by the caller), ``slope`` (A,) and ``rates`` (A,): log m, the
    gradient of sum_a log m_a, d log m / d phi and the wanted rates at a solution whose LOCAL Jacobians are
    ``jac_local`` and free angles ``phi``, the controller's rates being ``omega``, the free rotation's joint motion
    taken over every column but those ``held`` marks (nq, bool: a base the IK holds; None: none): the planner's
    ``_log_m``, ``_slope`` and the controller's ``wanted_rates`` in one call, every block one arm. (Written in
    place: a returned array costs its boxing, a few tenths of a microsecond each.)"""
    A, nq = jac_local.shape[0], jac_local.shape[2]
    log_m_and_grad(jac_local, arm_start, arm_stop, 0.0, logm, grad)
    m, t = np.empty(A), np.zeros((A, nq))
    free_rotation_step(jac_local, arm_start, arm_stop, arm_ptr, block_arms, damping, 1.0, m, t, held)
    # grad * t.sum(axis=0): numpy sums the rows in order
    g = np.empty(nq)
    for j in range(nq):
        s = t[0, j]
        for a in range(1, A):
            s = s + t[a, j]
        g[j] = grad[j] * s
    reduceat_sum(g, block_start, slope)
    wanted_rates(phi, omega, slope, gain, rate_max, acc_max, jerk_max, taper, bound, rates)


@nb.njit(cache=True)
def next_reference(phi, omega, dt, bound):
    """The end of ``FreeAngleController.update``: phi + omega dt, no further out than the bound or than the angle
    already reached, as its np.maximum / np.minimum compute it (NaN kept)."""
    out = np.empty(phi.shape[0])
    for a in range(phi.shape[0]):
        reach = abs(phi[a])
        if not (reach > bound or reach != reach):
            reach = bound
        x = phi[a] + omega[a] * dt
        if x < -reach or reach != reach:
            x = -reach
        if x > reach or reach != reach:
            x = reach
        out[a] = x
    return out


@nb.njit(cache=True)
def steering_choice(omega, settled):
    """The planner's np.where(np.abs(omega) > settled, np.sign(omega), 0).astype(int): the direction each arm's
    free angle is being steered, 0 where it is at rest."""
    out = np.zeros(omega.shape[0], dtype=np.int64)
    for a in range(omega.shape[0]):
        w = omega[a]
        if abs(w) > settled:
            out[a] = 1 if w > 0 else -1
    return out


@nb.njit(cache=True)
def _sign(x):
    # np.sign: +-1, 0 for either zero, NaN kept
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    if x == 0.0:
        return 0.0
    return x


@nb.njit(cache=True)
def twin_angles(phi, switching, target, bound):
    """(far, halfway): ``FreeAngleController.probe_angle(phi)`` (the bound opposite the side each arm is on, or
    heading for) and the planner's 0.5 (far + phi), as their numpy computes them."""
    n = phi.shape[0]
    far, mid = np.empty(n), np.empty(n)
    for a in range(n):
        side = _sign(target[a]) if switching[a] else _sign(phi[a])
        if side == 0.0:
            side = 1.0
        far[a] = -side * bound
        mid[a] = 0.5 * (far[a] + phi[a])
    return far, mid


@nb.njit(cache=True)
def weigh_twins(
    free_angle,
    angle,
    taper,
    m_twin,
    m_probe,
    m,
    m_far,
    m_mid,
    probe_phi,
    dt,
    up,
    down,
    dwell,
    switching,
    better_for,
    target,
):
    """A twin's solve weighed and a switch decided, the state formulation's, in place: m_probe[a] = m_twin[a] where
    the twin has settled within ``taper`` of its ``angle``, else -inf (the planner's ``_probe``); then
    ``FreeAngleController.consider`` with ``up`` = 1 + switch_margin and ``down`` = 1 - valley (``m_far`` and
    ``m_mid`` being the twins' m, one of them ``m_probe``). Returns the arms that start a switch."""
    n = m.shape[0]
    for a in range(n):
        m_probe[a] = m_twin[a] if abs(free_angle[a] - angle[a]) < taper else -np.inf
    started = np.zeros(n, dtype=np.bool_)
    for a in range(n):
        better = (not switching[a]) and (m_far[a] > m[a] * up) and (m_mid[a] > m[a] * down)
        b = better_for[a] + dt if better else 0.0
        if better and b >= dwell:
            started[a] = True
            switching[a] = True
            target[a] = probe_phi[a]
            b = 0.0
        better_for[a] = b
    return started


@nb.njit(cache=True)
def twin_solve(
    k,
    phi,
    switching,
    target,
    bound,
    q_twin,
    hold_idx,
    hold,
    rot_T,
    pos_t,
    tk,
    ns,
    block_of,
    lo,
    hi,
    residual,
    max_it,
    arm_start,
    arm_stop,
    scratch,
    q_out,
    grad_out,
    free_out,
    logm_out,
    far_out,
):
    """One twin's frame up to its weighing, the planner's ``_probe`` between the bookkeeping: the twins' angles
    (``twin_angles``; twin ``k`` 0 held at the far one, 1 at the halfway one), the twin's solve from its last
    solution ``q_twin`` (``CellIK.solve``'s: clipped to the limits, held joints at ``hold``, then
    ik_loop.solve_loop) with ``ns`` (``CellIK.loop_constants``, whose spring reference ``ns[13]`` receives the
    twin's angle here) and the log m and its gradient there (``manip_gradient.log_manipulability``). Writes the
    solution into ``q_out``, the gradient into ``grad_out`` (zeroed), its free angles, log m and the far angles
    into the rest; ``scratch`` = the solve's other outputs (rot, pos, jac_local, err, jac, cost, iterations,
    converged), read here only."""
    far, mid = twin_angles(phi, switching, target, bound)
    angle = ns[13]
    for a in range(far.shape[0]):
        far_out[a] = far[a]
        angle[a] = far[a] if k == 0 else mid[a]
    q_init = np.empty(q_twin.shape[0])
    _clip(q_twin, lo, hi, q_init)
    for i in range(hold_idx.shape[0]):
        q_init[hold_idx[i]] = hold[i]
    rot, pos, jac_local, err, jac, cost, iterations, converged = scratch
    out = (q_out, rot, pos, jac_local, err, jac, cost, iterations, converged)
    solve_loop(q_init, rot_T, pos_t, tk, ns, True, False, q_init, block_of, lo, hi, residual, max_it, out)
    for a in range(err.shape[0]):
        free_out[a] = err[a, 3]
    log_m_and_grad(jac_local, arm_start, arm_stop, 0.0, logm_out, grad_out)
