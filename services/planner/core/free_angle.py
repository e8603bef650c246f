"""Scenario D's steering of the free angle (the rotation about each handle bar) towards higher manipulability.

Two formulations, measured against each other in docs/results.md (``analysis/d_candidates.py``):

- ``objective`` (the YuMi's choice): -w_m log m_a is a term of each frame's Newton objective, with its analytic
  gradient (``manip_gradient``), and the regulariser pulls towards the frame's initial guess (proximal), not
  towards a rest pose. Every frame is then one proximal step up log m within the set of configurations that
  hold the handles: the free angle, and on a 7-DOF arm the elbow's self-motion too, move by about
  gain * grad log m a frame (w_m = 2 w_reg gain), and nothing in the next solve pulls them back.
- ``state`` (the UR5's choice): the free angle is an explicit per-arm state (phi, omega, its acceleration)
  driven up the slope s = d log m / d phi (the gradient times the joint motion J+ e_x that turns the tool about
  its bar, the paper's direction) along a jerk-limited ruckig profile, omega* = max_rate tanh(gain s / max_rate);
  the IK holds the angle with a spring w_phi (phi - phi_ref)^2 that is always on. Every motion of the angle,
  climbs and side switches alike, is that profile's: rate, acceleration and jerk bounded. On a 6-DOF arm the
  free angle is the whole null space, so nothing else moves it.

Both climb to a local maximum. Where m along the free angle is U-shaped (the UR5: its two maxima sit at the
two bounds and trade places as the payload moves), a local climb stays on whichever side it started; so D keeps
a probe per arm, a second solution held at the opposite bound, and when the probe's m beats the arm's by
``switch_margin`` for ``switch_dwell_s`` the arm travels there. In ``state`` the profile turns to the far bound;
in ``objective`` the switch runs in phases (``FreeAngleController``) so that the objective and the spring hand
the angle over without a step: the old single spring ramp with a profile restarted from the IK's angle each
frame left the angle's jerk unbounded (up to 187 rad/s^3 in the UR5's joints, against a limit of 100).

The state reference starts each frame from the angle the IK reached, never from the last reference, so where
the pose needs the free angle (an arm at its reach) the IK takes it as B would and the controller does not wind
up; the spring is stiff against everything but the pose error, so the two agree closely (5 microradians in a
measured switch).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, Synchronization, Trajectory

from kinematics.blocks import Blocks
from schemas.cell import FreeAngleConfig

from . import kernels, manip_gradient, rate_profile, steer_kernels


@dataclass(frozen=True)
class FreeAngleParams:
    formulation: str
    w_m: float  # objective: weight of -log m
    w_phi: float
    gain: float  # state: (rad/s) per unit slope of log m per rad
    max_rate: float  # rad/s
    max_accel: float  # rad/s^2
    max_jerk: float  # rad/s^3
    taper: float  # rad
    arrive: float  # rad: a switch has arrived within this of its target
    bound: float  # rad, the reference's bound (the IK's free bound minus the margin)
    damping: float  # of the pseudo-inverse for the free-rotation direction
    switching: bool
    switch_margin: float
    valley: float
    switch_dwell: float  # s
    ramp: float  # s
    probe_iterations: int
    probe_every: int
    linearize: bool

    @classmethod
    def from_config(cls, cfg: FreeAngleConfig, free_bound: float, w_reg: float, damping: float) -> FreeAngleParams:
        return cls(
            formulation=cfg.formulation,
            w_m=2.0 * w_reg * cfg.objective_gain,
            w_phi=cfg.w_phi,
            gain=cfg.state_gain,
            max_rate=float(np.deg2rad(cfg.max_rate_deg_s)),
            max_accel=float(np.deg2rad(cfg.max_accel_deg_s2)),
            max_jerk=float(np.deg2rad(cfg.max_jerk_deg_s3)),
            taper=float(np.deg2rad(cfg.taper_deg)),
            arrive=float(np.deg2rad(0.1)),
            bound=free_bound - (float(np.deg2rad(cfg.bound_margin_deg)) if cfg.formulation == "state" else 0.0),
            damping=damping,
            switching=cfg.switching,
            switch_margin=cfg.switch_margin,
            valley=cfg.switch_valley,
            switch_dwell=cfg.switch_dwell_s,
            ramp=cfg.ramp_s,
            probe_iterations=cfg.probe_iterations,
            probe_every=cfg.probe_every,
            linearize=cfg.linearize,
        )


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


def smootherstep(x: np.ndarray | float) -> np.ndarray:
    """0 to 1 with zero first and second derivative at both ends: a weight ramped along it changes the IK's
    equilibrium with bounded jerk (smoothstep's second derivative steps at its ends)."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * x * (x * (6.0 * x - 15.0) + 10.0)


# The phases of a side switch (objective formulation), per arm.
IDLE, RAMP_ON, MOVE, RAMP_OFF = 0, 1, 2, 3


def free_angle_slope(
    jac_local: np.ndarray,
    blocks: Blocks,
    damping: float,
    grad: np.ndarray | None = None,
    held: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(m (A,), d log m / d phi (A,)): the slope of log m (summed over the arm's block; ``grad``, its gradient,
    if the caller has it) along the joint motion J+ e_x that turns each tool by one radian about its bar and
    holds the block's other tools (to first order only that); with ``held`` (nv, bool: a base the IK holds) that
    motion and the m returned are J's less those columns (``grad``, if not given, is over every column)."""
    A = len(blocks.arm_block)
    m, t = np.empty(A), np.zeros((A, jac_local.shape[2]))
    kernels.free_rotation_step(
        jac_local, blocks.arm_start, blocks.arm_stop, blocks.arm_ptr, blocks.arms, damping, 1.0, m, t, held
    )
    if grad is None:
        grad = manip_gradient.log_manipulability(jac_local, blocks.arm_start, blocks.arm_stop)[1]
    if not blocks.coupled:
        return m, np.add.reduceat(grad * t.sum(axis=0), blocks.start)
    return m, t @ grad


class FreeAngleController:
    """Per arm: the reference angle with its rate and acceleration (a jerk-limited profile from ruckig), the
    spring's weight scale, and the side switch.

    A switch of the objective formulation runs in three phases, each arm on its own clock: the spring ramps on
    (``smootherstep`` over ``ramp_s``) holding the angle where the switch found it, the reference then follows
    one ruckig trajectory planned once from rest there to rest at the target (its own state, never reset to the
    angle the IK reached, so the reference's velocity, acceleration and jerk are within the bounds exactly), and
    the spring ramps off at the target. The angle moves only while the spring is fully on, so the objective's
    pull and the spring never trade a moving angle between them."""

    def __init__(self, params: FreeAngleParams, n_arms: int):
        self.p = params
        self.n = n_arms
        self.omega = np.zeros(n_arms)
        self.accel = np.zeros(n_arms)
        self.spring = np.zeros(n_arms) if params.formulation == "objective" else np.ones(n_arms)
        self.switching = np.zeros(n_arms, dtype=bool)
        self.target = np.zeros(n_arms)
        self.better_for = np.zeros(n_arms)  # s the probe has been better by the margin
        self.switches = 0
        self.phase = np.full(n_arms, IDLE)
        self.clock = np.zeros(n_arms)  # s into the arm's phase
        self.ref = np.zeros(n_arms)  # objective: the switch's reference angle
        self._fresh = np.zeros(n_arms, dtype=bool)  # a switch that starts this frame (its hold angle not set yet)
        self._moves: list[Trajectory | None] = [None] * n_arms
        self._phi_last: np.ndarray | None = None
        self._rate_last = np.zeros(n_arms)
        self._busy = params.formulation != "objective"  # some arm switching or its spring still on
        self._no_spring = np.zeros(n_arms)
        self._stiff = np.full(n_arms, params.w_phi)
        self._otg = Ruckig(1)
        self._traj = Trajectory(1)
        # one arm's problem to a rate, and one to rest at a position: each keeps its interface and fixed targets
        # set (a pybind setter a call is a fair share of a call's cost)
        self._inp_rate, self._inp_rest = InputParameter(1), InputParameter(1)
        for inp, interface in (
            (self._inp_rate, ControlInterface.Velocity),
            (self._inp_rest, ControlInterface.Position),
        ):
            inp.max_velocity = [params.max_rate]
            inp.max_acceleration = [params.max_accel]
            inp.max_jerk = [params.max_jerk]
            inp.control_interface = interface
            inp.target_velocity = [0.0]
            inp.target_acceleration = [0.0]
        # every arm's rate loop as one ruckig problem, each joint on its own (``_profile_all``)
        self._otg_all = Ruckig(n_arms)
        self._inp_all = InputParameter(n_arms)
        self._traj_all = Trajectory(n_arms)
        self._inp_all.max_velocity = [params.max_rate] * n_arms
        self._inp_all.max_acceleration = [params.max_accel] * n_arms
        self._inp_all.max_jerk = [params.max_jerk] * n_arms
        self._inp_all.synchronization = Synchronization.No
        self._inp_all.control_interface = ControlInterface.Velocity
        self._inp_all.target_acceleration = [0.0] * n_arms

    def reset(self) -> None:
        self.omega[:] = 0.0
        self.accel[:] = 0.0
        self.switching[:] = False
        self.better_for[:] = 0.0
        self.phase[:] = IDLE
        self.clock[:] = 0.0
        self._fresh[:] = False
        self._moves = [None] * self.n
        self._phi_last = None
        self._rate_last = np.zeros(self.n)
        if self.p.formulation == "objective":
            self.spring[:] = 0.0
            self._busy = False

    @property
    def busy(self) -> bool:
        """Some arm is switching, or its spring still on (the objective formulation's idle state is neither)."""
        return self._busy

    def w_phi(self) -> np.ndarray:
        if not self._busy and self.p.formulation == "objective":
            return self._no_spring
        if self.p.formulation == "objective":
            return self.p.w_phi * self.spring  # already along smootherstep
        return self._stiff  # state: the spring is always fully on

    def probe_angle(self, phi: np.ndarray) -> np.ndarray:
        """Where each arm's probe is held: the bound opposite the side the arm is on (or heading for)."""
        side = np.where(self.switching, np.sign(self.target), np.sign(phi))
        return -np.where(side == 0, 1.0, side) * self.p.bound

    def consider(
        self, m: np.ndarray, m_far: np.ndarray, m_mid: np.ndarray, probe_phi: np.ndarray, dt: float
    ) -> np.ndarray:
        """Start a switch for arms whose far twin has beaten them by the margin for long enough, unless the
        valley on the way (the halfway twin) is deeper than ``valley`` below them; returns the arms that start."""
        p = self.p
        idle = ~self.switching if p.formulation != "objective" else self.phase == IDLE
        better = idle & (m_far > m * (1.0 + p.switch_margin)) & (m_mid > m * (1.0 - p.valley))
        self.better_for = np.where(better, self.better_for + dt, 0.0)
        start = better & (self.better_for >= p.switch_dwell)
        self.switching |= start
        self._busy = self._busy or bool(start.any())
        self.target = np.where(start, probe_phi, self.target)
        self.better_for[start] = 0.0
        self.switches += int(start.sum())
        if p.formulation == "objective":
            self.phase[start] = RAMP_ON
            self.clock[start] = 0.0
            self._fresh |= start
        return start

    def consider_weighed(
        self,
        free_angle: np.ndarray,
        angle: np.ndarray,
        m_twin: np.ndarray,
        m_probe: np.ndarray,
        m: np.ndarray,
        m_far: np.ndarray,
        m_mid: np.ndarray,
        probe_phi: np.ndarray,
        dt: float,
    ) -> np.ndarray:
        """state: a twin's m weighed in (``m_probe``, in place: ``m_twin`` where the twin settled within the taper
        of its ``angle``, else -inf) and ``consider`` run, in one compiled call (steer_kernels.weigh_twins)."""
        p = self.p
        start = steer_kernels.weigh_twins(
            free_angle,
            angle,
            p.taper,
            m_twin,
            m_probe,
            m,
            m_far,
            m_mid,
            probe_phi,
            dt,
            1.0 + p.switch_margin,
            1.0 - p.valley,
            p.switch_dwell,
            self.switching,
            self.better_for,
            self.target,
        )
        n = int(start.sum())
        if n:
            self._busy = True
            self.switches += n
        return start

    def _profile(self, a: int, phi: float, dt: float, position: float | None, velocity: float = 0.0) -> None:
        """One frame of arm ``a``'s jerk-limited profile from (phi, omega, accel): to ``position`` at rest, or
        (``position`` None) to the rate ``velocity``."""
        self.omega[a], self.accel[a] = self._profile_one(
            phi, float(self.omega[a]), float(self.accel[a]), dt, position, velocity
        )

    def _profile_one(
        self, phi: float, omega: float, accel: float, dt: float, position: float | None, velocity: float
    ) -> tuple[float, float]:
        """``_profile`` on plain floats: (rate, acceleration) a frame on from (phi, omega, accel)."""
        inp = self._inp_rate if position is None else self._inp_rest
        r, acc = self.p.max_rate, self.p.max_accel
        inp.current_position = [phi]
        inp.current_velocity = [min(max(omega, -r), r)]
        inp.current_acceleration = [min(max(accel, -acc), acc)]
        if position is None:
            inp.target_velocity = [velocity]
        else:
            inp.target_position = [position]
        traj = self._traj
        self._otg.calculate(inp, traj)
        _, v, a = traj.at_time(min(dt, traj.duration))
        return v[0], a[0]

    def _profile_all(self, phi: list[float], velocity: list[float], dt: float) -> bool:
        """``_profile`` to the rate ``velocity[a]`` for every arm at once: one unsynchronised ruckig problem, each
        arm's profile its own time-optimal one, read at dt (or, where it ends sooner, at its own end, as the
        single-arm call reads it), so the same doubles as the per-arm calls (measured on 300000 random states).
        False, with nothing changed, if ruckig refuses the problem."""
        inp = self._inp_all
        r, acc = self.p.max_rate, self.p.max_accel
        inp.current_position = phi
        inp.current_velocity = [min(max(w, -r), r) for w in self.omega.tolist()]
        inp.current_acceleration = [min(max(x, -acc), acc) for x in self.accel.tolist()]
        inp.target_velocity = velocity
        if self._otg_all.calculate(inp, self._traj_all) not in (Result.Working, Result.Finished):
            return False
        traj = self._traj_all
        _, v, a = traj.at_time(dt)
        for k, d in enumerate(traj.independent_min_durations):
            if d < dt:
                _, v_end, a_end = traj.at_time(d)
                v[k], a[k] = v_end[k], a_end[k]
        self.omega[:], self.accel[:] = v, a
        return True

    def _plan(self, a: int, phi: float, rate: float, accel: float, target: float | None) -> Trajectory:
        """A jerk-limited trajectory for arm ``a``'s reference, planned once: from (phi, rate, accel), clipped
        into the bounds, to rest at ``target``, or (``target`` None) to rest wherever braking ends."""
        p = self.p
        inp = InputParameter(1)
        inp.max_velocity = [p.max_rate]
        inp.max_acceleration = [p.max_accel]
        inp.max_jerk = [p.max_jerk]
        inp.current_position = [float(phi)]
        inp.current_velocity = [float(np.clip(rate, -p.max_rate, p.max_rate))]
        inp.current_acceleration = [float(np.clip(accel, -p.max_accel, p.max_accel))]
        if target is None:
            inp.control_interface = ControlInterface.Velocity
        else:
            inp.target_position = [float(target)]
        inp.target_velocity = [0.0]
        inp.target_acceleration = [0.0]
        traj = Trajectory(1)
        self._otg.calculate(inp, traj)
        return traj

    def _follow(self, a: int) -> bool:
        """Arm ``a``'s reference at its clock on its planned trajectory; True once the trajectory has ended."""
        traj = self._moves[a]
        assert traj is not None
        pos, v, acc = traj.at_time(min(self.clock[a], traj.duration))
        self.ref[a], self.omega[a], self.accel[a] = pos[0], v[0], acc[0]
        return bool(self.clock[a] >= traj.duration)

    def _switch_objective(self, phi: np.ndarray, rate: np.ndarray, accel: np.ndarray, dt: float) -> None:
        """One frame of every switching arm's phases (the class docstring says how they run)."""
        p = self.p
        for a in (int(i) for i in np.flatnonzero(self.phase != IDLE)):
            if self._fresh[a]:  # brake whatever motion the objective gave the angle, then move
                self._moves[a] = self._plan(a, phi[a], rate[a], accel[a], None)
                self._fresh[a] = False
            self.clock[a] += dt
            if self.phase[a] == RAMP_ON:
                self.spring[a] = float(smootherstep(self.clock[a] / p.ramp))
                if self._follow(a) and self.clock[a] >= p.ramp:
                    self.phase[a], self.clock[a] = MOVE, 0.0
                    self._moves[a] = self._plan(a, self.ref[a], 0.0, 0.0, self.target[a])
            elif self.phase[a] == MOVE:
                if self._follow(a):
                    self.ref[a], self.omega[a], self.accel[a] = self.target[a], 0.0, 0.0
                    self.phase[a], self.clock[a] = RAMP_OFF, 0.0
                    self._moves[a] = None
                    self.switching[a] = False
            elif self.phase[a] == RAMP_OFF:
                self.spring[a] = 1.0 - float(smootherstep(self.clock[a] / p.ramp))
                if self.clock[a] >= p.ramp:
                    self.phase[a], self.spring[a] = IDLE, 0.0

    def m_scale(self) -> np.ndarray | None:
        """objective: per arm, the share of the log m term it keeps (1 - the spring's), so the two hand the
        angle over along one smootherstep; None while no arm switches (every arm keeps all of it)."""
        if self.p.formulation != "objective" or not self._busy:
            return None
        return 1.0 - self.spring

    def wanted_rates(self, phi: np.ndarray, slope: np.ndarray) -> list[float]:
        """state: the rate each arm's profile is asked for, up the slope of log m (``tanh``-saturated at
        ``max_rate``), tapered near the bound it heads for, and no faster than can still stop before that bound
        (braking at max_accel, after the jerk ramp). steer_kernels.wanted_rates compiles the same."""
        p = self.p
        # plain floats: numpy's scalar calls cost more than the arithmetic here (a third of D's frame, measured)
        rate_max, acc_max, jerk_max, taper, bound = p.max_rate, p.max_accel, p.max_jerk, p.taper, p.bound
        phis, omegas, slopes = phi.tolist(), self.omega.tolist(), slope.tolist()
        rates: list[float] = []
        for a in range(self.n):
            phi_a = phis[a]
            want = rate_max * math.tanh(p.gain * slopes[a] / rate_max)
            if want != want:  # NaN: log m has no gradient at an exact singularity (a fixed arm pulled straight)
                want = 0.0
            room = bound - phi_a if want > 0 else bound + phi_a
            x = min(max(room / taper, 0.0), 1.0)
            want *= x * x * (3.0 - 2.0 * x)
            # no faster than can still stop before the bound (braking at max_accel, after the jerk ramp)
            stop = math.sqrt(2.0 * acc_max * max(room - abs(omegas[a]) * acc_max / jerk_max, 0.0))
            rates.append(min(max(want, -stop), stop))
        return rates

    def update(self, phi: np.ndarray, slope: np.ndarray, dt: float, rates: np.ndarray | None = None) -> np.ndarray:
        """The next frame's reference angle per arm, from the angle the IK reached and the slope of log m there;
        ``rates``: ``wanted_rates(phi, slope)`` where the caller has computed it (the planner's compiled frame;
        the arms not switching then take ruckig's rate profile compiled, rate_profile.py, the same doubles)."""
        p = self.p
        if p.formulation == "objective":
            rate = np.zeros(self.n) if self._phi_last is None or dt <= 0 else (phi - self._phi_last) / dt
            self._phi_last = phi
            accel = (rate - self._rate_last) / dt if dt > 0 else np.zeros(self.n)
            self._rate_last = rate
            if not self._busy:
                self.omega = rate  # the objective moves the angle itself; the profile's state follows it
                return phi
            self._switch_objective(phi, rate, accel, dt)
            idle = self.phase == IDLE
            self.omega = np.where(idle, rate, self.omega)
            self._busy = not bool(idle.all())
            return np.where(idle, phi, self.ref)
        self._phi_last = phi
        rate_max = p.max_rate
        # the compiled frame's caller: every arm not switching along its rate profile in one call (ruckig's own
        # doubles, rate_profile.py), which says whether it covered them; the switching arms below, as before
        compiled = rates is not None and rate_profile.rate_profiles(
            self.omega, self.accel, rates, self.switching, dt, rate_max, p.max_accel, p.max_jerk
        )
        switching = self.switching.tolist()
        phis = phi.tolist()
        rates_l: list[float] = []
        if compiled:
            per_arm = any(switching)
        else:
            rates_l = self.wanted_rates(phi, slope) if rates is None else rates.tolist()
            # no arm switching: the arms' rate loops in one ruckig call; else one call an arm (a 3-arm problem
            # with a switching arm's interface Position cost more than the three, measured)
            per_arm = any(switching) or not self._profile_all(phis, rates_l, dt)
        if per_arm:
            omegas, accels, targets = self.omega.tolist(), self.accel.tolist(), self.target.tolist()
            for a in range(self.n):
                phi_a = phis[a]
                if switching[a]:
                    omegas[a], accels[a] = self._profile_one(phi_a, omegas[a], accels[a], dt, targets[a], 0.0)
                    if abs(targets[a] - phi_a) < p.arrive and abs(omegas[a]) < 0.05 * rate_max:
                        self.switching[a] = False
                elif not compiled:
                    omegas[a], accels[a] = self._profile_one(phi_a, omegas[a], accels[a], dt, None, rates_l[a])
            self.omega[:], self.accel[:] = omegas, accels
        # never further out than the bound or than the angle already reached (the IK's own bound may hold it
        # a little past the reference's: clipping it back in would be a jump)
        if rates is not None:  # the compiled frame's caller: the same in one call
            return steer_kernels.next_reference(phi, self.omega, dt, p.bound)
        reach = np.maximum(p.bound, np.abs(phi))
        return np.minimum(np.maximum(phi + self.omega * dt, -reach), reach)
