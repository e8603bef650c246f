"""Acceleration- and jerk-limited joint commands (ruckig), for every scenario; the planner's solutions are the
targets, the limiter's output is what is commanded.

Each frame, ruckig plans from the last command's state (position, velocity, acceleration: the state of one
continuous trajectory, carried from frame to frame) to the new target, under per-joint velocity, acceleration
and jerk limits, with the frame's duration as the shortest duration allowed, and with the target's velocity and
acceleration estimated from the last targets: for a moving target first those of the cubic through the last four
(exact for a target moving with constant jerk), then those of the parabola through the last three (exact for
constant acceleration). With the parabola alone, a target moving with constant jerk was out of reach from the
state the frame before had left (the parabola's acceleration lags it by jerk x dt) once its jerk was over ~6 % of
the limit: scenario D's jerk-limited free-angle motion on the UR5 was limited in 4120 of 4484 circle frames,
0.56 mm behind. Where the target can be reached within the frame, the command is the target itself and nothing
changes. Where it cannot, a target at rest (every fitted derivative of the parabola below ``rest_tol`` of its
limit: the fit of a held target leaves rounding) is approached by ruckig's own time-optimal move to it; a moving
one by a velocity loop under the same limits: the target's velocity, now from the parabola fitted over the last
``window`` targets (7, 49 ms at 144 Hz: the three-point fit carries a tracker's jitter amplified by 1/dt and
1/dt^2) and clipped into the limits, plus the remaining gap over ``catch_up_s`` (0.5 s).
The command is where that trajectory is after the frame; the next frame plans on from there, and passes the
target through again once it is in reach within a frame.

The tracking parameters were measured against each other on D's teleoperation runs (analysis/limiter_candidates.py,
docs/results.md): the limiter before (a 0.1 s loop on the three-point fit, and a target whose fitted derivatives
exceeded the limits aimed at at rest) lagged the operator by 12.0 / 10.9 mm mean (UR5 / YuMi) and deformed the
tools' arrangement by 26 / 36 mm p99; the loop chased the jitter and, being eager, overshot what it caught up with.

All joints of all arms are one ruckig problem, phase-synchronised: where the motion allows it (from a state at
rest, or moving along the line to the target) every joint's profile is the same profile scaled, so all arms move
along the straight line between the two configurations with one common time scaling; where it does not, ruckig
falls back to time synchronisation, every joint of every arm arriving at its target at the same instant. The
arms hold one payload, so a lag that let one arm arrive before another would strain it; arriving together, the
tools' relative poses are those of the targets again at every arrival, and in between they deviate only by how
differently the joints' profiles progress (``analysis.metrics`` measures that: the drift, each tool's position
relative to the tools' centroid against the same for the targets, and the deformation, against the best rigid
copy of the targets' arrangement, which is what would strain a rigid payload). While the velocity loop catches
up, the joints do not progress in proportion; a payload stage before the IK (``payload_limiter.py``) was measured
as the alternative and did not do better at limits that keep the lag comparable (docs/results.md).

Every command lies on that one trajectory, whose jerk, acceleration and velocity are within the limits at every
instant, so the backward differences of the commands at any frame rate are within them too (a backward
difference is a weighted mean of the derivative over its window); the velocity guard stays the last check.

Differential-drive bases are not given to it (``CellModel.limited_q``): limited joint by joint, a base's x, y
and yaw leave its arc wherever the limiter cuts into a step, and put back on the arc from where it stood, the
shortened arc ends beside the planned path, which a base that cannot move sideways never makes up (measured on
square2m's second side: 4-5 cm offline, 7-30 cm live). The heading planner bounds their motion itself
(services/planner/core/heading.py), along arcs.

Joint position limits (``lower``, ``upper``) are not ruckig's to keep (its open-source edition ignores
``max_position``): a time-optimal move to a target near a limit can swing past it, and so can a velocity loop.
The limiter keeps an invariant instead: every state it commands can still brake to rest within the limits
(ruckig's velocity interface to zero velocity, each joint at its own limits). A frame's candidate state that
breaks it, or leaves the limits itself, is replaced by the frame's step along the braking trajectory from the
last state, whose remainder brakes within the limits again, so the invariant holds from the first state (at
rest, within the limits) on and no command leaves [lower, upper], within the velocity, acceleration and jerk
limits still. Those frames are counted in ``braked``; a last clip to the limits (``position_clipped``) is there
for rounding only.

Two of a frame's three ruckig calls are skipped where their outcome is proven without them, and the arithmetic
between the calls runs compiled (limiter_kernels.py: the same expressions, the same doubles) (``fast=True``, the
default; the commands are the same bit for bit, tests/test_limiter_fast.py on the committed trajectories):

- the plan to the target state within the frame, when no jerk within the limits could reach it in ``dt``: the
  acceleration, velocity and position a jerk ``u(s)``, ``|u| <= j``, adds over ``[0, dt]`` beyond the current
  state's own motion are its integrals weighted by 1, ``dt - s`` and ``(dt - s)^2 / 2``, so at most ``j dt``,
  ``j dt^2 / 2`` and ``j dt^3 / 6``; a joint whose gap is over twice one of them cannot arrive within the frame,
  so neither can the synchronised cell, and the velocity loop runs as it would after ruckig's longer plan (a
  target at rest always gets the plan: its time-optimal move is used). A live stream is there nearly always: a
  tracking velocity loop trails a moving target by far more than the ~6 urad a 144 Hz frame's jerk can close.
- the stop from the frame's new state (the position-limit invariant), when it provably stays within the limits:
  ruckig's stop is time-optimal, so no longer than one built by hand (bring the acceleration to zero at the jerk
  limit, then brake at the acceleration limit: ``|a| / j + |v'| / a_max + a_max / j``, ``v'`` the velocity once
  the acceleration is zero), and on it ``|v(t)| <= |v| + a_max t``; a joint that far from both of its limits
  stops within them. Otherwise the stop is planned and checked as before.

A live stream's usual frame is the velocity loop's with both tries out of reach and the stop proven (every frame
of the teleop replays on both cells, but a YuMi joint's near its limits). That frame runs fused (``_loop_frame``,
``_finish``): the target's checks and clip, the fits' state, both proofs, the longer fit and the loop's target in
one compiled call (``limiter_kernels.loop_target``), then the one ruckig call, then the stop's proof, the lag and
the history's move in another (``settled_lag``); the history is one array whose rows the fits' products read. The
fits' products stay numpy's (a (2, 1, k) by (k, n) product: BLAS's gemv per row, as ``W[1] @ X`` does; a loop of
numba's own sums in another order and gives other last bits). On the UR5 trio's 18 joints the readable frame
cost ~55-60 us (~90 in the replay, whose planner steps leave the caches cold), the fused one ~22 (the six gemv
about a third of it, ruckig's calculation ~4 us). Any other frame goes the readable way, from its start.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from ruckig import ControlInterface, InputParameter, Result, Ruckig, RuckigError, Synchronization, Trajectory

from . import limiter_kernels as kern
from .limiter_kernels import TARGET_SLACK, UNREACHABLE_MARGIN

# The target-derivative fit's length (frames, 49 ms at 144 Hz), the velocity loop's time to close a gap, and the
# share of a limit below which a fitted derivative is rounding (a target at rest): measured against each other
# on the teleoperation runs (docs/results.md, "The acceleration- and jerk-limiter"; analysis/limiter_candidates.py).
WINDOW = 7
CATCH_UP_S = 0.5
REST_TOL = 1e-9
# A target derivative beyond the limits: clipped to them ("clip"), or the target aimed at at rest ("rest", before)
OverLimit = Literal["clip", "rest"]


def _clip(x: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """np.clip's values without its wrapper (which costs ~10x the two ufuncs on a cell's joints)."""
    return np.minimum(np.maximum(x, lo), hi)


@dataclass(frozen=True)
class LimiterStep:
    q: np.ndarray  # the command
    limited: bool  # the target was not reached within the frame
    lag: float  # rad, largest |command - target| over the joints
    duration_s: float  # ruckig's time to reach the target (the frame's duration when reachable)


class LimiterError(RuntimeError):
    """ruckig could not plan (its result code is in the message); the limiter's state is left as it was."""


