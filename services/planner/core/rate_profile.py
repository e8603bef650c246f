"""ruckig's velocity interface for one degree of freedom, compiled (numba): the jerk-limited profile from
(v0, a0) to a rate vf at rest acceleration, read a frame on, as D's controller asks ruckig for it for each arm
that is not switching (``FreeAngleController._profile_one`` with a rate, and ``_profile_all``, which gives the
same doubles).

Each call into ruckig's Python binding (inputs set as lists, calculate, at_time, duration) cost ~1.8 us an arm,
about a tenth of it ruckig's own arithmetic; D's frame made one to three a frame. This is ruckig's
``VelocityThirdOrderStep1`` with a zero target acceleration (its profiles tried in its order: ``time_none``'s
two solutions, then ``time_acc0``, for the direction of vd = vf - v0 and then the other), ``Profile::
check_for_velocity`` (its tolerances), and ``Trajectory::at_time`` on the one profile found, operation for
operation, so the doubles are ruckig's (tests/test_rate_profile.py holds them equal on random and edge states).
It covers the inputs the controller gives (clipped into the bounds, so ruckig's brake pre-profile never runs,
and a positive jerk bound); a non-finite input, or no profile found, returns False and the caller asks ruckig.
"""

from __future__ import annotations

import math

import numba as nb
import numpy as np

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)

DBL_EPSILON = 2.220446049250313e-16  # std::numeric_limits<double>::epsilon()
A_EPS = 1e-12  # ruckig's Profile::a_eps
V_PRECISION = 1e-8  # Profile::v_precision
A_PRECISION = 1e-10  # Profile::a_precision
T_MAX = 1e12  # Profile::t_max


@nb.njit(cache=True)
def _check_for_velocity(t, jf, a_max, a_min, acc0, a0, v0, vf, af, t_sum, j, a, v):
    """``Profile::check_for_velocity`` (UDDU; ``acc0``: ReachedLimits::ACC0): the phases' times ``t`` valid, their
    jerks, accelerations and velocities integrated into ``j``, ``a``, ``v``, and the end state on target."""
    if t[0] < 0:
        return False
    t_sum[0] = t[0]
    for i in range(6):
        if t[i + 1] < 0:
            return False
        t_sum[i + 1] = t_sum[i] + t[i + 1]
    if acc0 and t[1] < DBL_EPSILON:
        return False
    if t_sum[6] > T_MAX:
        return False
    j[0] = jf if t[0] > 0 else 0.0
    j[1] = 0.0
    j[2] = -jf if t[2] > 0 else 0.0
    j[3] = 0.0
    j[4] = -jf if t[4] > 0 else 0.0
    j[5] = 0.0
    j[6] = jf if t[6] > 0 else 0.0
    a[0], v[0] = a0, v0
    for i in range(7):
        a[i + 1] = a[i] + t[i] * j[i]
        v[i + 1] = v[i] + t[i] * (a[i] + t[i] * j[i] / 2)
    up = a_max > 0
    a_upp = (a_max if up else a_min) + A_EPS
    a_low = (a_min if up else a_max) - A_EPS
    return (
        abs(v[7] - vf) < V_PRECISION
        and abs(a[7] - af) < A_PRECISION
        and a[1] >= a_low
        and a[3] >= a_low
        and a[5] >= a_low
        and a[1] <= a_upp
        and a[3] <= a_upp
        and a[5] <= a_upp
    )


@nb.njit(cache=True)
def _time_none(t, a_max, a_min, j_max, a0, v0, vf, af, vd, t_sum, j, a, v):
    """``VelocityThirdOrderStep1::time_none``, returning after the first profile found."""
    h1 = (a0 * a0 + af * af) / 2 + j_max * vd
    if h1 >= 0.0:
        h1 = math.sqrt(h1)
        t[:] = 0.0
        t[0] = -(a0 + h1) / j_max
        t[2] = -(af + h1) / j_max
        if _check_for_velocity(t, j_max, a_max, a_min, False, a0, v0, vf, af, t_sum, j, a, v):
            return True
        t[:] = 0.0
        t[0] = (-a0 + h1) / j_max
        t[2] = (-af + h1) / j_max
        if _check_for_velocity(t, j_max, a_max, a_min, False, a0, v0, vf, af, t_sum, j, a, v):
            return True
    return False


