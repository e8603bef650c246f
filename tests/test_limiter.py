"""The acceleration- and jerk-limiter: a stream within the limits passes through untouched; anything else comes out
within every joint's velocity, acceleration and jerk limit as the report measures them (backward differences),
every joint of every arm arriving together."""

import numpy as np
import pytest

from analysis.metrics import backward_derivative
from services.planner.core.limiter import JointLimiter, LimiterError

DT = 1.0 / 144.0


def _limits(n=6):
    return np.full(n, 3.0), np.full(n, 5.0), np.full(n, 100.0)


def _run(limiter, targets):
    return np.array([limiter(q, DT).q for q in targets])


def _within(commands, v, a, j, start):
    """Max |derivative| / limit per order, from the start at rest (three copies of it before the commands)."""
    q = np.vstack([start, start, start, commands])
    t = np.arange(len(q)) * DT
    return [float(np.max(np.abs(backward_derivative(q, t, k)) / lim)) for k, lim in ((1, v), (2, a), (3, j))]


def test_a_stream_within_the_limits_passes_through_exactly():
    v, a, j = _limits()
    t = np.arange(600) * DT
    # a slow motion per joint that starts at rest (zero velocity, acceleration and jerk at t = 0), well within
    # the limits (velocity < 0.3 rad/s, acceleration < 1 rad/s^2)
    targets = 0.05 * (1.0 - np.cos(2.0 * t))[:, None] ** 2 * np.linspace(0.5, 1.0, 6)
    lim = JointLimiter(v, a, j)
    lim.reset(targets[0])
    out = _run(lim, targets[1:])
    np.testing.assert_array_equal(out, targets[1:])
    assert lim.limited_steps == 0 and lim.max_lag == 0.0


def test_a_stream_with_jerk_within_the_limits_passes_through_exactly():
    # a swing with 44 rad/s^3 of jerk (of 100) that starts and ends at rest: the parabola's state would lag it by
    # the jerk x dt and leave every next frame out of reach; the cubic's is exact to its snap
    v, a, j = _limits()
    t = np.arange(720) * DT
    x = np.clip(t, 0.0, 1.0)
    swing = 0.04 * np.sin(10.0 * t) * x**3 * (10.0 - 15.0 * x + 6.0 * x * x)
    targets = swing[:, None] * np.linspace(0.5, 1.0, 6)
    assert np.abs(np.diff(targets, 3, axis=0)).max() / DT**3 > 40.0
    lim = JointLimiter(v, a, j)
    lim.reset(targets[0])
    out = _run(lim, targets[1:])
    np.testing.assert_array_equal(out, targets[1:])
    assert lim.limited_steps == 0 and lim.cubic_passed > 0.9 * len(out)


def test_a_jump_comes_out_within_every_limit_and_all_joints_arrive_together():
    v, a, j = _limits()
    start = np.zeros(6)
    goal = np.array([0.4, -0.3, 0.2, 0.1, -0.05, 0.25])
    lim = JointLimiter(v, a, j)
    lim.reset(start)
    out = _run(lim, [goal] * 400)
    assert max(_within(out, v, a, j, start)) <= 1.0 + 1e-6
    reached = np.abs(out - goal) < 1e-9
    first = [int(np.argmax(reached[:, k])) for k in range(6)]
    assert reached[max(first) :].all()
    # synchronised: every joint arrives in the same frame (none runs ahead of the others), and the first frame
    # out of rest is one profile scaled (phase synchronisation: along the line between the configurations)
    assert len(set(first)) == 1
    np.testing.assert_allclose(out[0] / goal, np.full(6, out[0, 0] / goal[0]), rtol=1e-9)
    assert lim.limited_steps == first[0]


def test_a_noisy_fast_stream_stays_within_the_limits():
    v, a, j = _limits(12)
    rng = np.random.default_rng(3)
    t = np.arange(800) * DT
    targets = 0.6 * np.sin(6.0 * t)[:, None] + rng.normal(0, 2e-3, (len(t), 12))
    lim = JointLimiter(v, a, j)
    lim.reset(targets[0])
    out = _run(lim, targets[1:])
    assert max(_within(out, v, a, j, targets[0])) <= 1.0 + 1e-6
    assert lim.limited_steps > 0


def test_variable_frame_times_and_a_hold_then_resume():
    v, a, j = _limits(3)
    lim = JointLimiter(v, a, j)
    lim.reset(np.zeros(3))
    for dt in (0.004, 0.009, 0.007, 0.02):
        step = lim(np.full(3, 0.01), dt)
        assert np.all(np.isfinite(step.q)) and step.duration_s >= dt - 1e-12
    lim.hold(step.q)
    assert np.array_equal(lim.v, np.zeros(3)) and np.array_equal(lim.q, step.q)


