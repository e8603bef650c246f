"""The compiled velocity-interface profile (core/rate_profile.py) gives ruckig's doubles: against the controller's
own ruckig call for one arm on random and edge states (rates and accelerations at and past their bounds, targets
equal to or a hair from the current rate, frames far shorter and longer than a profile), and against the
controller's one ruckig problem for every arm. A non-finite input is left to ruckig."""

import numpy as np

from kinematics.cell_model import CellModel
from services.planner.core import rate_profile
from services.planner.core.free_angle import FreeAngleController, FreeAngleParams
from services.planner.core.ik import IKParams

DT = 1.0 / 144.0


def _params() -> FreeAngleParams:
    cell = CellModel.load("ur5_trio")
    ik, mp = IKParams.from_cell(cell), cell.config.manipulability
    return FreeAngleParams.from_config(cell.config.free_angle, ik.free_bound, ik.w_reg, mp.damping)


def _bits(x: float) -> bytes:
    return np.float64(x).tobytes()


def _state(rng: np.random.Generator, fa: FreeAngleParams) -> tuple[float, float, float, float]:
    R, A = fa.max_rate, fa.max_accel
    omega = float(rng.uniform(-1.2, 1.2) * R) if rng.random() < 0.7 else float(rng.choice([R, -R, 0.0, -0.0]))
    accel = float(rng.uniform(-1.2, 1.2) * A) if rng.random() < 0.7 else float(rng.choice([A, -A, 0.0, -0.0]))
    pick = rng.random()
    if pick < 0.6:
        rate = float(rng.uniform(-1.0, 1.0) * R)
    elif pick < 0.75:  # a hair from the current rate
        rate = float(omega + rng.normal(0.0, 1e-3) * 10.0 ** rng.integers(-12, 0))
    elif pick < 0.85:
        rate = min(max(omega, -R), R)
    else:
        rate = float(rng.choice([0.0, -0.0, R, -R, 0.999999 * R]))
    dt = float(rng.choice([DT, 1.5 * DT, 1e-3, 0.02, 1e-9, 0.5]))
    return omega, accel, rate, dt


def test_one_arm_is_ruckigs_to_the_bit():
    fa = _params()
    c = FreeAngleController(fa, 1)
    rng = np.random.default_rng(5)
    out = np.empty(2)
    for _ in range(100_000):
        omega, accel, rate, dt = _state(rng, fa)
        v, a = c._profile_one(0.0, omega, accel, dt, None, rate)
        v0 = min(max(omega, -fa.max_rate), fa.max_rate)
        a0 = min(max(accel, -fa.max_accel), fa.max_accel)
        assert rate_profile.rate_profile(v0, a0, rate, fa.max_accel, fa.max_jerk, dt, out), (omega, accel, rate)
        assert _bits(out[0]) == _bits(v) and _bits(out[1]) == _bits(a), (omega, accel, rate, dt)


def test_every_arm_at_once_is_the_controllers_ruckig_problem():
    """rate_profiles in place against the controller's one ruckig problem for every arm (``_profile_all``, the
    per-arm doubles), the switching arms, whose profile is the controller's own, left as they were."""
    fa = _params()
    n = 3
    mine, ref = FreeAngleController(fa, n), FreeAngleController(fa, n)
    rng = np.random.default_rng(6)
    for k in range(20_000):
        states = [_state(rng, fa) for _ in range(n)]
        omega, accel = np.array([s[0] for s in states]), np.array([s[1] for s in states])
        rates, dt = np.array([s[2] for s in states]), states[0][3]
        switching = rng.random(n) < 0.3 if k % 2 else np.zeros(n, dtype=bool)
        mine.omega, mine.accel = omega.copy(), accel.copy()
        ref.omega, ref.accel = omega.copy(), accel.copy()
        assert ref._profile_all([0.0] * n, rates.tolist(), dt)
        assert rate_profile.rate_profiles(
            mine.omega, mine.accel, rates, switching, dt, fa.max_rate, fa.max_accel, fa.max_jerk
        )
        free = ~switching
        assert mine.omega[free].tobytes() == ref.omega[free].tobytes()
        assert mine.accel[free].tobytes() == ref.accel[free].tobytes()
        assert mine.omega[switching].tobytes() == omega[switching].tobytes()
        assert mine.accel[switching].tobytes() == accel[switching].tobytes()


def test_a_non_finite_input_is_left_to_ruckig_and_changes_nothing():
    fa = _params()
    out = np.full(2, 7.0)
    for v0, a0, vf in ((np.nan, 0.0, 0.1), (0.1, np.nan, 0.1), (0.1, 0.0, np.nan), (np.inf, 0.0, 0.1)):
        assert not rate_profile.rate_profile(v0, a0, vf, fa.max_accel, fa.max_jerk, DT, out)
        assert np.all(out == 7.0)
    omega, accel = np.array([0.1, 0.2, 0.3]), np.zeros(3)
    rates = np.array([0.2, np.nan, 0.1])
    assert not rate_profile.rate_profiles(
        omega, accel, rates, np.zeros(3, dtype=bool), DT, fa.max_rate, fa.max_accel, fa.max_jerk
    )
    assert np.array_equal(omega, [0.1, 0.2, 0.3]) and np.all(accel == 0.0)