@nb.njit(cache=True)
def _time_acc0(t, a_max, a_min, j_max, a0, v0, vf, af, vd, t_sum, j, a, v):
    """``VelocityThirdOrderStep1::time_acc0``."""
    t[:] = 0.0
    t[0] = (-a0 + a_max) / j_max
    t[1] = (a0 * a0 + af * af) / (2 * a_max * j_max) - a_max / j_max + vd / a_max
    t[2] = (-af + a_max) / j_max
    return _check_for_velocity(t, j_max, a_max, a_min, True, a0, v0, vf, af, t_sum, j, a, v)


@nb.njit(cache=True)
def rate_profile(v0, a0, vf, acc, jerk, dt, out):
    """(rate, acceleration) into ``out`` (2,) at min(dt, duration) along ruckig's profile from rate ``v0`` and
    acceleration ``a0`` (within +-acc already) to rate ``vf`` at zero acceleration, the acceleration bound
    ``acc`` and jerk bound ``jerk`` > 0. False, ``out`` untouched, where ruckig itself is to be asked (an input
    not finite, or none of the profiles checked)."""
    if not (math.isfinite(v0) and math.isfinite(a0) and math.isfinite(vf) and math.isfinite(dt)):
        return False
    if not (jerk > 0.0 and acc > 0.0) or a0 > acc or a0 < -acc:
        return False
    af = 0.0
    vd = vf - v0
    t, t_sum, j = np.empty(7), np.empty(7), np.empty(7)
    a, v = np.empty(8), np.empty(8)
    a_max = acc if vd >= 0 else -acc
    a_min = -acc if vd >= 0 else acc
    j_max = jerk if vd >= 0 else -jerk
    found = _time_none(t, a_max, a_min, j_max, a0, v0, vf, af, vd, t_sum, j, a, v)
    if not found:
        found = _time_acc0(t, a_max, a_min, j_max, a0, v0, vf, af, vd, t_sum, j, a, v)
    if not found:
        found = _time_none(t, a_min, a_max, -j_max, a0, v0, vf, af, vd, t_sum, j, a, v)
    if not found:
        found = _time_acc0(t, a_min, a_max, -j_max, a0, v0, vf, af, vd, t_sum, j, a, v)
    if not found:
        return False
    # Block::set_min_profile: the duration with the brake and accel pre- and post-profiles (none here)
    duration = t_sum[6] + 0.0 + 0.0
    x = duration if duration < dt else dt  # Python's min(dt, duration)
    if x >= duration:  # Trajectory::at_time past the end: constant acceleration from the end state
        td = x - (0.0 + t_sum[6])
        out[0] = v[7] + td * (a[7] + td * 0.0 / 2)
        out[1] = a[7] + td * 0.0
        return True
    k = 0  # std::upper_bound over the phases' end times
    while k < 7 and not (t_sum[k] > x):
        k += 1
    td = x
    if k > 0:
        td -= t_sum[k - 1]
    out[0] = v[k] + td * (a[k] + td * j[k] / 2)
    out[1] = a[k] + td * j[k]
    return True


@nb.njit(cache=True)
def rate_profiles(omega, accel, rates, switching, dt, rate_max, acc_max, jerk_max):
    """Every arm not ``switching``: (omega, accel) in place a frame on along its profile to ``rates[a]``, from
    omega and accel clipped into the bounds as the controller's ``_profile_one`` clips them (Python's min and
    max). False, with nothing changed, if some arm's profile is ruckig's to compute (``rate_profile``)."""
    n = omega.shape[0]
    res = np.empty((n, 2))
    for k in range(n):
        if switching[k]:
            continue
        w = omega[k]
        if -rate_max > w:
            w = -rate_max
        if rate_max < w:
            w = rate_max
        x = accel[k]
        if -acc_max > x:
            x = -acc_max
        if acc_max < x:
            x = acc_max
        if not rate_profile(w, x, rates[k], acc_max, jerk_max, dt, res[k]):
            return False
    for k in range(n):
        if not switching[k]:
            omega[k] = res[k, 0]
            accel[k] = res[k, 1]
    return True
