"""D's rate loops (core/free_angle.py): every arm's jerk-limited profile in one unsynchronised ruckig call gives
the per-arm calls' rates and accelerations to the bit, profiles that end within the frame included."""

import numpy as np

from kinematics.cell_model import CellModel
from services.planner.core.free_angle import FreeAngleController, FreeAngleParams
from services.planner.core.ik import IKParams

DT = 1.0 / 144.0


def test_one_call_for_every_arm_is_the_per_arm_calls_to_the_bit():
    cell = CellModel.load("ur5_trio")
    ik, mp = IKParams.from_cell(cell), cell.config.manipulability
    params = FreeAngleParams.from_config(cell.config.free_angle, ik.free_bound, ik.w_reg, mp.damping)
    n = 3
    batched, single = FreeAngleController(params, n), FreeAngleController(params, n)
    rng = np.random.default_rng(5)
    r, acc = params.max_rate, params.max_accel
    ended = 0
    for k in range(3000):
        phi = rng.uniform(-params.bound, params.bound, n)
        # some arms at their target rate already, some at rest, some past the limits (clipped first)
        omega = rng.uniform(-1.2 * r, 1.2 * r, n) * (rng.random(n) < 0.8)
        accel = rng.uniform(-1.2 * acc, 1.2 * acc, n) * (rng.random(n) < 0.8) * (1e-3 if k % 3 == 0 else 1.0)
        rates = np.where(rng.random(n) < 0.3, np.clip(omega, -r, r), rng.uniform(-r, r, n))
        for c in (batched, single):
            c.omega, c.accel = omega.copy(), accel.copy()
        assert batched._profile_all(phi.tolist(), rates.tolist(), DT)
        ended += sum(d < DT for d in batched._traj_all.independent_min_durations)
        for a in range(n):
            single._profile(a, float(phi[a]), DT, None, float(rates[a]))
        assert np.array_equal(batched.omega, single.omega) and np.array_equal(batched.accel, single.accel)
    assert ended > 100  # profiles that end within the frame were among them
