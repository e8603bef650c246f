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
  held (a base at rest does not spin towards a millimetre of gap, the arm takes that). Near a quarter turn either
  way, the way back towards the start heading (an arm's pan stays near rest); for a base whose cell file says
  ``turn_tie: towards_handles``, where both ways end as far from the start heading (square2m's corners), the
  way whose arc drives towards its handles while it turns (a YuMi, facing its handles with no pan, backs off
  from them on the other arc: square2m's p99 9.1 -> 0.18 mm in B). The turn rate is the one that can still stop
  at the heading (time-optimal at the rate, acceleration and jerk bounds);
- the forward speed: ``u`` along the heading, so a base that faces across its motion waits and one that has
  turned drives; with follow_turn's ``band_m`` (a YuMi's), no faster along its offset than keeps its gap to the
  reference there within the band (its arc through a quarter turn drove it into its handles);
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
import math
from dataclasses import dataclass

import numba as nb
import numpy as np
import pinocchio as pin

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)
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
# rad: the farthest a base's heading is turned from its start heading; past it the base turns the other way round
# (a half turn) and drives backwards. A reference that circles (bench's circle: 0.2 m radius, 0.1 m/s) turned the
# bases with it, 2.1 turns over its 31 s, while each UR5's pan turned the other way until its +-2 pi limit, where
# the arms lost the payload (145 mm mean, 690 mm at worst). Beyond a quarter turn and its overshoot (square2m's
# corners: 1.92 rad), so the quarter-turn rule's paths never meet it; within what a UR5's pan takes from its rest.
# The default: a cell file's ``wind_deg`` sets it per base (a YuMi, with no pan, takes less: yumi_pair_diffdrive).
WIND_RAD = 0.75 * np.pi
HEADING_TAU_S = 0.05  # s: the turn rate for a heading error below the time-optimal profile's linear region
# s: how long past the newest reference ``advance`` carries it on along its fitted velocity; then it holds, at
# rest (its velocity no longer fed forward). The catch-up commands between live targets bridge a frame or a busy
# machine's gap; a stream that stops mid-motion (the planner starved of targets, the operator's stream gone) left
# the bases driving on at its last speed for as long as nothing came (a test's 5 s: 1.50 m past the reference;
# live, once: a base 1.38 m past the payload's end, tests/test_diffdrive_e2e.py; now 0.03 m, the held reference).
# Two of the guard's credited frames (guard_max_dt_s): a gap longer than that is no frame's, and what a reference
# carried further puts the bases past a payload that stopped with its stream (a busy bridge's last packets in one
# turn: one target for the hold, then none) is more than that test's 5 cm.
CARRY_S = 0.1


# rad: a payload turned less than this from its start leaves the bases' headings unbounded by follow_turn's window
# (square2m's and circle's payload never turns: their bases turn a quarter turn and more, their arms take it)
FOLLOW_ON_RAD = np.deg2rad(10.0)
YAW_ROUNDING_RAD = 1e-9
# follow_turn's band_side: the sign of the heading's cross product with the offset (+: the handles on the left)
SIDES = {"both": 0.0, "left": 1.0, "right": -1.0}


@dataclass(frozen=True)
class Follow:
    """follow_turn (schemas/cell.py, FollowTurn) per base (k,): ``gain``, ``approach`` [m], ``slope`` (the tangent
    of slope_deg; inf: unbounded), ``window`` and ``standing`` (standing_window_deg) [rad] (0: none), ``band``
    [m] (band_m; 0: none) and ``band_side`` (``SIDES``); the swing's radius ``r_h`` [m] (the payload's centre
    to the handles' mean at home), its unit direction ``u`` (k, 2) and the base's first arm's handle rotation at
    home ``rot_home`` (k, 3, 3), from which the payload's yaw is measured."""

    gain: np.ndarray
    approach: np.ndarray
    slope: np.ndarray
    window: np.ndarray
    standing: np.ndarray
    band: np.ndarray
    band_side: np.ndarray
    r_h: np.ndarray
    u: np.ndarray
    rot_home: np.ndarray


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
def _follow_offsets(th, offsets, now, u, approach, gain, r_h, slope, window, standing, h, last, has_last, windows):
    """HeadingPlanner._follow_turn's offsets ``now`` (k, 2, in place) and ``windows`` (k,, in place) for the
    payload's yaw ``th`` from its start and the handles ``h`` (``last``: the frame before's, if ``has_last``).
    Each base's operations in numpy's order, so the offsets are its to the bit."""
    for i in range(th.shape[0]):
        # a payload that keeps its orientation leaves the offsets as they are, to the bit (the targets' rotations
        # differ from home's by their products' rounding)
        s = math.sin(th[i]) if abs(th[i]) > YAW_ROUNDING_RAD else 0.0
        a = approach[i] * s * s
        g = (gain[i] - 1.0) * r_h[i] * s
        want_x = offsets[i, 0] + a * u[i, 0] - g * -u[i, 1]
        want_y = offsets[i, 1] + a * u[i, 1] - g * u[i, 0]
        travel = math.hypot(h[i, 0] - last[i, 0], h[i, 1] - last[i, 1]) if has_last else 0.0
        step_x, step_y = want_x - now[i, 0], want_y - now[i, 1]
        size = math.hypot(step_x, step_y)
        room = math.inf if math.isinf(slope[i]) else slope[i] * travel
        scale = room / max(size, 1e-300) if size > room else 1.0
        now[i, 0] = now[i, 0] + scale * step_x
        now[i, 1] = now[i, 1] + scale * step_y
        windows[i] = window[i] if abs(th[i]) > FOLLOW_ON_RAD else standing[i]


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
def _drive_dot(psi, turn, ux, uy, hx, hy):
    """How much a base at heading ``psi`` that turns by ``turn`` towards the wanted velocity ``u`` drives towards
    ``h`` halfway through the turn: its drive direction there (forwards or backwards, as u along the end heading
    says) dotted with ``h``."""
    end, mid = psi + turn, psi + 0.5 * turn
    sign = 1.0 if np.cos(end) * ux + np.sin(end) * uy >= 0.0 else -1.0
    return sign * (np.cos(mid) * hx + np.sin(mid) * hy)


@nb.njit(cache=True)
def _gather(positions, carried, counts, out):
    """Each base's handle (x, y) into ``out`` (k, 2): the mean over its ``counts[i]`` arms ``carried[i, :]`` of
    ``positions`` (A, 3), summed in np.mean's order; False if one is not finite."""
    for i in range(out.shape[0]):
        n = counts[i]
        for c in range(2):
            t = positions[carried[i, 0], c]
            for m in range(1, n):
                t += positions[carried[i, m], c]
            t = t / n
            if not np.isfinite(t):
                return False
            out[i, c] = t
    return True


@nb.njit(cache=True)
def _frame(
    state,
    bounds,
    offsets,
    home,
    towards,
    winds,
    turned,
    windows,
    bands,
    band_sides,
    ring,
    ring_dt,
    meta,
    handles,
    dt,
    ref_dt,
    push,
    ahead,
    params,
    out,
):
    """One frame of every base: ``state`` (k, 7: x, y, yaw, forward speed, turn rate, their accelerations) and
    the reference ring (``ring`` (W, k, 2), ``ring_dt`` (W,), ``meta`` [count, head]) updated in place, the new
    poses in ``out``. ``bounds`` (k, 6): speed, turn rate, accelerations, jerks (as planned with);
    ``winds`` (k,): how far each heading may turn from its start [rad]; ``turned`` (k,): the payload's yaw from its
    start [rad], and ``windows`` (k,): the farthest each heading may be from its start plus that (0: unbounded);
    ``bands`` (k,): follow_turn's band_m (0: none), ``band_sides`` (k,): its side (``SIDES``);
    ``params``: catch_up, min_speed, heading
    tau, centripetal share, tie, carry. ``push``: ``handles`` are a new reference, ``ref_dt`` seconds after the one
    before (the fit's time between them; the bases drive ``dt``); else the newest one, ``ahead`` seconds on along
    its fitted velocity, is followed: ``carry`` seconds at most, after which it holds there, at rest."""
    catch_up, min_speed, tau_heading, centripetal, tie = params[0], params[1], params[2], params[3], params[4]
    carry = params[5]
    held = not push and ahead >= carry
    if held:
        ahead = carry
    k = state.shape[0]
    W = ring.shape[0]
    if push:
        head = meta[1]
        for i in range(k):
            ring[head, i, 0] = handles[i, 0] - offsets[i, 0]
            ring[head, i, 1] = handles[i, 1] - offsets[i, 1]
        ring_dt[head] = ref_dt
        n = min(meta[0] + 1, W)
        meta[0], meta[1] = n, (head + 1) % W
    else:
        head = (meta[1] - 1) % W
        n = meta[0]
    # the slope of the least-squares line through the last n references, at their own times (newest at 0)
    ts = np.empty(n)
    t, slot = 0.0, head
    for m in range(n):
        ts[m] = t
        t -= ring_dt[slot]
        slot = (slot - 1) % W
    t_mean = ts.mean()
    stt = 0.0
    for m in range(n):
        stt += (ts[m] - t_mean) ** 2
    for i in range(k):
        vx = vy = 0.0
        if n >= 2 and stt > 0.0:
            px = py = 0.0
            slot = head
            for _ in range(n):
                px += ring[slot, i, 0]
                py += ring[slot, i, 1]
                slot = (slot - 1) % W
            px /= n
            py /= n
            slot = head
            for m in range(n):
                vx += (ts[m] - t_mean) * (ring[slot, i, 0] - px)
                vy += (ts[m] - t_mean) * (ring[slot, i, 1] - py)
                slot = (slot - 1) % W
            vx /= stt
            vy /= stt
        speed, yaw_rate, a_max, al_max, j_max, jl_max = (
            bounds[i, 0],
            bounds[i, 1],
            bounds[i, 2],
            bounds[i, 3],
            bounds[i, 4],
            bounds[i, 5],
        )
        x, y, psi, v, omega, acc, alpha = (
            state[i, 0],
            state[i, 1],
            state[i, 2],
            state[i, 3],
            state[i, 4],
            state[i, 5],
            state[i, 6],
        )
        ex, ey = ring[head, i, 0] + vx * ahead - x, ring[head, i, 1] + vy * ahead - y
        if held:
            vx = vy = 0.0
        gap = np.hypot(ex, ey)
        # feedback: the gap over catch_up, no faster than what stops within it
        fb = 0.0
        if gap > 0.0:
            fb = min(gap / catch_up, _stopping_rate(gap, (1.0 - centripetal) * a_max, j_max)) / gap
        ux, uy = vx + fb * ex, vy + fb * ey
        u = np.hypot(ux, uy)
        # heading: towards u or away from it, the nearer; held below min_speed
        dpsi = 0.0
        if u > min_speed:
            dpsi = np.arctan2(uy, ux) - psi
            dpsi = (dpsi + 0.5 * np.pi) % np.pi - 0.5 * np.pi
            other = dpsi - np.pi if dpsi > 0.0 else dpsi + np.pi
            # near a quarter turn either way: the way back towards the start heading (the arm's pan, which
            # turns the other way, stays near its rest)
            if abs(other) - abs(dpsi) < tie:
                d_other, d_dpsi = abs(psi + other - home[i]), abs(psi + dpsi - home[i])
                if towards[i] and abs(d_other - d_dpsi) < tie:
                    # as far from the start heading either way (a base facing across the motion, square2m's
                    # corners): the way whose arc, halfway, drives towards the handles; a base facing them with
                    # no pan (a YuMi) that turns the other way backs off from them while it turns
                    hx, hy = handles[i, 0] - x, handles[i, 1] - y
                    if _drive_dot(psi, dpsi, ux, uy, hx, hy) < _drive_dot(psi, other, ux, uy, hx, hy):
                        dpsi = other
                elif d_other < d_dpsi:
                    dpsi = other
            # never wound further than ``wind`` from the start heading: the other way round (a reference that
            # circles would turn the base with it for ever, and its arm's pan the other way, to its limit)
            if abs(psi + dpsi - home[i]) > winds[i]:
                dpsi = other
        if windows[i] > 0.0:
            # follow_turn: the payload's yaw relative to the base within the window, however the base would turn
            mid_yaw = home[i] + turned[i]
            if psi + dpsi > mid_yaw + windows[i]:
                dpsi = mid_yaw + windows[i] - psi
            elif psi + dpsi < mid_yaw - windows[i]:
                dpsi = mid_yaw - windows[i] - psi
        # turn rate wanted: time-optimal at the acceleration bound, linear near the heading
        w_cap = yaw_rate
        if abs(v) > 1e-9:
            w_cap = min(w_cap, centripetal * a_max / abs(v))
        w_d = np.sign(dpsi) * min(w_cap, _stopping_rate(abs(dpsi), al_max, jl_max), abs(dpsi) / tau_heading)
        # forward speed wanted: u along the heading, bounded by the turn rate's centripetal share
        c, s = np.cos(psi), np.sin(psi)
        v_cap = speed
        if abs(omega) > 1e-9:
            v_cap = min(v_cap, centripetal * a_max / abs(omega))
        v_d = min(max(ux * c + uy * s, -v_cap), v_cap)
        o = np.hypot(offsets[i, 0], offsets[i, 1])
        if bands[i] > 0.0 and o > 0.0:
            # follow_turn's band: the base's motion along its offset (towards its handles or away) keeps its gap to
            # the reference there within the band, the reference's own motion along it plus (gap +- band) over
            # catch_up; it bounds the forward speed only, never drives. A YuMi turning a quarter turn across the
            # payload's motion drove its arc 0.094 m into its handles, where the continued arms hold 0.02-0.04
            # (analysis/yumi_reach.py's corner paths; docs/mobile_bases.md)
            rx, ry = offsets[i, 0] / o, offsets[i, 1] / o
            g_r, v_r = ex * rx + ey * ry, vx * rx + vy * ry
            hi = max(v_r + (g_r + bands[i]) / catch_up, 0.0)
            lo = min(v_r + (g_r - bands[i]) / catch_up, 0.0)
            cr = c * rx + s * ry
            if band_sides[i] != 0.0 and (c * ry - s * rx) * band_sides[i] < 0.0:
                cr = 0.0  # its handles on the other side of its heading than band_side: not bounded
            if cr > 1e-9:
                v_d = min(max(v_d, lo / cr), hi / cr)
            elif cr < -1e-9:
                v_d = min(max(v_d, hi / cr), lo / cr)
        # the rates towards their wanted values under acceleration and jerk
        acc = _approach(v, v_d, acc, (1.0 - centripetal) * a_max, j_max, dt)
        alpha = _approach(omega, w_d, alpha, al_max, jl_max, dt)
        v = min(max(v + acc * dt, -speed), speed)
        omega = min(max(omega + alpha * dt, -yaw_rate), yaw_rate)
        turn = omega * dt
        mid = psi + 0.5 * turn
        out[i, 0] = x + v * dt * np.cos(mid)
        out[i, 1] = y + v * dt * np.sin(mid)
        out[i, 2] = psi + turn
        state[i, 0], state[i, 1], state[i, 2] = out[i, 0], out[i, 1], out[i, 2]
        state[i, 3], state[i, 4], state[i, 5], state[i, 6] = v, omega, acc, alpha


@nb.njit(cache=True)
def _frame_arrays(
    positions, rot_T, idx, consts, params, home, state, offsets_now, turned, windows, ring, ring_dt, meta, prev, h,
    h_copy, out, follow, has_prev, dt, ref_dt,
):  # fmt: skip
    """``HeadingPlanner.step_positions``' frame from the targets' positions ``positions`` (A, 3) and transposed
    rotations ``rot_T`` (A, 3, 3, the IK's): the handles (``_gather``, into ``h`` and ``h_copy``), with ``follow``
    the payload's yaw and follow_turn's offsets (``_follow_offsets``; ``prev``: the last frame's handles, if
    ``has_prev``), and the bases' frame (``_frame``) in one call, the same doubles as the Python path's three (the
    yaw's product is the same BLAS call's). ``idx`` and ``consts``: the planner's constants per base, packed
    (``HeadingPlanner._pack``: a call's arguments cost numba ~0.1 us each to type). False (nothing moved) where a
    handle is not finite."""
    if not _gather(positions, idx[:, 2:], idx[:, 1], h):
        return False
    h_copy[:] = h
    if follow:
        for i in range(idx.shape[0]):
            m = np.ascontiguousarray(rot_T[idx[i, 0]].T) @ np.ascontiguousarray(consts[i, 18:27]).reshape(3, 3)
            turned[i] = math.atan2(m[1, 0], m[0, 0])
        _follow_offsets(
            turned, consts[:, 8:10], offsets_now, consts[:, 10:12], consts[:, 12], consts[:, 13], consts[:, 14],
            consts[:, 15], consts[:, 16], consts[:, 17], h, prev, has_prev, windows,
        )  # fmt: skip
    _frame(
        state, consts[:, 0:6], offsets_now, home, consts[:, 7] != 0.0, consts[:, 6], turned, windows, consts[:, 27],
        consts[:, 28], ring, ring_dt, meta, h, dt, ref_dt, True, 0.0, params, out,
    )  # fmt: skip
    return True


class HeadingPlanner:
    """``reset(poses)`` with the bases' poses (k, 3: x, y, yaw), at rest; then ``step(handles_xy, dt)`` per frame
    with a planar handle position per base (k, 2): the bases' next poses (k, 3). ``arms``: which arm of the cell
    each base carries, its first (``step_targets`` takes the cell's handle targets, every arm's); ``carried``: all
    the arms it carries, whose handles' mean it follows (default: ``arms``)."""

    @classmethod
    def for_cell(cls, cell: CellModel, velocity_factor: float = 1.0, **kw) -> HeadingPlanner:
        """The planner of every differential-drive base of ``cell``, its offsets from the cell's rest geometry
        (the base's start to its handle at the payload's home; to the mean of its handles where it carries more
        than one arm, a YuMi's two) and its bounds from the cell file (the velocity bounds times
        ``velocity_factor``, in (0, 1])."""
        if not (np.isfinite(velocity_factor) and 0 < velocity_factor <= 1):
            raise ValueError(f"velocity_factor must be in (0, 1], got {velocity_factor!r}")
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
            speed=velocity_factor * np.array([b.velocity[0] for b in mb]),
            yaw_rate=velocity_factor * np.array([b.velocity[1] for b in mb]),
            accel=np.array([b.acceleration[0] for b in mb]),
            yaw_accel=np.array([b.acceleration[1] for b in mb]),
            jerk=np.array([j[0] if j is not None else b.jerk_bounds[0] for j, b in zip(jerk, mb)]),
            yaw_jerk=np.array([j[2] if j is not None else b.jerk_bounds[1] for j, b in zip(jerk, mb)]),
        )
        follow = None
        if any(b.follow_turn is not None for b in mb):
            centre = cell.home.translation[:2]
            swing = np.array([np.mean([home[a].translation[:2] for a in b.arms], axis=0) - centre for b in bases])
            r_h = np.linalg.norm(swing, axis=1)
            f = [b.follow_turn for b in mb]
            follow = Follow(
                gain=np.array([1.0 if x is None else x.gain for x in f]),
                approach=np.array([0.0 if x is None else x.approach for x in f]),
                slope=np.array([np.inf if x is None else np.tan(np.deg2rad(x.slope_deg)) for x in f]),
                window=np.array([0.0 if x is None else np.deg2rad(x.window_deg) for x in f]),
                standing=np.array(
                    [
                        0.0 if x is None or x.standing_window_deg is None else np.deg2rad(x.standing_window_deg)
                        for x in f
                    ]
                ),
                band=np.array([0.0 if x is None or x.band_m is None else x.band_m for x in f]),
                band_side=np.array([0.0 if x is None else SIDES[x.band_side] for x in f]),
                r_h=r_h,
                u=swing / np.maximum(r_h, 1e-12)[:, None],
                rot_home=np.array([home[b.arms[0]].rotation for b in bases]),
            )
        return cls(
            offsets,
            bounds,
            follow=follow,
            arms=np.array([b.arms[0] for b in bases]),
            carried=[b.arms for b in bases],
            towards=np.array([b.config.turn_tie == "towards_handles" for b in bases]),
            winds=np.array([WIND_RAD if b.config.wind_deg is None else np.deg2rad(b.config.wind_deg) for b in bases]),
            **kw,
        )

    def __init__(
        self,
        offsets: np.ndarray,
        bounds: BaseBounds,
        arms: np.ndarray | None = None,
        carried: list[tuple[int, ...]] | None = None,
        catch_up_s: float = CATCH_UP_S,
        min_speed: float = MIN_SPEED,
        window: int = WINDOW,
        towards: np.ndarray | None = None,
        winds: np.ndarray | None = None,
        follow: Follow | None = None,
    ):
        """``towards`` (k,) bool: the bases whose ties between a quarter turn either way (as far from the start
        heading) go the way whose arc drives towards their handles (default: none). ``winds`` (k,): how far each
        base's heading may turn from its start [rad], in (pi/2, pi] (default ``WIND_RAD``)."""
        self.offsets = np.asarray(offsets, dtype=float).reshape(-1, 2)
        k = len(self.offsets)
        self.k = k
        self._towards = np.zeros(k, dtype=np.bool_) if towards is None else np.asarray(towards, dtype=np.bool_)
        if self._towards.shape != (k,):
            raise ValueError(f"towards must say for each of the {k} bases")
        self._winds = np.full(k, WIND_RAD) if winds is None else np.asarray(winds, dtype=float)
        if self._winds.shape != (k,) or not np.all((self._winds > 0.5 * np.pi) & (self._winds <= np.pi)):
            raise ValueError(f"winds must be {k} angles in (pi/2, pi]: past a quarter turn, the other way may be too")
        self.arms = np.arange(k) if arms is None else np.asarray(arms, dtype=int)
        if self.arms.shape != (k,):
            raise ValueError(f"arms must name one arm per base ({k})")
        # the arms whose handles a base follows (their mean): its own arm, or a YuMi's two
        self.carried = [(int(i),) for i in self.arms] if carried is None else [tuple(c) for c in carried]
        if len(self.carried) != k or any(not c for c in self.carried):
            raise ValueError(f"carried must name the arms of each of the {k} bases")
        self._one_arm_each = all(len(c) == 1 for c in self.carried)
        width = max(len(c) for c in self.carried)
        self._carried = np.array([list(c) + [c[0]] * (width - len(c)) for c in self.carried], dtype=np.int64)
        self._counts = np.array([len(c) for c in self.carried], dtype=np.int64)
        self._n_arms = 1 + max(max(c) for c in self.carried)
        b = bounds
        for name in ("speed", "yaw_rate", "accel", "yaw_accel", "jerk", "yaw_jerk"):
            x = np.asarray(getattr(b, name), dtype=float)
            if x.shape != (k,) or not np.all(np.isfinite(x)) or np.any(x <= 0):
                raise ValueError(f"base bound {name} must be {k} positive, finite numbers")
        self.speed, self.yaw_rate = RATE_SHARE * b.speed, RATE_SHARE * b.yaw_rate
        self.accel, self.yaw_accel = ACCEL_SHARE * b.accel, ACCEL_SHARE * b.yaw_accel
        self.jerk, self.yaw_jerk = JERK_SHARE * b.jerk, JERK_SHARE * b.yaw_jerk
        self._bounds = np.ascontiguousarray(
            np.column_stack([self.speed, self.yaw_rate, self.accel, self.yaw_accel, self.jerk, self.yaw_jerk])
        )
        if not (np.isfinite(catch_up_s) and catch_up_s > 0):
            raise ValueError(f"catch_up_s must be a positive number of seconds, got {catch_up_s!r}")
        if window < 2:
            raise ValueError("the velocity estimate needs at least 2 frames")
        self.catch_up_s, self.min_speed, self.window = catch_up_s, min_speed, window
        self._params = np.array([catch_up_s, min_speed, HEADING_TAU_S, CENTRIPETAL, TIE_RAD, CARRY_S])
        self._state = np.zeros((k, 7))  # x, y, yaw, forward speed, turn rate, their accelerations
        self._ring = np.zeros((window, k, 2))  # the last references, newest at _meta[1] - 1
        self._ring_dt = np.zeros(window)
        self._meta = np.zeros(2, dtype=np.int64)  # references held, next slot
        # follow_turn: the offsets followed now (the rest offsets themselves without it), the payload's yaw from its
        # start and each heading's window about it, the handles' last planar position (their travel bounds the
        # offsets' change)
        self._follow = follow
        self._offsets_now = self.offsets if follow is None else self.offsets.copy()
        self._turned = np.zeros(k)
        self._windows = np.zeros(k)
        self._bands = np.zeros(k) if follow is None else np.ascontiguousarray(follow.band, dtype=float)
        self._band_sides = np.zeros(k) if follow is None else np.ascontiguousarray(follow.band_side, dtype=float)
        self._last_handles: np.ndarray | None = None
        self._home: np.ndarray | None = None  # the first reset's headings
        self._handles: np.ndarray | None = None  # the last step's
        self._packed: tuple[np.ndarray, np.ndarray] | None = None  # step_arrays' constants (``_pack``)
        self._ahead = 0.0  # s advanced since the last step

    @property
    def pose(self) -> np.ndarray:
        """(k, 3) x, y, yaw of every base now."""
        return self._state[:, :3].copy()

    @property
    def v(self) -> np.ndarray:
        return self._state[:, 3].copy()

    @property
    def omega(self) -> np.ndarray:
        return self._state[:, 4].copy()

    @property
    def home_yaw(self) -> np.ndarray:
        return self._state[:, 2].copy() if self._home is None else self._home

    def reset(self, poses: np.ndarray) -> None:
        """The bases at ``poses`` (k, 3), at rest, with no reference seen yet."""
        poses = np.asarray(poses, dtype=float)
        if poses.shape != (self.k, 3) or not np.all(np.isfinite(poses)):
            raise ValueError(f"the bases' poses must be ({self.k}, 3) finite numbers")
        self._state[:] = 0.0
        self._state[:, :3] = poses
        if self._home is None:
            self._home = poses[:, 2].copy()
        self._meta[:] = 0
        self._handles = None
        self._last_handles = None
        self._ahead = 0.0

    def reference(self, handles_xy: np.ndarray) -> np.ndarray:
        """Where each base would hold its arm in its rest geometry: the handle minus its offset."""
        return np.asarray(handles_xy, dtype=float).reshape(self.k, 2) - self.offsets

    def copy(self) -> HeadingPlanner:
        """An independent planner in the same state (a planner going on as another scenario)."""
        out = copy.copy(self)
        for name in ("_state", "_ring", "_ring_dt", "_meta", "_turned", "_windows"):
            setattr(out, name, getattr(self, name).copy())
        if self._follow is not None:
            out._offsets_now = self._offsets_now.copy()
        return out

    def advance(self, dt: float) -> np.ndarray | None:
        """The bases' poses after ``dt`` more seconds with no new handles: towards the last reference carried on
        along its fitted velocity, ``CARRY_S`` at most (None before the first step)."""
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if self._handles is None:
            return None
        self._ahead += dt
        return self._run(self._handles, dt, False)

    def step_targets(self, targets: list[pin.SE3], dt: float) -> np.ndarray:
        """``step`` from the cell's handle targets (every arm's; each base's own picked by ``carried``, the mean
        where a base carries more than one arm)."""
        if self._one_arm_each:
            h = np.array([targets[i].translation[:2] for i in self.arms])
        else:
            h = np.array([np.mean([targets[i].translation[:2] for i in c], axis=0) for c in self.carried])
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if h.shape != (self.k, 2) or not np.isfinite(h).all():
            raise ValueError(f"the handles must be ({self.k}, 2) finite numbers")
        return self._push(h, dt, targets)

    def step_positions(self, positions: np.ndarray, dt: float, targets: list[pin.SE3] | None = None) -> np.ndarray:
        """``step_targets`` from the handle targets' positions (A, 3), the array the IK solves for (the planner
        builds it once for both: from the SE3s it cost as much as the heading planner's own frame); ``targets``
        (their SE3s) give follow_turn the payload's yaw (without them it is taken as unchanged)."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        pos = np.asarray(positions, dtype=float)
        if pos.ndim != 2 or pos.shape[0] < self._n_arms or pos.shape[1] != 3:
            raise ValueError(f"the handle positions must be (at least {self._n_arms}, 3) numbers")
        h = np.empty((self.k, 2))
        if not _gather(pos, self._carried, self._counts, h):
            raise ValueError(f"the handles must be ({self.k}, 2) finite numbers")
        return self._push(h, dt, targets)

    def step_arrays(self, positions: np.ndarray, rot_T: np.ndarray, dt: float) -> np.ndarray:
        """``step_positions`` with the targets' SE3s given as the IK takes them (``CellIK.target_arrays``: their
        positions (A, 3) and transposed rotations (A, 3, 3)), in one compiled call: the same poses and state to
        the bit. Its Python path's calls and checks cost a diff-drive YuMi ~10 us a frame, a tenth of its step."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        if positions.shape[0] < self._n_arms or positions.shape[1:] != (3,) or rot_T.shape[1:] != (3, 3):
            raise ValueError(f"the handle positions must be (at least {self._n_arms}, 3) numbers")
        if self._packed is None:
            self._packed = self._pack()
        k = self.k
        h, h_copy, out = np.empty((k, 2)), np.empty((k, 2)), np.empty((k, 3))
        prev = self._last_handles
        follow = self._follow is not None
        if not _frame_arrays(
            positions, rot_T, *self._packed, self._params, self.home_yaw, self._state, self._offsets_now,
            self._turned, self._windows, self._ring, self._ring_dt, self._meta, h if prev is None else prev, h,
            h_copy, out, follow, prev is not None, float(dt), self._ahead + dt,
        ):  # fmt: skip
            raise ValueError(f"the handles must be ({self.k}, 2) finite numbers")
        self._handles = h
        if follow:
            self._last_handles = h_copy
        self._ahead = 0.0
        return out

    def _pack(self) -> tuple[np.ndarray, np.ndarray]:
        """``_frame_arrays``' constants: per base its first arm, its count of arms and the arms it carries (int);
        its bounds (6), wind, towards, rest offset (2), follow_turn's u (2), approach, gain, r_h, slope, window,
        standing, home rotation transposed (9), band and band side (float; zeros without follow_turn)."""
        idx = np.column_stack([self.arms, self._counts, self._carried]).astype(np.int64)
        k, f = self.k, self._follow
        turn = np.zeros((k, 17))
        if f is not None:
            turn = np.column_stack(
                [
                    f.u,
                    f.approach,
                    f.gain,
                    f.r_h,
                    f.slope,
                    f.window,
                    f.standing,
                    f.rot_home.transpose(0, 2, 1).reshape(k, 9),
                ]
            )
        consts = np.column_stack(
            [self._bounds, self._winds, self._towards.astype(float), self.offsets, turn, self._bands, self._band_sides]
        )
        return np.ascontiguousarray(idx), np.ascontiguousarray(consts, dtype=float)

    def step(self, handles_xy: np.ndarray, dt: float) -> np.ndarray:
        """The bases' poses (k, 3) after a frame of ``dt`` seconds towards the handles at ``handles_xy``."""
        if not (math.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be a positive number of seconds, got {dt!r}")
        h = np.asarray(handles_xy, dtype=float)
        if h.shape != (self.k, 2) or not np.isfinite(h).all():
            raise ValueError(f"the handles must be ({self.k}, 2) finite numbers")
        return self._push(h.copy(), dt)

    def _push(self, h: np.ndarray, dt: float, targets: list[pin.SE3] | None = None) -> np.ndarray:
        """A frame towards the handles ``h`` (k, 2, checked, the planner's own from here on)."""
        self._handles = h
        if self._follow is not None:
            self._follow_turn(h, targets)
        # The reference came the time the bases drove since the one before: this frame's and what ``advance``
        # drove them meanwhile. (This frame's alone made the live fit see a target step's motion over the time
        # since the last catch-up command, up to 5x the payload's speed: the bases hunted, docs/mobile_bases.md.)
        ref_dt = self._ahead + dt
        self._ahead = 0.0
        return self._run(h, dt, True, ref_dt)

    def _follow_turn(self, h: np.ndarray, targets: list[pin.SE3] | None) -> None:
        """follow_turn's offsets, yaw and windows for the handles ``h`` (k, 2) and their targets. The offset wanted
        at the payload's yaw theta from its start: the rest offset, ``approach`` sin^2 theta further from the
        payload's centre (the base nearer it) and ``gain - 1`` times the handles' sideways swing (r_h sin theta)
        further to their side (the base beside its handles); the offset moves towards it by at most ``slope``
        times the handles' planar travel since the last frame, so that the reference's path turns by no more than
        slope_deg for it, and not at all while the payload stands."""
        f = self._follow
        assert f is not None
        if targets is not None:
            for i, a in enumerate(self.arms):
                m = targets[a].rotation @ f.rot_home[i].T
                self._turned[i] = math.atan2(m[1, 0], m[0, 0])
        last = self._last_handles
        # compiled: as numpy on these (k,) arrays it cost ~40 us a frame, a third of a diff-drive YuMi's step
        _follow_offsets(
            self._turned, self.offsets, self._offsets_now, f.u, f.approach, f.gain, f.r_h, f.slope, f.window,
            f.standing, h, h if last is None else last, last is not None, self._windows,
        )  # fmt: skip
        self._last_handles = h.copy()

    def _run(self, h: np.ndarray, dt: float, push: bool, ref_dt: float = 0.0) -> np.ndarray:
        out = np.empty((self.k, 3))
        _frame(
            self._state,
            self._bounds,
            self._offsets_now,
            self.home_yaw,
            self._towards,
            self._winds,
            self._turned,
            self._windows,
            self._bands,
            self._band_sides,
            self._ring,
            self._ring_dt,
            self._meta,
            h,
            dt,
            ref_dt,
            push,
            self._ahead,
            self._params,
            out,
        )
        return out
