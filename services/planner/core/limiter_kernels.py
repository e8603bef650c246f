"""The limiter's per-frame vector arithmetic (core/limiter.py), compiled (numba): each piece was a dozen numpy calls
on a cell's joints, costing more to enter than to compute. Every expression is the numpy one's, operation for
operation and in the same order (elementwise IEEE arithmetic, so the same doubles; ``_clip`` is
``np.minimum(np.maximum(x, lo), hi)`` with numpy's NaN and tie behaviour). The limiter uses them with ``fast``
(its default); its numpy lines stay the readable statement and serve ``fast=False``, ``over_limit="rest"`` and
unbounded joints, and tests/test_limiter_fast.py holds the two limiters' commands equal to the bit.
"""

from __future__ import annotations

import math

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


# The rows of the limits' array the fused frame's kernels take (``JointLimiter._lim``): one argument for twelve, as
# numba's dispatch costs ~0.3 us an argument.
REST_V, REST_A, V_IN, A_IN, V_MAX, TWO_J, J_MAX, LOWER, UPPER, A_MAX, A_2J, A_2J_SQ = range(12)


@nb.njit(cache=True)
def target_in_limits(q_target: np.ndarray, lim: np.ndarray, out: np.ndarray) -> bool:
    """``_clip(q_target, lower, upper)`` into ``out`` if every joint is finite; False (``out`` untouched) if not."""
    for i in range(q_target.shape[0]):
        if not math.isfinite(q_target[i]):
            return False
    for i in range(q_target.shape[0]):
        out[i] = _clip(q_target[i], lim[LOWER, i], lim[UPPER, i])
    return True


@nb.njit(cache=True)
def _any_nonzero(x: np.ndarray, y: np.ndarray) -> bool:
    """``bool(x.any() or y.any())`` (a NaN counts as nonzero, as there)."""
    for i in range(x.shape[0]):  # noqa: SIM110  (numba compiles no generator into any())
        if x[i] != 0.0 or y[i] != 0.0:
            return True
    return False


@nb.njit(cache=True)
def _fitted_state(fit: np.ndarray, dt: float, lim: np.ndarray, rest: bool, out_v: np.ndarray, out_a: np.ndarray):
    """``_target_state(*derivatives)`` of a fit's products (velocity row, acceleration row), divided as
    ``target_derivatives`` divides them: by dt and by dt * dt."""
    n = out_v.shape[0]
    raw_v, raw_a = np.empty(n), np.empty(n)
    dt2 = dt * dt
    for i in range(n):
        raw_v[i] = fit[0, 0, i] / dt
        raw_a[i] = fit[1, 0, i] / dt2
    target_state(
        raw_v, raw_a, lim[REST_V], lim[REST_A], lim[V_IN], lim[A_IN], lim[V_MAX], lim[TWO_J], rest, out_v, out_a
    )


@nb.njit(cache=True)
def loop_target(
    fit3: np.ndarray,
    cubic: np.ndarray,
    fit_w: np.ndarray,
    dt: float,
    q_target: np.ndarray,
    q: np.ndarray,
    v: np.ndarray,
    a: np.ndarray,
    lim: np.ndarray,
    rest: bool,
    catch_up_s: float,
    out: np.ndarray,
) -> bool:
    """A frame of ``JointLimiter.__call__`` up to its ruckig call, where that frame is the velocity loop's: the
    target moving (the three-point fit's state), and both tries, the cubic's state and the parabola's, proven out
    of the frame's reach, so neither is planned. ``fit3``, ``cubic``, ``fit_w``: (2, 1, n), the fits' velocity and
    acceleration rows times the targets (the numpy products of ``target_derivatives`` and ``_cubic_derivatives``);
    ``lim``: the limits' rows (REST_V ...). True with the velocity loop's target velocity and acceleration in
    ``out`` (2, n); False, nothing written, where the frame is another one (a try to plan, a target at rest): the
    caller then takes the readable path, which computes it all again."""
    n = q.shape[0]
    v3, a3 = np.empty(n), np.empty(n)
    _fitted_state(fit3, dt, lim, rest, v3, a3)
    if not _any_nonzero(v3, a3):
        return False  # a target at rest: ruckig's own move to it
    vc, ac = np.empty(n), np.empty(n)
    _fitted_state(cubic, dt, lim, rest, vc, ac)
    j_max = lim[J_MAX]
    if not _any_nonzero(vc, ac) or not out_of_reach(q_target, q, v, a, vc, ac, j_max, dt):
        return False  # the cubic's state is planned
    if not out_of_reach(q_target, q, v, a, v3, a3, j_max, dt):
        return False  # the parabola's is
    vw, aw = np.empty(n), np.empty(n)
    _fitted_state(fit_w, dt, lim, rest, vw, aw)
    velocity_loop(
        vw,
        aw,
        q_target,
        q,
        catch_up_s,
        lim[V_IN],
        lim[LOWER],
        lim[UPPER],
        lim[A_MAX],
        lim[A_2J],
        lim[A_2J_SQ],
        lim[V_MAX],
        lim[TWO_J],
        out[0],
        out[1],
    )
    return True


@nb.njit(cache=True)
def settled_lag(pva: np.ndarray, q_target: np.ndarray, lim: np.ndarray, hist: np.ndarray) -> float:
    """The frame's lag, ``max |p - q_target|``, where its candidate state ``pva`` (3, n) is finite, within the
    position limits and provably stops within them (``stops_within``): nothing to brake or clip; the target
    history ``hist`` is then moved on a frame (``q_target`` into its last row but one, the newest). -1, nothing
    changed, where it is not: the caller checks it the readable way."""
    n = pva.shape[1]
    p, v, a = pva[0], pva[1], pva[2]
    lower, upper = lim[LOWER], lim[UPPER]
    for i in range(n):
        if not (math.isfinite(p[i]) and math.isfinite(v[i]) and math.isfinite(a[i])):
            return -1.0
        if p[i] < lower[i] or p[i] > upper[i]:
            return -1.0
    if not stops_within(p, v, a, lim[V_MAX], lim[A_MAX], lim[J_MAX], lim[TWO_J], lower, upper):
        return -1.0
    lag = 0.0
    for i in range(n):
        d = abs(p[i] - q_target[i])
        if d > lag:
            lag = d
    rows = hist.shape[0]
    for r in range(rows - 2):
        for i in range(n):
            hist[r, i] = hist[r + 1, i]
    for i in range(n):
        hist[rows - 2, i] = q_target[i]
    return lag
