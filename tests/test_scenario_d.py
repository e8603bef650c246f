"""Scenario D: the free angle steered up log m, so that the next solve does not undo it, smoothly and within the
bound B and C use; its objective terms in the compiled kernel equal the numpy statement of them; A, B and C are
untouched by them."""

import numpy as np
import pinocchio as pin
import pytest

from services.planner.core.free_angle import FreeAngleController, FreeAngleParams
from services.planner.core.ik import CellIK, FreeAngleTerms
from services.planner.core.manip_gradient import log_manipulability
from services.planner.core.planner import Planner
from tests.unheld import unheld

DT = 1.0 / 144.0


def _targets_near(cell, q, rng, noise=0.02):
    poses = [p * pin.exp6(np.r_[0, 0, 0, rng.normal(0, noise, 3)]) for p in cell.tool_poses(q)]
    return np.array([p.rotation.T for p in poses]), np.array([p.translation for p in poses])


@pytest.mark.parametrize("tangent", [False, True])
def test_kernel_with_d_terms_matches_the_numpy_reference(cell, rng, random_q, tangent):
    ik = CellIK(cell)
    q = random_q(cell, rng, margin=0.3)
    rot_T, pos = _targets_near(cell, q + rng.normal(0, 0.02, q.shape), rng)
    A = len(cell.arms)
    phi_ref = rng.normal(0, 0.2, A)
    tan = None
    if tangent:
        q0 = q + rng.normal(0, 0.01, q.shape)
        tan = (q0, log_manipulability(ik.tools.compute(q0)[2], ik.arm_start, ik.arm_stop)[1])
    terms = FreeAngleTerms(np.full(A, 7.0), phi_ref, w_m=0.3, tangent=tan)
    ev = ik.evaluate(q, rot_T, pos, terms)
    cost, gnorm, _ = ik.newton(ev, q, True, terms)
    ik.objective_reference(ev, q, True, terms)
    np.testing.assert_allclose(
        gnorm, [np.linalg.norm(ev.grad[b:e]) for b, e in zip(ik.block_start, ik.block_stop)], rtol=1e-9
    )
    if not tangent:  # the tangent's constant part (log m at q0) is left out of the kernel's cost, not its gradient
        np.testing.assert_allclose(cost, ev.cost, rtol=1e-10)


def test_no_terms_and_zero_terms_give_the_same_bits(cell, rng, random_q):
    """A, B and C pass no terms; zero terms must be the same arithmetic."""
    ik = CellIK(cell)
    q = random_q(cell, rng)
    rot_T, pos = _targets_near(cell, q, rng)
    ev = ik.evaluate(q, rot_T, pos)
    A = len(cell.arms)
    plain = ik.newton(ev, cell.rest_q, True)
    zero = ik.newton(ev, cell.rest_q, True, FreeAngleTerms(np.zeros(A), np.zeros(A)))
    for x, y in zip(plain, zero):
        assert np.array_equal(x, y)


def _run(planner, payload, frames):
    return [planner.step(payload, DT) for _ in range(frames)]


def test_d_raises_m_over_b_at_home_and_the_solve_does_not_undo_it(cell):
    """On the D the UR5 cell holds to B's side by default (tests/test_free_angle_range.py holds that one)."""
    cell = unheld(cell)
    b, d = Planner(cell, "B"), Planner(cell, "D")
    b.start(), d.start()
    home = cell.home
    out_b, out_d = _run(b, home, 5)[-1], _run(d, home, 200)
    m_d = out_d[-1].manipulability
    assert np.all(m_d >= out_b.manipulability - 1e-9) and np.mean(m_d) > 1.02 * np.mean(out_b.manipulability)
    # persistence: with the payload at rest, no frame gives back what the steering gained (m only climbs, where
    # C under the paper's regulariser falls back to B's every frame)
    m = np.array([o.manipulability for o in out_d])
    assert np.all(np.diff(m, axis=0) > -1e-9)
    # the handles are held: the pose residual is the solver's
    assert np.max(out_d[-1].pos_err) < 1e-6 and np.max(out_d[-1].rot_err) < 1e-5


