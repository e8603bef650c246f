"""A heading planner for differential-drive bases, ahead of the per-frame IK.

A differential-drive base cannot move sideways, so no per-frame IK can answer a payload that starts moving
across the bases' headings (square2m's second side): the base must first turn, and turning takes time (a
quarter turn at 2 rad/s and 3 rad/s^2: ~1.5 s). This planner drives every such base itself, one frame at a
time, and the IK then solves the arms with the bases held where it put them (planner.py): the arms' reach takes
up the motion the bases cannot make yet (while they turn, while they catch up).

Each base follows its handle: its reference is the handle target's position minus the offset, in the plane,
from the base's start to its handle at the payload's home (``offsets``), so the arm sees its rest geometry
again once the base has caught up; the payload's translation and its handles' swing about its centre are
followed, the handle's orientation is the arm's. A base under two arms (a YuMi) follows the mean of its two
handles the same way. Per frame and base:

- the wanted planar velocity ``u``: the reference's velocity (the slope of a line through its last ``window``
  positions) plus the gap over ``catch_up_s``, no faster than the speed that can still stop within the gap;
- the heading: towards ``u`` (or away from it: a differential drive drives backwards as well, so the nearer of
  the two, never more than a quarter turn), once ``u`` is faster than ``min_speed``; below it the heading is
  held (a base at rest does not spin towards a millimetre of gap, the arm takes that). The turn rate is the one
  that can still stop at the heading (time-optimal at the rate, acceleration and jerk bounds);
- the forward speed: ``u`` along the heading, so a base that faces across its motion waits and one that has
  turned drives;
- the rates reach their wanted values under the base's acceleration and jerk bounds, with the turn rate and
  the forward speed bounding each other (|v omega|, the centripetal acceleration, at most ``CENTRIPETAL`` of the
  linear acceleration bound), so that x and y, as joints, stay within their own bounds too;
- the base moves along the arc of that forward speed and turn rate: its chord along the heading halfway
  through the turn, so the motion has no sideways part (exactly: kinematics/mobile_base.py's ``on_arcs`` leaves
  it as it is).

Pure: numpy and a compiled per-frame kernel, no I/O; ``HeadingPlanner.step`` is all the planner calls.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass

import numba as nb
import numpy as np
import pinocchio as pin

from kinematics.cell_model import CellModel

# Shares of the bounds the planner plans with; the rest is the margin its discrete steps may use (the
# sampled motion's backward differences, as the limiter and the report see them).
RATE_SHARE = 0.95  # of the velocity bounds
ACCEL_SHARE = 0.9  # of the acceleration bounds
JERK_SHARE = 0.8  # of the jerk bounds (a rate arriving at its bound may take up to ~10 % more for a frame)
# |v omega| (the centripetal part of a base's acceleration) at most this share of the linear acceleration bound,
# the forward acceleration the rest: together within it on x and y
CENTRIPETAL = 0.4
MIN_SPEED = 0.02  # m/s: a wanted velocity below this turns no base
CATCH_UP_S = 0.5  # s: a gap is closed at gap / this (feedback), the reference's own velocity on top
WINDOW = 7  # frames of the reference the velocity estimate is fitted over (49 ms at 144 Hz)
TIE_RAD = 0.2  # rad: two headings whose turns differ by less are a tie, broken towards the start heading
HEADING_TAU_S = 0.05  # s: the turn rate for a heading error below the time-optimal profile's linear region


@dataclass(frozen=True)
class BaseBounds:
    """Per base (k,): forward speed [m/s], turn rate [rad/s], their accelerations and jerks (the x and y bound
    of the cell file for the forward ones)."""

    speed: np.ndarray
    yaw_rate: np.ndarray
    accel: np.ndarray
    yaw_accel: np.ndarray
    jerk: np.ndarray
    yaw_jerk: np.ndarray


@nb.njit(cache=True)
def _stopping_rate(d, a, j):
    """The highest rate from which, at zero acceleration, a stop within ``d`` is possible under the acceleration
    ``a`` and the jerk ``j`` (the acceleration first ramps up at the jerk: d = v^2 / (2 a) + v a / (2 j))."""
    r = a / (2.0 * j)
    return a * (np.sqrt(r * r + 2.0 * d / a) - r)


@nb.njit(cache=True)
def _approach(x, x_d, rate, rate_max, jerk, dt):
    """The next ``rate`` (the derivative of ``x``) towards ``x_d`` under the rate bound ``rate_max`` and the
    jerk ``jerk``: the rate from which, falling by ``jerk * dt`` a frame, ``x`` arrives at ``x_d`` as the rate
    reaches zero (r^2 / (2 j) + r dt / 2 = gap), and not more than the gap over one frame."""
    gap = x_d - x
    g = abs(gap)
    stop = jerk * (np.sqrt(0.25 * dt * dt + 2.0 * g / jerk) - 0.5 * dt)
    want = np.sign(gap) * min(rate_max, stop, g / dt)
    step = jerk * dt
    return min(max(want, rate - step), rate + step)


@nb.njit(cache=True)
def _step(
    pose,
    v,
    omega,
    acc,
    alpha,
    ref,
    vel_ref,
    dt,
    speed,
    yaw_rate,
    a_max,
    al_max,
    j_max,
    jl_max,
    catch_up,
    min_speed,
    tau_heading,
    centripetal,
    tie,
    psi_home,
    out_pose,
):
    k = pose.shape[0]
    for i in range(k):
        x, y, psi = pose[i, 0], pose[i, 1], pose[i, 2]
        ex, ey = ref[i, 0] - x, ref[i, 1] - y
        gap = np.hypot(ex, ey)
        # feedback: the gap over catch_up, no faster than what stops within it
        fb = 0.0
        if gap > 0.0:
            fb = min(gap / catch_up, _stopping_rate(gap, (1.0 - centripetal) * a_max[i], j_max[i])) / gap
        ux, uy = vel_ref[i, 0] + fb * ex, vel_ref[i, 1] + fb * ey
        u = np.hypot(ux, uy)
        # heading: towards u or away from it, the nearer; held below min_speed
        dpsi = 0.0
        if u > min_speed:
            dpsi = np.arctan2(uy, ux) - psi
            dpsi = (dpsi + 0.5 * np.pi) % np.pi - 0.5 * np.pi
            other = dpsi - np.pi if dpsi > 0.0 else dpsi + np.pi
            # near a quarter turn either way: the way back towards the start heading (the arm's pan, which
            # turns the other way, stays near its rest)
            if abs(other) - abs(dpsi) < tie and abs(psi + other - psi_home[i]) < abs(psi + dpsi - psi_home[i]):
                dpsi = other
        # turn rate wanted: time-optimal at the acceleration bound, linear near the heading
        w_cap = yaw_rate[i]
        if abs(v[i]) > 1e-9:
            w_cap = min(w_cap, centripetal * a_max[i] / abs(v[i]))
        w_d = np.sign(dpsi) * min(w_cap, _stopping_rate(abs(dpsi), al_max[i], jl_max[i]), abs(dpsi) / tau_heading)
        # forward speed wanted: u along the heading, bounded by the turn rate's centripetal share
        c, s = np.cos(psi), np.sin(psi)
        v_cap = speed[i]
        if abs(omega[i]) > 1e-9:
            v_cap = min(v_cap, centripetal * a_max[i] / abs(omega[i]))
        v_d = min(max(ux * c + uy * s, -v_cap), v_cap)
        a_f = (1.0 - centripetal) * a_max[i]
        # the rates towards their wanted values under acceleration and jerk
        acc[i] = _approach(v[i], v_d, acc[i], a_f, j_max[i], dt)
        alpha[i] = _approach(omega[i], w_d, alpha[i], al_max[i], jl_max[i], dt)
        v[i] = min(max(v[i] + acc[i] * dt, -speed[i]), speed[i])
        omega[i] = min(max(omega[i] + alpha[i] * dt, -yaw_rate[i]), yaw_rate[i])
        turn = omega[i] * dt
        mid = psi + 0.5 * turn
        out_pose[i, 0] = x + v[i] * dt * np.cos(mid)
        out_pose[i, 1] = y + v[i] * dt * np.sin(mid)
        out_pose[i, 2] = psi + turn


class HeadingPlanner:
    """``reset(poses)`` with the bases' poses (k, 3: x, y, yaw), at rest; then ``step(handles_xy, dt)`` per frame
    with the handle targets' planar positions (k, 2): the bases' next poses (k, 3). ``arms``: which arm of the
    cell each base carries, its first (``step_targets`` takes the cell's handle targets, every arm's);
    ``carried``: all the arms it carries, whose handles' mean it follows (default: ``arms``)."""

    @classmethod
    def for_cell(cls, cell: CellModel, **kw) -> HeadingPlanner:
        """The planner of every differential-drive base of ``cell``, its offsets from the cell's rest geometry
        (the base's start to its handle at the payload's home; to the mean of its handles where it carries more
        than one arm, a YuMi's two) and its bounds from the cell file."""
        bases = [b for b in cell.bases if b.config.kind == "diff_drive"]
        if not bases:
            raise ValueError(f"cell {cell.config.name!r} has no differential-drive base")
        home = cell.handle_targets(cell.home)
        offsets = np.array(
            [np.mean([home[i].translation[:2] for i in b.arms], axis=0) - cell.rest_q[b.q_idx[:2]] for b in bases]
        )
        mb = [b.config for b in bases]
        jerk = [cell.arms[b.arms[0]].jerk for b in bases]
        bounds = BaseBounds(
            speed=np.array([b.velocity[0] for b in mb]),
            yaw_rate=np.array([b.velocity[1] for b in mb]),
            accel=np.array([b.acceleration[0] for b in mb]),
            yaw_accel=np.array([b.acceleration[1] for b in mb]),
            jerk=np.array([j[0] if j is not None else b.jerk_bounds[0] for j, b in zip(jerk, mb)]),
            yaw_jerk=np.array([j[2] if j is not None else b.jerk_bounds[1] for j, b in zip(jerk, mb)]),
        )
        return cls(offsets, bounds, arms=np.array([b.arms[0] for b in bases]), carried=[b.arms for b in bases], **kw)

    def __init__(
        self,
        offsets: np.ndarray,
        bounds: BaseBounds,
        arms: np.ndarray | None = None,
        carried: list[tuple[int, ...]] | None = None,
        catch_up_s: float = CATCH_UP_S,
        min_speed: float = MIN_SPEED,
        window: int = WINDOW,
    ):
        self.offsets = np.asarray(offsets, dtype=float).reshape(-1, 2)
        k = len(self.offsets)
        self.k = k
        self.arms = np.arange(k) if arms is None else np.asarray(arms, dtype=int)
        if self.arms.shape != (k,):
            raise ValueError(f"arms must name one arm per base ({k})")
        # the arms whose handles a base follows (their mean): its own arm, or a YuMi's two
        self.carried = [(int(i),) for i in self.arms] if carried is None else [tuple(c) for c in carried]
        if len(self.carried) != k or any(not c for c in self.carried):
            raise ValueError(f"carried must name the arms of each of the {k} bases")
        self._one_arm_each = all(len(c) == 1 for c in self.carried)
        b = bounds
        for name in ("speed", "yaw_rate", "accel", "yaw_accel", "jerk", "yaw_jerk"):
            x = np.asarray(getattr(b, name), dtype=float)
            if x.shape != (k,) or not np.all(np.isfinite(x)) or np.any(x <= 0):
                raise ValueError(f"base bound {name} must be {k} positive, finite numbers")
        self.speed, self.yaw_rate = RATE_SHARE * b.speed, RATE_SHARE * b.yaw_rate
        self.accel, self.yaw_accel = ACCEL_SHARE * b.accel, ACCEL_SHARE * b.yaw_accel
        self.jerk, self.yaw_jerk = JERK_SHARE * b.jerk, JERK_SHARE * b.yaw_jerk
        if not (np.isfinite(catch_up_s) and catch_up_s > 0):
            raise ValueError(f"catch_up_s must be a positive number of seconds, got {catch_up_s!r}")
        if window < 2:
            raise ValueError("the velocity estimate needs at least 2 frames")
        self.catch_up_s, self.min_speed, self.window = catch_up_s, min_speed, window
        self.pose = np.zeros((k, 3))
        self.v, self.omega = np.zeros(k), np.zeros(k)
        self.acc, self.alpha = np.zeros(k), np.zeros(k)
        self._refs: list[np.ndarray] = []
        self._dts: list[float] = []
        self._home: np.ndarray | None = None  # the first reset's headings

    @property
    def home_yaw(self) -> np.ndarray:
        return self.pose[:, 2] if self._home is None else self._home

    def reset(self, poses: np.ndarray) -> None:
        poses = np.asarray(poses, dtype=float)
        if poses.shape != (self.k, 3) or not np.all(np.isfinite(poses)):
            raise ValueError(f"the bases' poses must be ({self.k}, 3) finite numbers")
        self.pose = poses.copy()
        if self._home is None:
            self._home = poses[:, 2].copy()
        self.v[:], self.omega[:], self.acc[:], self.alpha[:] = 0.0, 0.0, 0.0, 0.0
        self._refs, self._dts = [], []

    def reference(self, handles_xy: np.ndarray) -> np.ndarray:
        """Where each base would hold its arm in its rest geometry: the handle minus its offset."""
        return np.asarray(handles_xy, dtype=float).reshape(self.k, 2) - self.offsets

    def _velocity(self, ref: np.ndarray, dt: float) -> np.ndarray:
        """The slope of the least-squares line through the last ``window`` references (their own times)."""
        self._refs = self._refs[-(self.window - 1) :] + [ref]
        self._dts = self._dts[-(self.window - 1) :] + [dt]
        n = len(self._refs)
        if n < 2:
            return np.zeros((self.k, 2))
        t = np.cumsum(self._dts[::-1])[::-1]  # time before the newest, per sample
        t = -(t - self._dts[-1])
        t = t - t.mean()
        P = np.asarray(self._refs)
        return np.tensordot(t, P - P.mean(axis=0), axes=(0, 0)) / float(t @ t)

    def copy(self) -> HeadingPlanner:
        """An independent planner in the same state (a planner going on as another scenario)."""
        out = copy.copy(self)
        for name in ("pose", "v", "omega", "acc", "alpha"):
            setattr(out, name, getattr(self, name).copy())
        out._refs, out._dts = list(self._refs), list(self._dts)
        return out

    def step_targets(self, targets: list[pin.SE3], dt: float) -> np.ndarray:
        """``step`` from the cell's handle targets (every arm's; each base's own picked by ``carried``, the mean
        where a base carries more than one arm)."""
        if self._one_arm_each:
            return self.step(np.array([targets[i].translation[:2] for i in self.arms]), dt)
        xy = [np.mean([targets[i].translation[:2] for i in c], axis=0) for c in self.carried]
        return self.step(np.array(xy), dt)

    def step(self, handles_xy: np.ndarray, dt: float) -> np.ndarray:
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        ref = self.reference(handles_xy)
        vel = self._velocity(ref, dt)
        out = np.empty_like(self.pose)
        _step(
            self.pose,
            self.v,
            self.omega,
            self.acc,
            self.alpha,
            ref,
            vel,
            dt,
            self.speed,
            self.yaw_rate,
            self.accel,
            self.yaw_accel,
            self.jerk,
            self.yaw_jerk,
            self.catch_up_s,
            self.min_speed,
            HEADING_TAU_S,
            CENTRIPETAL,
            TIE_RAD,
            self.home_yaw,
            out,
        )
        self.pose = out
        return out.copy()
