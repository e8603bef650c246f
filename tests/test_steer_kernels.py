"""D's compiled steering (core/steer_kernels.py) changes no result: each kernel gives the Python it replaces to
the bit (numpy's reductions and Python's min / max included), and the planner with it gives the Python path's
commands, m, errors, free angles and steering state to the bit over the committed trajectories, switches
included. The controller's reused ruckig inputs give what a problem set up from scratch gives."""

import numpy as np
import pytest
from ruckig import ControlInterface, InputParameter, Ruckig, Trajectory

from bench.common import payload_poses
from kinematics.cell_model import CellModel
from services.planner.core import steer_kernels
from services.planner.core.free_angle import FreeAngleController, FreeAngleParams
from services.planner.core.ik import IKParams
from services.planner.core.planner import SETTLED_RATE, Planner
from tests.unheld import unheld

DT = 1.0 / 144.0


def _bits_equal(x, y) -> bool:
    x, y = np.asarray(x), np.asarray(y)
    return x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes()


def _same(x, y) -> bool:
    """To the bit, except a NaN's sign (a NaN phi comes out of the compiled arithmetic with its sign bit set): no
    comparison, and no other value, tells two NaNs apart."""
    x, y = np.asarray(x), np.asarray(y)
    nan = np.isnan(x)
    return _bits_equal(nan, np.isnan(y)) and _bits_equal(x[~nan], y[~nan])


def test_reduceat_sum_is_numpys_to_the_bit():
    rng = np.random.default_rng(11)
    for k in range(3000):
        n = int(rng.integers(1, 400))
        x = rng.normal(size=n) * 10.0 ** rng.integers(-8, 8, n)
        x[rng.random(n) < 0.1] = 0.0
        x[rng.random(n) < 0.1] = -0.0
        starts = np.sort(rng.choice(n, size=int(rng.integers(1, min(n, 12) + 1)), replace=False)).astype(np.int64)
        if k % 5 == 0:  # runs that do not go forward: numpy gives their first element
            starts = starts[::-1].copy()
        out = np.empty(len(starts))
        steer_kernels.reduceat_sum(x, starts, out)
        assert _bits_equal(out, np.add.reduceat(x, starts)), (n, starts)


def _planner_pair(name: str) -> tuple[Planner, Planner]:
    """``name``; "<cell>:state": the cell with D's state formulation (a mobile cell's bases held by the heading
    planner then reach the compiled steering); "<cell>:unheld": the cell's D over the whole bound, switching."""
    name, _, formulation = name.partition(":")
    cell = CellModel.load(name)
    if formulation == "unheld":
        cell = unheld(cell)
    elif formulation:
        fa = cell.config.free_angle.model_copy(update={"formulation": formulation})
        cell = CellModel(cell.config.model_copy(update={"free_angle": fa}))
    return Planner(cell, "D"), Planner(cell, "D", compiled_steer=False)


def test_the_compiled_frame_is_the_python_steering_to_the_bit():
    """At every frame's solution of a run: log m, its gradient, the slope along the free rotation and the rates
    the controller asks ruckig for, against the planner's and the controller's Python."""
    compiled, _ = _planner_pair("ur5_trio")
    assert compiled._compiled_steer
    compiled.start()
    p = compiled
    checked = 0
    for pose in payload_poses(p.cell, "square")[:1500]:
        q_guess = p.q_guess
        r = p.ik.solve(p.cell.handle_targets(pose), p._start_point(), q_guess, True)
        logm, grad, slope, rates = p._state_frame(r)
        logm_py, grad_py = p._log_m(r)
        slope_py = p._slope(r, grad_py)
        assert _bits_equal(logm, logm_py) and _bits_equal(grad, grad_py) and _bits_equal(slope, slope_py)
        # the controller steers the angle less the range's centre (ur5_trio holds D to [-45, -40] degrees)
        assert _bits_equal(rates, np.array(p.steer.wanted_rates(r.free_angle - p._phi_c, slope_py)))
        p.step(pose, DT)
        checked += 1
    assert checked == 1500


