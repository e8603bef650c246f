"""A differential-drive base's motion put on its arc: the part of a planar step (dx, dy, dyaw) a wheeled base can
make at constant wheel speeds. Such an arc's chord lies along the heading halfway through its turn, so the chord's
component across that heading (the sideways motion) is dropped and the component along it kept; the arc is
shortened as a whole (chord and turn by one factor) where ``max_step`` asks, which keeps it an arc. Pure numpy,
for the planner (after each solve) and the planner service (after the limiter and the velocity guard)."""

from __future__ import annotations

import numpy as np


def on_arcs(prev: np.ndarray, new: np.ndarray, max_step: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``prev``, ``new``: (k, 3) base poses (x, y, yaw); ``max_step``: (k, 3) the largest |dx|, |dy|, |dyaw| a step
    may make (None: no bound). Returns the poses on the arcs from ``prev`` and the sideways motion dropped (k,)."""
    d = new - prev
    turn = d[:, 2]
    mid = prev[:, 2] + 0.5 * turn
    c, s = np.cos(mid), np.sin(mid)
    forward = c * d[:, 0] + s * d[:, 1]
    dropped = np.abs(c * d[:, 1] - s * d[:, 0])
    if max_step is not None:
        # |dx| and |dy| of the chord are each at most |forward|
        with np.errstate(divide="ignore", invalid="ignore"):
            k = np.minimum(np.minimum(max_step[:, 0], max_step[:, 1]) / np.abs(forward), max_step[:, 2] / np.abs(turn))
        k = np.clip(np.nan_to_num(k, nan=1.0, posinf=1.0), 0.0, 1.0)
        forward, turn = k * forward, k * turn
        mid = prev[:, 2] + 0.5 * turn
        c, s = np.cos(mid), np.sin(mid)
    out = np.column_stack([prev[:, 0] + forward * c, prev[:, 1] + forward * s, prev[:, 2] + turn])
    return out, dropped


# A differential drive standing this close to its goal's position only turns towards the goal's heading.
AT_GOAL_M = 1e-9
# A goal further off the drive axis (forwards or backwards) than this is turned towards on the spot first.
MAX_OFF_AXIS = 0.25 * np.pi


def drive_towards(pose: np.ndarray, goal: np.ndarray, max_forward: float, max_turn: float) -> np.ndarray:
    """One step of a differential-drive base (x, y, yaw) towards ``goal`` (x, y, yaw), never sideways: along the
    arc tangent to its heading through the goal's position (forwards or backwards, whichever is nearer), at most
    ``max_forward`` of arc and ``max_turn`` of yaw, shortened as a whole (so it stays that arc); at the goal's
    position, on the spot towards the goal's heading; a goal more than ``MAX_OFF_AXIS`` off the drive axis is
    first turned towards on the spot.

    Where the goal lies on an arc from ``pose`` (the planner's commands do, one from the next) that arc is the one
    driven, and it ends at the goal's heading. Where it does not (a simulator that fell behind its commands, whose
    newest command is then several arcs on), the base still reaches the goal's position and turns to its heading
    there, where dropping the chord's sideways part (``on_arcs``) left the base beside its path for good (live,
    up to 0.11 m once the targets stopped: docs/mobile_bases.md)."""
    x, y, psi = (float(v) for v in pose)
    dx, dy = float(goal[0]) - x, float(goal[1]) - y
    c, s = np.cos(psi), np.sin(psi)
    ahead, left = c * dx + s * dy, c * dy - s * dx
    dist = np.hypot(ahead, left)
    if dist <= AT_GOAL_M:
        turn = (float(goal[2]) - psi + np.pi) % (2 * np.pi) - np.pi
        return np.array([x, y, psi + min(max(turn, -max_turn), max_turn)])
    sign = 1.0 if ahead >= 0.0 else -1.0  # backwards: the same as forwards with the heading reversed
    half = float(np.arctan2(sign * left, sign * ahead))  # the chord off the drive axis: half the arc's turn
    if abs(half) > MAX_OFF_AXIS:
        return np.array([x, y, psi + min(max(half, -max_turn), max_turn)])
    turn = 2.0 * half
    arc = dist if half == 0.0 else dist * half / np.sin(half)
    k = min(1.0, max_forward / arc, max_turn / abs(turn) if turn else 1.0)
    if k >= 1.0:
        return np.array([float(goal[0]), float(goal[1]), psi + turn])
    # the part k of the arc: its chord along the heading halfway through its turn
    chord = k * dist if half == 0.0 else dist * np.sin(k * half) / np.sin(half)
    mid = psi + k * half
    return np.array([x + sign * chord * np.cos(mid), y + sign * chord * np.sin(mid), psi + k * turn])