class JointLimiter:
    """``limiter.reset(q)`` once (the arms' configuration, at rest), then ``limiter(q_target, dt_s)`` per frame."""

    def __init__(
        self,
        v_max: np.ndarray,
        a_max: np.ndarray,
        j_max: np.ndarray,
        window: int = WINDOW,
        catch_up_s: float = CATCH_UP_S,
        lower: np.ndarray | None = None,
        upper: np.ndarray | None = None,
        over_limit: OverLimit = "clip",
        rest_tol: float = REST_TOL,
        fast: bool = True,
    ):
        if not (np.isfinite(catch_up_s) and catch_up_s > 0):
            raise ValueError(f"catch_up_s must be a positive number of seconds, got {catch_up_s!r}")
        self.catch_up_s = catch_up_s
        if over_limit not in ("clip", "rest"):
            raise ValueError(f"over_limit is clip or rest, got {over_limit!r}")
        self.over_limit = over_limit
        self.rest_tol = rest_tol
        limits = [np.asarray(x, dtype=float) for x in (v_max, a_max, j_max)]
        n = limits[0].shape[0]
        for name, x in zip(("velocity", "acceleration", "jerk"), limits):
            if x.shape != (n,) or not np.all(np.isfinite(x)) or np.any(x <= 0):
                raise ValueError(f"{name} limits must be {n} positive, finite numbers")
        self.v_max, self.a_max, self.j_max = limits
        self.n = n
        lo = np.full(n, -np.inf) if lower is None else np.asarray(lower, dtype=float)
        hi = np.full(n, np.inf) if upper is None else np.asarray(upper, dtype=float)
        if lo.shape != (n,) or hi.shape != (n,) or np.any(np.isnan(lo)) or np.any(np.isnan(hi)) or np.any(lo > hi):
            raise ValueError(f"position limits must be {n} lower <= upper bounds")
        self.lower, self.upper = lo, hi
        self._bounded = bool(np.any(np.isfinite(lo)) or np.any(np.isfinite(hi)))
        self._finite = bool(np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)))
        # the per-frame arithmetic's constants, computed as the expressions below would
        self._v_in, self._a_in = TARGET_SLACK * self.v_max, TARGET_SLACK * self.a_max
        self._two_j = 2.0 * self.j_max
        self._a_2j = self.a_max / (2.0 * self.j_max)
        self._a_2j_sq = self._a_2j**2
        self._rest_v, self._rest_a = self.rest_tol * self.v_max, self.rest_tol * self.a_max
        self._otg = Ruckig(n)
        self._inp = InputParameter(n)
        self._inp.max_velocity = self.v_max.tolist()
        self._inp.max_acceleration = self.a_max.tolist()
        self._inp.max_jerk = self.j_max.tolist()
        self._inp.synchronization = Synchronization.Phase
        self._traj = Trajectory(n)
        self._brake = InputParameter(n)  # to rest, each joint on its own: the shortest stop, the least overshoot
        self._brake.max_velocity, self._brake.max_acceleration = self._inp.max_velocity, self._inp.max_acceleration
        self._brake.max_jerk = self._inp.max_jerk
        self._brake.control_interface = ControlInterface.Velocity
        self._brake.synchronization = Synchronization.No
        self._brake.target_velocity = [0.0] * n
        self._brake.target_acceleration = [0.0] * n
        self._brake_traj = Trajectory(n)
        self.q: np.ndarray | None = None
        self.v = np.zeros(n)
        self.a = np.zeros(n)
        if window < 3:
            raise ValueError("the derivative window needs at least 3 targets")
        self.window = window
        # rows of the least-squares fit q(t) = c0 + c1 t + c2 t^2 / 2 over k samples at t = -(k-1)..0 frames
        self._fit = {}
        for k in range(3, window + 1):
            t = np.arange(-(k - 1), 1, dtype=float)
            V = np.stack([np.ones(k), t, 0.5 * t * t], axis=1)
            self._fit[k] = np.linalg.pinv(V)
        # the cubic through the last four targets, q(t) = c0 + c1 t + c2 t^2 / 2 + c3 t^3 / 6 (module docstring)
        t4 = np.arange(-3, 1, dtype=float)
        self._cubic = np.linalg.inv(np.stack([np.ones(4), t4, 0.5 * t4 * t4, t4**3 / 6.0], axis=1))
        # the last targets, oldest first, in the rows before the last (``_held`` of them), and the frame's own target
        # in the last: the fits' products read contiguous rows of it (the values np.asarray of the list gave)
        self._hist = np.zeros((max(window, 4), n))
        self._held = 0
        # the fused frame (``_loop_frame``): the fits' velocity and acceleration rows, batched, for one product each
        self._fused = fast and over_limit == "clip" and self._finite and window > 3
        self._rows3, self._rows_cubic, self._rows_w = (
            np.ascontiguousarray(m[1:3])[:, None, :] for m in (self._fit[3], self._cubic, self._fit[window])
        )
        # the limits as the fused frame's kernels take them, one row each (limiter_kernels.REST_V ...)
        self._lim = np.stack(
            [
                self._rest_v,
                self._rest_a,
                self._v_in,
                self._a_in,
                self.v_max,
                self._two_j,
                self.j_max,
                self.lower,
                self.upper,
                self.a_max,
                self._a_2j,
                self._a_2j_sq,
            ]
        )
        self.steps = 0
        self.limited_steps = 0
        self.braked = 0  # frames stepped along the braking trajectory to stay within the position limits
        self.position_clipped = 0  # frames a joint was clipped to its position limit (rounding)
        self.max_lag = 0.0
        self.fast = fast
        self.plans_skipped = 0  # frames whose plan to the target state was proven out of reach (fast)
        self.brakes_skipped = 0  # frames whose stop was proven within the position limits (fast)
        self.cubic_passed = 0  # frames passed through on the cubic's state
        self.fused_frames = 0  # velocity-loop frames computed in one compiled call (``_loop_frame``; fast)

    def reset(self, q: np.ndarray) -> None:
        """Start at rest at ``q``; counters are kept."""
        q = np.asarray(q, dtype=float)
        if q.shape != (self.n,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q must be {self.n} finite numbers")
        self.q, self.v, self.a = q.copy(), np.zeros(self.n), np.zeros(self.n)
        self._hist[-2] = q
        self._held = 1

    def _plan(self, inp: InputParameter, raise_errors: bool = False) -> Result | None:
        try:
            result = self._otg.calculate(inp, self._traj)
        except RuckigError as e:
            if raise_errors:
                raise LimiterError(f"ruckig could not plan the step: {e}") from None
            return None
        if result not in (Result.Working, Result.Finished):
            if raise_errors:
                raise LimiterError(f"ruckig could not plan the step ({result.name})")
            return None
        return result

    def _try_reach(
        self, inp: InputParameter, q_target: np.ndarray, v_t: np.ndarray, a_t: np.ndarray, dt: float, moving: bool
    ) -> tuple[bool, bool]:
        """Plan to ``inp``'s target state, (planned, reached within the frame); unplanned where provably out of
        the frame's reach (the fast path)."""
        if self.fast and moving and self._out_of_reach(q_target, v_t, a_t, dt):
            self.plans_skipped += 1
            return False, False  # what ruckig's plan would say, longer than the frame: not planned
        planned = self._plan(inp) is not None and self._within(self._traj)
        return planned, planned and self._traj.duration <= dt * (1.0 + 1e-9)

    def _stopping_speed(self, distance: np.ndarray) -> np.ndarray:
        """The highest speed from which a joint, at zero acceleration, still stops within ``distance``: braking
        first ramps the acceleration up at the jerk limit (a / j seconds), then holds it, so
        d = v^2 / (2 a) + v a / (2 j); solved for v. It only steers the velocity loop away from the limits (fewer
        braking frames); the braking invariant is what keeps them."""
        a = self.a_max
        d = np.maximum(distance, 0.0)
        if self._finite:  # no infinite distance: nothing to guard against
            return TARGET_SLACK * (a * (np.sqrt(self._a_2j_sq + 2.0 * d / a) - self._a_2j))
        with np.errstate(invalid="ignore"):
            v = a * (np.sqrt(self._a_2j_sq + 2.0 * d / a) - self._a_2j)
        return np.where(np.isfinite(d), TARGET_SLACK * v, np.inf)

    def _within(self, traj: Trajectory) -> bool:
        ext = traj.position_extrema
        # 1e-9 rad: a state on a limit at rest must count as within, whatever ruckig's rounding
        return all(e.min >= lo - 1e-9 and e.max <= hi + 1e-9 for e, lo, hi in zip(ext, self.lower, self.upper))

    def _plan_brake(self, q: np.ndarray, v: np.ndarray, a: np.ndarray) -> bool:
        """Plan the stop from (q, v, a) into ``_brake_traj``; True if it stays within the position limits."""
        b = self._brake
        b.current_position, b.current_velocity, b.current_acceleration = q.tolist(), v.tolist(), a.tolist()
        try:
            result = self._otg.calculate(b, self._brake_traj)
        except RuckigError:
            return False
        return result in (Result.Working, Result.Finished) and self._within(self._brake_traj)

    def _out_of_reach(self, q_target: np.ndarray, v_t: np.ndarray, a_t: np.ndarray, dt: float) -> bool:
        """True if some joint cannot reach its target state within ``dt`` under its jerk limit (module docstring)."""
        if self.q is None:
            return False
        if self.fast:
            return bool(kern.out_of_reach(q_target, self.q, self.v, self.a, v_t, a_t, self.j_max, dt))
        jdt = UNREACHABLE_MARGIN * self.j_max * dt
        gap_a = a_t - self.a
        gap_v = v_t - self.v - self.a * dt
        gap_p = q_target - self.q - (self.v + 0.5 * self.a * dt) * dt
        return bool(
            (np.abs(gap_a) > jdt).any()
            or (np.abs(gap_v) > jdt * (dt / 2.0)).any()
            or (np.abs(gap_p) > jdt * (dt * dt / 6.0)).any()
        )

    def _stops_within(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> bool:
        """True if the stop from (p, v, a) provably stays within the position limits (module docstring)."""
        a_max, j_max = self.a_max, self.j_max
        if self.fast:
            return bool(kern.stops_within(p, v, a, self.v_max, a_max, j_max, self._two_j, self.lower, self.upper))
        abs_v, abs_a = np.abs(v), np.abs(a)
        if (abs_v > self.v_max).any() or (abs_a > a_max).any():
            return False  # ruckig brakes into its limits first: not the stop bounded here
        v_zero_a = np.abs(v + a * abs_a / self._two_j)
        if (v_zero_a > self.v_max).any():
            return False
        t = abs_a / j_max + v_zero_a / a_max + a_max / j_max
        reach = abs_v * t + 0.5 * a_max * t * t
        return bool((p - reach > self.lower).all() and (p + reach < self.upper).all())

    def _stop_ok(self, p: np.ndarray, v: np.ndarray, a: np.ndarray) -> bool:
        if self.fast and self._stops_within(p, v, a):
            self.brakes_skipped += 1
            return True
        return self._plan_brake(p, v, a)

    def hold(self, q: np.ndarray, joints: np.ndarray | None = None, v: np.ndarray | None = None) -> None:
        """Go on from ``q`` at rest (something after the limiter, the velocity guard, cut the command). ``joints``
        (bool, n): only those go on from ``q``, the others keep their state and history (a step steered in
        a few joints: restarting every joint from rest after each one made every arm crawl); before a first step,
        or without ``joints``, every joint does. ``v`` (n): they go on at that velocity (clipped into the
        velocity limits), not at rest (command_path.py: a step steered off a pair that lies in the way)."""
        if v is not None and (np.shape(v) != (self.n,) or not np.all(np.isfinite(v))):
            raise ValueError(f"v must be {self.n} finite numbers")
        if joints is None or self.q is None:
            self.reset(q)
            if v is None:
                return
            joints = np.ones(self.n, dtype=bool)
        self.q, self.v, self.a = np.array(self.q, dtype=float), self.v.copy(), self.a.copy()
        self.q[joints], self.a[joints] = np.asarray(q, dtype=float)[joints], 0.0
        lim = self.v_max[joints]
        self.v[joints] = 0.0 if v is None else np.clip(np.asarray(v, dtype=float)[joints], -lim, lim)

    def target_derivatives(
        self, q_target: np.ndarray, dt: float, window: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Velocity and acceleration at the newest target of the least-squares parabola through the last
        ``window`` targets (it included; default the limiter's): a frame-to-frame jitter of the targets (a
        tracker's noise) would otherwise enter the acceleration amplified by 1/dt^2."""
        window = self.window if window is None else window
        k = min(window - 1, self._held) + 1
        if k < 3:
            return np.zeros(self.n), np.zeros(self.n)
        W = self._fit[k]
        self._hist[-1] = q_target
        X = self._hist[-k:]
        return W[1] @ X / dt, W[2] @ X / (dt * dt)

    def _cubic_derivatives(self, q_target: np.ndarray, dt: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Velocity and acceleration at the newest target of the cubic through the last four; None before four."""
        if self._held < 3:
            return None
        self._hist[-1] = q_target
        X = self._hist[-4:]
        return self._cubic[1] @ X / dt, self._cubic[2] @ X / (dt * dt)

    def _target_state(self, v_t: np.ndarray, a_t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A fitted target velocity and acceleration as a state ruckig can be asked to reach."""
        if self.fast and self.over_limit == "clip":  # the lines below, compiled (limiter_kernels.py)
            v, a = np.empty(self.n), np.empty(self.n)
            kern.target_state(
                v_t,
                a_t,
                self._rest_v,
                self._rest_a,
                self._v_in,
                self._a_in,
                self.v_max,
                self._two_j,
                self.rest_tol > 0,
                v,
                a,
            )
            return v, a
        if self.rest_tol > 0:
            # the fit of a target at rest leaves rounding (1e-14 rad/s); taken as motion, it would send a target
            # at rest to the velocity loop, which circles it (measured: 0.1 rad of a 0.6 rad jump left after 1 s)
            v_t = np.where(np.abs(v_t) < self.rest_tol * self.v_max, 0.0, v_t)
            a_t = np.where(np.abs(a_t) < self.rest_tol * self.a_max, 0.0, a_t)
        v_in, a_in = self._v_in, self._a_in
        if self.over_limit == "clip":
            # beyond the limits (a jump, a corner, a tracker's jitter): the nearest motion within them
            v_t = _clip(v_t, -v_in, v_in)
            a_t = _clip(a_t, -a_in, a_in)
        elif (np.abs(v_t) > v_in).any() or (np.abs(a_t) > a_in).any():
            # (the limiter before: their motion is no motion to join, so aim at the target at rest)
            v_t, a_t = np.zeros(self.n), np.zeros(self.n)
        # a target state must be one the limits can hold: accelerating outwards near the velocity limit, the
        # velocity would pass it before the acceleration could be brought to zero at max jerk
        room = np.maximum(self.v_max - np.abs(v_t), 0.0)
        outward = np.sqrt(self._two_j * room) * TARGET_SLACK
        return v_t, np.where(v_t * a_t > 0, _clip(a_t, -outward, outward), a_t)

    def __call__(self, q_target: np.ndarray, dt: float) -> LimiterStep:
        if self.q is None:
            raise RuntimeError("call reset() with the arms' configuration before the first command")
        q_target = np.asarray(q_target, dtype=float)
        if self.fast and q_target.shape == (self.n,):  # the lines below, compiled
            clipped = np.empty(self.n)
            if not kern.target_in_limits(q_target, self._lim, clipped):
                raise ValueError(f"the target must be {self.n} finite numbers")
            q_target = clipped
        else:
            if q_target.shape != (self.n,) or not np.isfinite(q_target).all():
                raise ValueError(f"the target must be {self.n} finite numbers")
            q_target = _clip(q_target, self.lower, self.upper)
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if self._fused and self._held == self.window - 1 and self._loop_frame(q_target, dt):
            return self._finish(q_target, dt, False)
        # a target moves or rests by the parabola through the last three targets; a moving one is passed through
        # on the cubic's state first (exact for a target moving with constant jerk), then on the parabola's (exact
        # for constant acceleration), so a stream within the limits passes through untouched
        v_t, a_t = self._target_state(*self.target_derivatives(q_target, dt, 3))
        moving = bool(v_t.any() or a_t.any())
        inp = self._inp
        inp.current_position = self.q.tolist()
        inp.current_velocity = self.v.tolist()
        inp.current_acceleration = self.a.tolist()
        inp.target_position = q_target.tolist()
        inp.minimum_duration = dt
        cubic = self._cubic_derivatives(q_target, dt) if moving else None
        for v_try, a_try in ([self._target_state(*cubic)] if cubic is not None else []) + [(v_t, a_t)]:
            inp.target_velocity, inp.target_acceleration = v_try.tolist(), a_try.tolist()
            planned, reached = self._try_reach(inp, q_target, v_try, a_try, dt, bool(v_try.any() or a_try.any()))
            if reached:
                self.cubic_passed += int(v_try is not v_t)
                break
        if planned and not reached and not moving:
            pass  # a target at rest: ruckig's own time-optimal, synchronised move to it, sampled at the frame
        elif not reached:
            if self.window > 3:
                # catching up: the fit over the longer window, whose derivatives carry less of the jitter (a
                # loop on the three-point fit chased the tracker's noise: 12.0 against 5.9 mm mean lag, UR5 teleop)
                v_t, a_t = self._target_state(*self.target_derivatives(q_target, dt))
            # Out of reach within the frame: close the gap with a velocity loop instead, the target's velocity
            # plus the gap over ``catch_up_s`` (with its acceleration), under the same limits. Planning to the
            # exact target state from behind makes ruckig back off for a run-up, and with every joint
            # synchronised to the slowest one the whole cell falls behind a moving target (measured: 66 mrad).
            inp.control_interface = ControlInterface.Velocity
            if self.fast and self._finite:  # the lines below, compiled (limiter_kernels.py)
                v_loop, a_loop = np.empty(self.n), np.empty(self.n)
                kern.velocity_loop(
                    v_t,
                    a_t,
                    q_target,
                    self.q,
                    self.catch_up_s,
                    self._v_in,
                    self.lower,
                    self.upper,
                    self.a_max,
                    self._a_2j,
                    self._a_2j_sq,
                    self.v_max,
                    self._two_j,
                    v_loop,
                    a_loop,
                )
            else:
                v_loop = v_t + (q_target - self.q) / self.catch_up_s
                v_loop = _clip(v_loop, -self._v_in, self._v_in)
                v_loop = _clip(
                    v_loop, -self._stopping_speed(self.q - self.lower), self._stopping_speed(self.upper - self.q)
                )
                room = np.maximum(self.v_max - np.abs(v_loop), 0.0)
                outward = np.sqrt(self._two_j * room) * TARGET_SLACK
                a_loop = np.where(v_loop * a_t > 0, _clip(a_t, -outward, outward), a_t)
            inp.target_velocity = v_loop.tolist()
            inp.target_acceleration = a_loop.tolist()
            inp.minimum_duration = None
            self._plan(inp, raise_errors=True)
            inp.control_interface = ControlInterface.Position
        return self._finish(q_target, dt, reached)

    def _loop_frame(self, q_target: np.ndarray, dt: float) -> bool:
        """The frame up to its command's trajectory, where it is the velocity loop's with both tries proven out of
        reach (a live stream's usual frame): the arithmetic of ``__call__``'s lines above in one compiled call
        (limiter_kernels.loop_target), then the same ruckig call. False, nothing changed, for any other frame."""
        h = self._hist
        h[-1] = q_target
        loop = np.empty((2, self.n))
        assert self.q is not None
        if not kern.loop_target(
            self._rows3 @ h[-3:],
            self._rows_cubic @ h[-4:],
            self._rows_w @ h[-self.window :],
            dt,
            q_target,
            self.q,
            self.v,
            self.a,
            self._lim,
            self.rest_tol > 0,
            self.catch_up_s,
            loop,
        ):
            return False
        self.plans_skipped += 2
        self.fused_frames += 1
        inp = self._inp
        inp.current_position = self.q.tolist()
        inp.current_velocity = self.v.tolist()
        inp.current_acceleration = self.a.tolist()
        inp.target_position = q_target.tolist()
        inp.control_interface = ControlInterface.Velocity
        inp.target_velocity = loop[0].tolist()
        inp.target_acceleration = loop[1].tolist()
        inp.minimum_duration = None
        self._plan(inp, raise_errors=True)
        inp.control_interface = ControlInterface.Position
        return True

    def _finish(self, q_target: np.ndarray, dt: float, reached: bool) -> LimiterStep:
        """The frame's command: its trajectory a frame on (the target itself where reached), kept within the
        position limits, and the limiter's state and history moved on to it."""
        pva = np.array(self._traj.at_time(dt))  # (p, v, a): rows of one array, the values of three
        if reached:
            pva[0] = q_target  # exactly the target, not the target to rounding
        lag = -1.0
        if self._fused:  # the checks below where nothing is to be braked or clipped, compiled
            lag = kern.settled_lag(pva, q_target, self._lim, self._hist)
        if lag >= 0.0:
            self.brakes_skipped += 1
            p, self.q, self.v, self.a = pva[0], pva[0], pva[1], pva[2]
            self._held = min(self._held + 1, self.window - 1)
        else:
            p, v, a, reached = self._bounded_state(pva[0], pva[1], pva[2], reached, dt)
            self.q, self.v, self.a = p, v, a
            lag = float(np.max(np.abs(p - q_target)))
            h = self._hist
            h[-1] = q_target
            h[:-1] = h[1:]
            self._held = min(self._held + 1, self.window - 1)
        self.steps += 1
        self.limited_steps += int(not reached)
        self.max_lag = max(self.max_lag, lag)
        return LimiterStep(p.copy(), not reached, lag, float(self._traj.duration))

    def _bounded_state(
        self, p: np.ndarray, v: np.ndarray, a: np.ndarray, reached: bool, dt: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
        """(p, v, a), or the last state's braking step where it could not stop before a position limit, clipped
        to the limits; and whether the target is still reached."""
        assert self.q is not None  # (reset before the first frame: __call__ checks)
        if self._bounded and (((p < self.lower) | (p > self.upper)).any() or not self._stop_ok(p, v, a)):
            # the candidate could not stop before a limit: step along the last state's own stop instead
            if self._plan_brake(self.q, self.v, self.a):
                p, v, a = (np.asarray(x) for x in self._brake_traj.at_time(dt))
                reached = False
            self.braked += 1
        out = (p < self.lower) | (p > self.upper)
        if out.any():
            p, v, a = _clip(p, self.lower, self.upper), np.where(out, 0.0, v), np.where(out, 0.0, a)
            self.position_clipped += 1
        return p, v, a, reached