def test_wanted_rates_and_the_tail_are_the_pythons_on_edge_states():
    """Random states: at and past the bound, rates at and past their limits, zero and negative zero slopes, NaN."""
    cell = CellModel.load("ur5_trio")
    ik, mp = IKParams.from_cell(cell), cell.config.manipulability
    fa = FreeAngleParams.from_config(cell.config.free_angle, ik.free_bound, ik.w_reg, mp.damping)
    c = FreeAngleController(fa, 3)
    rng = np.random.default_rng(2)
    special = np.array([0.0, -0.0, fa.bound, -fa.bound, np.nan, 1e-300])
    for k in range(5000):
        phi = rng.uniform(-1.2 * fa.bound, 1.2 * fa.bound, 3)
        slope = rng.normal(size=3) * 10.0 ** rng.integers(-6, 3, 3)
        c.omega = rng.uniform(-1.5 * fa.max_rate, 1.5 * fa.max_rate, 3)
        if k % 3 == 0:
            for x in (phi, slope, c.omega):
                pick = rng.random(3) < 0.3
                x[pick] = rng.choice(special, int(pick.sum()))
        out = np.empty(3)
        steer_kernels.wanted_rates(
            phi, c.omega, slope, fa.gain, fa.max_rate, fa.max_accel, fa.max_jerk, fa.taper, fa.bound, out
        )
        assert _same(out, np.array(c.wanted_rates(phi, slope)))
        reach = np.maximum(fa.bound, np.abs(phi))
        ref = np.minimum(np.maximum(phi + c.omega * DT, -reach), reach)
        assert _same(steer_kernels.next_reference(phi, c.omega, DT, fa.bound), ref)
        choice = np.where(np.abs(c.omega) > SETTLED_RATE, np.sign(c.omega), 0).astype(int)
        assert _bits_equal(steer_kernels.steering_choice(c.omega, SETTLED_RATE), choice)


@pytest.mark.parametrize(
    "cell, trajectory",
    [
        ("ur5_trio", "square"),
        ("ur5_trio:unheld", "circle"),
        ("ur5_trio:unheld", "square"),
        ("ur5_trio_diffdrive:state", "circle"),
    ],
)
def test_the_planner_with_compiled_steering_is_the_python_path_to_the_bit(cell, trajectory):
    """Its twins too (steer_kernels.twin_solve: their solutions, m and gradients) where D switches sides, on a
    cell whose bases the heading planner holds as well (the twin's held joints), and D held to a range."""
    compiled, python = _planner_pair(cell)
    assert compiled._compiled_steer and compiled._twin_compiled and not python._compiled_steer
    assert _bits_equal(compiled.start(), python.start())
    for k, pose in enumerate(payload_poses(compiled.cell, trajectory)):
        dt = DT * (1.5 if k % 7 == 0 else 1.0)  # the twins' weighing sums the frames' own dt
        a, b = compiled.step(pose, dt), python.step(pose, dt)
        for f in ("q", "manipulability", "pos_err", "rot_err", "free_angle", "iterations", "manip_choice"):
            assert _bits_equal(getattr(a, f), getattr(b, f)), f
        for f in ("omega", "accel", "switching", "target", "better_for"):
            assert _bits_equal(getattr(compiled.steer, f), getattr(python.steer, f)), f
        assert _bits_equal(compiled.phi_ref, python.phi_ref)
        if not compiled.fa.switching:  # ur5_trio's D held to [-45, -40] degrees: no twins
            assert compiled.q_probe is None and python.q_probe is None
            continue
        assert compiled.q_probe is not None and python.q_probe is not None
        for j in (0, 1):
            assert _bits_equal(compiled.q_probe[j], python.q_probe[j])
            assert _bits_equal(compiled.m_probe[j], python.m_probe[j])
            assert _bits_equal(compiled._probe_tangent[j][1], python._probe_tangent[j][1])
    assert compiled.steer.switches == python.steer.switches
    if cell == "ur5_trio:unheld":
        assert compiled.steer.switches > 0  # side switches were among the frames


def _scratch_profile(fa: FreeAngleParams, phi, omega, accel, dt, position, velocity):
    """One arm's profile as a problem set up from nothing: the reference for the controller's reused inputs."""
    inp, traj = InputParameter(1), Trajectory(1)
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [fa.max_rate], [fa.max_accel], [fa.max_jerk]
    inp.current_position = [phi]
    inp.current_velocity = [min(max(omega, -fa.max_rate), fa.max_rate)]
    inp.current_acceleration = [min(max(accel, -fa.max_accel), fa.max_accel)]
    if position is None:
        inp.control_interface = ControlInterface.Velocity
        inp.target_velocity = [velocity]
    else:
        inp.target_position = [position]
        inp.target_velocity = [0.0]
    inp.target_acceleration = [0.0]
    Ruckig(1).calculate(inp, traj)
    _, v, a = traj.at_time(min(dt, traj.duration))
    return v[0], a[0]


def test_the_reused_profile_inputs_are_a_fresh_problem_to_the_bit():
    cell = CellModel.load("ur5_trio")
    ik, mp = IKParams.from_cell(cell), cell.config.manipulability
    fa = FreeAngleParams.from_config(cell.config.free_angle, ik.free_bound, ik.w_reg, mp.damping)
    c = FreeAngleController(fa, 1)
    rng = np.random.default_rng(4)
    for _ in range(3000):
        phi = float(rng.uniform(-fa.bound, fa.bound))
        omega = float(rng.uniform(-1.2, 1.2) * fa.max_rate * (rng.random() < 0.8))
        accel = float(rng.uniform(-1.2, 1.2) * fa.max_accel * (rng.random() < 0.8))
        # positions and rates in turn, in random order, so each input sees the other's calls in between
        position = float(rng.choice([-fa.bound, fa.bound, phi + rng.normal(0, 1e-3)])) if rng.random() < 0.5 else None
        velocity = float(rng.uniform(-fa.max_rate, fa.max_rate))
        c.omega[0], c.accel[0] = omega, accel
        c._profile(0, phi, DT, position, velocity)
        v, a = _scratch_profile(fa, phi, omega, accel, DT, position, velocity)
        assert c.omega[0] == v and c.accel[0] == a