def test_a_hold_at_a_velocity_goes_on_from_it_in_the_named_joints_only():
    """``hold(q, joints, v)``: the named joints go on from ``q`` at ``v`` (clipped into the velocity limits), not at
    rest; the others keep their state; a non-finite velocity is refused."""
    v_max, a, j = _limits(3)
    lim = JointLimiter(v_max, a, j)
    lim.reset(np.zeros(3))
    for _ in range(20):
        lim(np.full(3, 1.0), DT)
    before_q, before_v = lim.q.copy(), lim.v.copy()
    joints = np.array([True, True, False])
    lim.hold(np.array([0.1, 0.2, 9.0]), joints, np.array([0.5, -7.0, 4.0]))
    np.testing.assert_array_equal(lim.q, [0.1, 0.2, before_q[2]])
    np.testing.assert_array_equal(lim.v, [0.5, -3.0, before_v[2]])
    assert lim.a[0] == lim.a[1] == 0.0
    step = lim(np.array([0.1, 0.2, 1.0]), DT)  # the first joint moving on, not starting from rest
    assert step.q[0] > 0.1 + 0.4 * DT
    with pytest.raises(ValueError, match="finite"):
        lim.hold(np.zeros(3), joints, np.array([0.0, np.nan, 0.0]))


def test_bad_input_is_refused():
    v, a, j = _limits(2)
    with pytest.raises(ValueError, match="acceleration limits"):
        JointLimiter(v, np.array([5.0, 0.0]), j)
    lim = JointLimiter(v, a, j)
    with pytest.raises(RuntimeError, match="reset"):
        lim(np.zeros(2), DT)
    lim.reset(np.zeros(2))
    with pytest.raises(ValueError, match="finite"):
        lim(np.array([0.0, np.nan]), DT)
    with pytest.raises(ValueError, match="dt"):
        lim(np.zeros(2), 0.0)
    assert issubclass(LimiterError, RuntimeError)


def test_no_command_passes_a_joint_position_limit():
    # Targets that race towards a limit and sit on it, then jump beyond it: ruckig alone (its open-source edition
    # has no position limits) swings past while braking; the limiter's commands never leave [lower, upper].
    v, a, j = _limits(2)
    lower, upper = np.array([-1.0, -0.2]), np.array([1.0, 0.2])
    # the limiter's tracking before (a 0.1 s velocity loop on the three-point fit, no rest test): it reaches for
    # the limit hard enough to swing past it, so the invariant has to brake
    eager = {"catch_up_s": 0.1, "window": 3, "over_limit": "rest", "rest_tol": 0.0}
    lim = JointLimiter(v, a, j, lower=lower, upper=upper, **eager)
    lim.reset(np.zeros(2))
    t = np.arange(300) * DT
    ramp = np.minimum(2.5 * t, 1.0)[:, None] * np.array([1.0, -0.2])  # 2.5 rad/s into the limit, then on it
    targets = np.vstack([ramp, np.tile([1.5, -0.5], (100, 1))])  # then beyond both limits
    out = _run(lim, targets)
    assert np.all(out >= lower) and np.all(out <= upper)
    assert np.max(out[:, 0]) == pytest.approx(1.0, abs=1e-6)  # it does get there
    # by braking in time, within the velocity, acceleration and jerk limits, not by clipping
    assert lim.braked > 0 and lim.position_clipped == 0
    assert max(_within(out, v, a, j, np.zeros(2))) <= 1.0 + 1e-6
    free = JointLimiter(v, a, j, **eager)  # the same stream with no position limits does swing past the limit
    free.reset(np.zeros(2))
    assert np.max(_run(free, ramp[:, :])[:, 0]) > 1.0 + 1e-4


@pytest.mark.parametrize("window", [3, 7])
def test_a_target_that_jumps_and_stays_is_reached_exactly_without_circling_it(window):
    # the fit of a target at rest leaves rounding in its derivatives; taken for motion, the velocity loop circled
    # the target instead of ruckig's time-optimal move to it
    v, a, j = _limits()
    lim = JointLimiter(v, a, j, window=window)
    lim.reset(np.zeros(6))
    goal = np.array([0.15, -0.1, 0.1, 0.3, -0.2, 0.6])
    out = _run(lim, [goal] * 300)
    gap = np.max(np.abs(out - goal), axis=1)
    arrived = int(np.argmax(gap == 0.0))
    assert gap[arrived] == 0.0 and np.all(gap[arrived:] == 0.0)
    assert np.all(np.diff(gap[:arrived]) <= 1e-12)  # closing in all the way, never past the goal and back
    assert max(_within(out, v, a, j, np.zeros(6))) <= 1.0 + 1e-6


def test_bad_tracking_options_are_refused():
    v, a, j = _limits(2)
    with pytest.raises(ValueError, match="over_limit"):
        JointLimiter(v, a, j, over_limit="zero")