def test_d_stays_within_the_free_angle_bound_and_moves_smoothly(cell):
    """A slow turn of the payload, 20 degrees over 3 s and back: the free angle never leaves B's bound, and no
    joint's velocity steps (backward differences stay small from frame to frame)."""
    d = Planner(cell, "D")
    d.start()
    bound = d.ik.params.free_bound
    n = 432
    s = 0.5 - 0.5 * np.cos(np.linspace(0, 2 * np.pi, n))
    outs = [d.step(cell.home * pin.SE3(pin.rpy.rpyToMatrix(0, 0, np.deg2rad(20) * x), np.zeros(3)), DT) for x in s]
    phi = np.array([o.free_angle for o in outs])
    assert np.all(np.abs(phi) <= bound + 1e-3)
    q = np.array([o.q for o in outs])
    acc = np.abs(np.diff(q, 2, axis=0)) / DT**2
    assert acc.max() < 100.0  # rad/s^2: no jump anywhere (a branch jump in one frame is 1e3 and more)


def _params(formulation: str, **changes) -> FreeAngleParams:
    base = dict(
        formulation=formulation,
        w_m=0.0,
        w_phi=10.0,
        gain=50.0,
        max_rate=np.deg2rad(30),
        max_accel=np.deg2rad(60),
        max_jerk=np.deg2rad(300),
        taper=np.deg2rad(5),
        arrive=np.deg2rad(0.1),
        bound=np.deg2rad(44.5),
        damping=1e-4,
        switching=False,
        switch_margin=0.1,
        valley=0.15,
        switch_dwell=0.1,
        ramp=0.25,
        probe_iterations=2,
        probe_every=2,
        linearize=True,
    )
    base.update(changes)
    return FreeAngleParams(**base)