def test_the_twins_angles_and_weighing_are_the_pythons_on_random_states():
    """probe_angle and the halfway angle, and a twin's m weighed in plus ``consider``, compiled against the
    controller's numpy: switching arms, zero and NaN angles, twins not settled, dwell reached and not."""
    cell = CellModel.load("ur5_trio")
    ik, mp = IKParams.from_cell(cell), cell.config.manipulability
    fa = FreeAngleParams.from_config(cell.config.free_angle, ik.free_bound, ik.w_reg, mp.damping)
    compiled, python = FreeAngleController(fa, 3), FreeAngleController(fa, 3)
    rng = np.random.default_rng(9)
    starts = 0
    for k in range(5000):
        phi = rng.uniform(-fa.bound, fa.bound, 3)
        phi[rng.random(3) < 0.1] = rng.choice([0.0, -0.0, np.nan])
        switching = rng.random(3) < 0.3
        target = rng.choice([-fa.bound, fa.bound, 0.0], 3)
        better_for = rng.uniform(0, 1.5 * fa.switch_dwell, 3) * (rng.random(3) < 0.7)
        for c in (compiled, python):
            c.switching, c.target, c.better_for = switching.copy(), target.copy(), better_for.copy()
        far, mid = steer_kernels.twin_angles(phi, compiled.switching, compiled.target, fa.bound)
        far_py = python.probe_angle(phi)
        assert _same(far, far_py) and _same(mid, 0.5 * (far_py + phi))
        twin_phi = far + rng.normal(0, fa.taper, 3)
        m = rng.uniform(0.01, 0.1, 3)
        m_twin = m * rng.uniform(0.8, 1.3, 3)
        m_other = np.where(rng.random(3) < 0.2, -np.inf, m * rng.uniform(0.8, 1.3, 3))
        dt = DT * int(rng.integers(1, 4))
        mine, theirs = [m_twin.copy(), m_other.copy()], [m_twin.copy(), m_other.copy()]
        j = k % 2
        started = compiled.consider_weighed(twin_phi, far, m_twin, mine[j], m, mine[0], mine[1], far, dt)
        settled = np.abs(twin_phi - far) < fa.taper
        theirs[j] = np.where(settled, m_twin, -np.inf)
        started_py = python.consider(m, theirs[0], theirs[1], far, dt)
        assert _bits_equal(started, started_py) and _bits_equal(mine[j], theirs[j])
        for f in ("switching", "target", "better_for", "switches"):
            assert _bits_equal(getattr(compiled, f), getattr(python, f)), f
        starts += int(started.sum())
    assert starts > 100  # switches did start


def test_a_nan_slope_asks_no_rate_and_the_reference_stays_finite():
    """An arm at an exact singularity (ur5_trio's held D on square2m, the payload 1-2 m out of a fixed arm's reach,
    frame 4916: its sixth singular value 3e-12) has no gradient of log m: its slope is NaN. Its wanted rate is 0
    in the Python and the compiled kernel alike, the controller brakes it and its reference stays finite (the
    NaN reached ruckig, which raised, and the replay stopped)."""
    cell = CellModel.load("ur5_trio")
    ik, mp = IKParams.from_cell(cell), cell.config.manipulability
    fa = FreeAngleParams.from_config(cell.config.free_angle, ik.free_bound, ik.w_reg, mp.damping)
    c = FreeAngleController(fa, 3)
    phi = np.array([0.0, 0.2 * fa.bound, -0.2 * fa.bound])
    slope = np.array([np.nan, 0.5, -0.5])
    c.omega = np.array([0.5 * fa.max_rate, 0.0, 0.0])
    rates = np.empty(3)
    steer_kernels.wanted_rates(phi, c.omega, slope, fa.gain, fa.max_rate, fa.max_accel, fa.max_jerk, fa.taper,
                               fa.bound, rates)  # fmt: skip
    assert rates[0] == 0.0 and c.wanted_rates(phi, slope)[0] == 0.0
    assert rates[1] > 0.0 > rates[2]
    for given in (None, rates):
        c2 = FreeAngleController(fa, 3)
        c2.omega = np.array([0.5 * fa.max_rate, 0.0, 0.0])
        for _ in range(200):
            ref = c2.update(phi, slope, DT, None if given is None else given.copy())
            assert np.all(np.isfinite(ref))
        assert abs(c2.omega[0]) < 1e-9  # braked to rest
