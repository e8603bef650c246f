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