def _derivatives(h: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return np.diff(h, 1, axis=0) / DT, np.diff(h, 2, axis=0) / DT**2, np.diff(h, 3, axis=0) / DT**3


def test_free_angle_controller_bounds_rate_acceleration_and_jerk():
    """The state formulation, the IK following its reference exactly: a steep slope up for one arm and down for
    the other, both saturate, then stop at the bound, the reference within every bound, jerk included."""
    p = _params("state")
    c = FreeAngleController(p, 2)
    phi = np.zeros(2)
    history = [phi]
    for _ in range(600):
        phi = c.update(phi, np.array([5.0, -5.0]), DT)
        history.append(phi)
    h = np.array(history)
    rate, acc, jerk = _derivatives(h)
    assert np.abs(rate).max() <= p.max_rate * (1 + 1e-9)
    assert np.abs(acc).max() <= p.max_accel * (1 + 1e-6)
    assert np.abs(jerk).max() <= p.max_jerk * (1 + 1e-6)
    assert np.all(np.abs(h) <= p.bound + 1e-12)
    np.testing.assert_allclose(h[-1], [p.bound, -p.bound], atol=np.deg2rad(0.5))


@pytest.mark.parametrize("formulation", ["state", "objective"])
def test_a_side_switch_is_one_jerk_limited_move_and_the_spring_hands_over_smoothly(formulation):
    """A switch from one bound to the other (the planner starts it when the far twin is better): the reference
    moves within the rate, acceleration and jerk bounds, arrives, and (objective) the spring's weight ramps on
    before and off after along a curve with no step in its first two derivatives, the log m term's share the
    complement; then the arm is idle again, one switch counted."""
    p = _params(formulation, switching=True, bound=np.deg2rad(45 if formulation == "objective" else 44.5))
    c = FreeAngleController(p, 1)
    phi = np.array([p.bound])
    refs, springs, scales = [phi], [], []
    flat = np.zeros(1)
    for k in range(1000):
        if k == 10:  # the far twin has been better for the dwell: start
            c.consider(np.array([1.0]), np.array([2.0]), np.array([1.0]), c.probe_angle(phi), p.switch_dwell)
        springs.append(c.w_phi()[0] / p.w_phi)
        scale = c.m_scale()
        scales.append(1.0 if scale is None else scale[0])
        phi = c.update(phi, flat, DT)
        refs.append(phi)
    h = np.array(refs)
    rate, acc, jerk = _derivatives(h)
    assert c.switches == 1 and not c.switching.any()
    assert formulation == "state" or not c.busy  # the state formulation's spring is always on
    np.testing.assert_allclose(h[-1], [-p.bound], atol=np.deg2rad(0.1))
    assert np.abs(rate).max() <= p.max_rate * (1 + 1e-6)
    assert np.abs(acc).max() <= p.max_accel * (1 + 1e-6)
    assert np.abs(jerk).max() <= p.max_jerk * (1 + 1e-6)
    if formulation == "objective":
        w = np.array(springs)
        assert w.max() == pytest.approx(1.0) and w[0] == 0.0 and w[-1] == 0.0
        np.testing.assert_allclose(np.array(scales)[w > 0], 1.0 - w[w > 0])
        # the reference moves only while the spring is fully on
        moving = np.abs(np.diff(h[:, 0])) > 0
        assert np.all(w[moving] == pytest.approx(1.0))
        # smootherstep: the weight's second difference is small everywhere (smoothstep's steps by 6/ramp^2)
        assert np.abs(np.diff(w, 2)).max() / DT**2 < 6.0 / p.ramp**2


def test_d_on_the_ur5_switches_sides_smoothly_and_keeps_m_above_b():
    """On the circle the UR5's better side of the free angle moves from one bound to the other: D's twin at the
    other bound finds it and the arm travels there, within the bound. Over the run D's mean and minimum m are
    B's or more, the switches are few (each earns the margin), and D's commands stay within the UR5's joint
    acceleration and jerk limits, so the limiter has nothing to change (B's commands on this path do the same)."""
    from bench.common import payload_poses

    cell = unheld("ur5_trio")
    poses = payload_poses(cell, "circle", 2200)
    b, d = Planner(cell, "B"), Planner(cell, "D")
    b.start(), d.start()
    out_b = [b.step(p, DT) for p in poses]
    out_d = [d.step(p, DT) for p in poses]
    assert 1 <= d.steer.switches <= 8
    phi = np.array([o.free_angle for o in out_d])
    assert np.all(np.abs(phi) <= d.ik.params.free_bound + 1e-3)
    m_b = np.array([o.manipulability for o in out_b])
    m_d = np.array([o.manipulability for o in out_d])
    assert m_d.mean() >= m_b.mean() and m_d.min() >= m_b.min()
    q = np.array([o.q for o in out_d])
    _, acc_limit, jerk_limit = cell.joint_limits()
    _, acc, jerk = _derivatives(q)
    assert np.all(np.abs(acc[1:]) <= acc_limit) and np.all(np.abs(jerk[1:]) <= jerk_limit)


def test_continue_as_d_starts_steering_where_the_free_angle_is(cell):
    b = Planner(cell, "B")
    b.start()
    b.step(cell.home, DT)
    d = b.continue_as("D")
    c, bound = d._phi_c, d.steer.p.bound  # a range's centre and half width (ur5_trio: [-45, -40] degrees)
    np.testing.assert_allclose(d.phi_ref, np.clip(b.free_angle, c - bound, c + bound))
    out = d.step(cell.home, DT)
    # no jump on the switch: D's first frame is one step of the objective's gradient ascent from B's solution
    # (about objective_gain x |grad log m|, here up to ~0.01 rad; the live limiter smooths it)
    assert np.max(np.abs(out.q - b.q)) < 0.02
