"""The limiter's per-frame vector arithmetic (core/limiter.py), compiled (numba): each piece was a dozen numpy calls
on a cell's joints, costing more to enter than to compute. Every expression is the numpy one's, operation for
operation and in the same order (elementwise IEEE arithmetic, so the same doubles; ``_clip`` is
``np.minimum(np.maximum(x, lo), hi)`` with numpy's NaN and tie behaviour). The limiter uses them with ``fast``
(its default); its numpy lines stay the readable statement and serve ``fast=False``, ``over_limit="rest"`` and
unbounded joints, and tests/test_limiter_fast.py holds the two limiters' commands equal to the bit.
"""

from __future__ import annotations

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

# Target derivatives are kept this far inside the limits: ruckig refuses a target state it could not hold.
TARGET_SLACK = 0.98
# A gap is out of a frame's reach (limiter.py's fast path) when it is this many times what the jerk limit can close.
UNREACHABLE_MARGIN = 2.0


@nb.njit(cache=True, inline="always")
def _clip(x: float, lo: float, hi: float) -> float:
    if x < lo:
        x = lo
    if x > hi:
        x = hi
    return x


@nb.njit(cache=True)
def target_state(
    v_t: np.ndarray,
    a_t: np.ndarray,
    rest_v: np.ndarray,
    rest_a: np.ndarray,
    v_in: np.ndarray,
    a_in: np.ndarray,
    v_max: np.ndarray,
    two_j: np.ndarray,
    rest: bool,
    out_v: np.ndarray,
    out_a: np.ndarray,
) -> None:
    """``JointLimiter._target_state`` with over_limit "clip"; rest_v, rest_a: rest_tol times the limits."""
    for i in range(v_t.shape[0]):
        v, a = v_t[i], a_t[i]
        if rest:
            if abs(v) < rest_v[i]:
                v = 0.0
            if abs(a) < rest_a[i]:
                a = 0.0
        v = _clip(v, -v_in[i], v_in[i])
        a = _clip(a, -a_in[i], a_in[i])
        room = v_max[i] - abs(v)
        if room < 0.0:
            room = 0.0
        outward = np.sqrt(two_j[i] * room) * TARGET_SLACK
        out_v[i] = v
        out_a[i] = _clip(a, -outward, outward) if v * a > 0 else a


@nb.njit(cache=True)
def out_of_reach(
    q_target: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    v_t: np.ndarray,
    a_t: np.ndarray,
    j_max: np.ndarray,
    dt: float,
) -> bool:
    """``JointLimiter._out_of_reach`` (once the limiter has a state)."""
    n = q.shape[0]
    over_a = over_v = over_p = False
    half, sixth = dt / 2.0, dt * dt / 6.0
    for i in range(n):
        jdt = UNREACHABLE_MARGIN * j_max[i] * dt
        if abs(a_t[i] - a[i]) > jdt:
            over_a = True
        if abs(v_t[i] - v[i] - a[i] * dt) > jdt * half:
            over_v = True
        if abs(q_target[i] - q[i] - (v[i] + 0.5 * a[i] * dt) * dt) > jdt * sixth:
            over_p = True
    return over_a or over_v or over_p


@nb.njit(cache=True)
def _stopping_speed(distance: float, a: float, a_2j: float, a_2j_sq: float) -> float:
    d = distance
    if d < 0.0:
        d = 0.0
    return TARGET_SLACK * (a * (np.sqrt(a_2j_sq + 2.0 * d / a) - a_2j))


@nb.njit(cache=True)
def velocity_loop(
    v_t: np.ndarray,
    a_t: np.ndarray,
    q_target: np.ndarray,
    q: np.ndarray,
    catch_up_s: float,
    v_in: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
    a_max: np.ndarray,
    a_2j: np.ndarray,
    a_2j_sq: np.ndarray,
    v_max: np.ndarray,
    two_j: np.ndarray,
    out_v: np.ndarray,
    out_a: np.ndarray,
) -> None:
    """The velocity loop's target (velocity and acceleration) of ``JointLimiter.__call__``, finite limits."""
    for i in range(q.shape[0]):
        v = v_t[i] + (q_target[i] - q[i]) / catch_up_s
        v = _clip(v, -v_in[i], v_in[i])
        lo = _stopping_speed(q[i] - lower[i], a_max[i], a_2j[i], a_2j_sq[i])
        hi = _stopping_speed(upper[i] - q[i], a_max[i], a_2j[i], a_2j_sq[i])
        v = _clip(v, -lo, hi)
        room = v_max[i] - abs(v)
        if room < 0.0:
            room = 0.0
        outward = np.sqrt(two_j[i] * room) * TARGET_SLACK
        out_v[i] = v
        out_a[i] = _clip(a_t[i], -outward, outward) if v * a_t[i] > 0 else a_t[i]


@nb.njit(cache=True)
def stops_within(
    p: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    v_max: np.ndarray,
    a_max: np.ndarray,
    j_max: np.ndarray,
    two_j: np.ndarray,
    lower: np.ndarray,
    upper: np.ndarray,
) -> bool:
    """``JointLimiter._stops_within``."""
    n = p.shape[0]
    for i in range(n):
        if abs(v[i]) > v_max[i] or abs(a[i]) > a_max[i]:
            return False
    for i in range(n):
        if abs(v[i] + a[i] * abs(a[i]) / two_j[i]) > v_max[i]:
            return False
    for i in range(n):
        abs_v, abs_a = abs(v[i]), abs(a[i])
        v_zero_a = abs(v[i] + a[i] * abs_a / two_j[i])
        t = abs_a / j_max[i] + v_zero_a / a_max[i] + a_max[i] / j_max[i]
        reach = abs_v * t + 0.5 * a_max[i] * t * t
        if not (p[i] - reach > lower[i] and p[i] + reach < upper[i]):
            return False
    return True
