"""The clutch: grip to grab the virtual payload, move it as if rigidly held, let go and it stays.

While grabbed, T_payload = T_ctrl_now · T_ctrl_at_grab⁻¹ · T_payload_at_grab (all in the cell frame), so the
payload keeps the offset and relative rotation it had to the hand when grabbed. Grip uses hysteresis
(grab above 0.6, release below 0.4) so a trembling finger near one threshold cannot chatter the clutch.

Two safety choices, both "limit" rather than "raise":
- an untracked sample holds the payload still, and the grab is re-anchored at the first tracked sample after
  it, so the payload does not jump by however far the hand moved while tracking was lost;
- the result is clamped to the workspace box (position only). The rigid prediction is always made from the
  anchor, not from the clamped pose, so pushing against a wall and coming back does not drift the grasp.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.cell import WorkspaceBox

from .transform import Transform

# The grip thresholds (BridgeConfig's defaults): the clutch closes above the first and opens below the second.
GRAB_ABOVE = 0.6
RELEASE_BELOW = 0.4


def grip_holds(grip: float, held: bool, grab_above: float = GRAB_ABOVE, release_below: float = RELEASE_BELOW) -> bool:
    """The clutch's hysteresis: whether the payload is held after a sample with ``grip``, ``held`` before it. The
    benches and tests replay recorded grips through this one function."""
    return grip > grab_above if not held else not grip < release_below


class WorkspaceClamp:
    """Clamps payload positions into a box and counts how many samples needed it (plain floats: transform.py)."""

    def __init__(self, box: WorkspaceBox):
        self.lo = np.array(box.min, dtype=float)
        self.hi = np.array(box.max, dtype=float)
        self._lo, self._hi = tuple(self.lo.tolist()), tuple(self.hi.tolist())
        self.clamped = 0

    def __call__(self, pose: Transform) -> tuple[Transform, bool]:
        (x, y, z), (lx, ly, lz), (hx, hy, hz) = pose.t, self._lo, self._hi
        p = (min(max(x, lx), hx), min(max(y, ly), hy), min(max(z, lz), hz))
        if p == pose.t:
            return pose, False
        self.clamped += 1
        return pose.with_translation(p), True

    def contains(self, position) -> bool:
        p = np.asarray(position, dtype=float)
        return bool(np.all(p >= self.lo) and np.all(p <= self.hi))


@dataclass(frozen=True)
class ClutchUpdate:
    payload: Transform
    grabbed: bool
    moved: bool  # the payload followed this sample (grabbed and tracked)
    clamped: bool
    event: str | None  # "grab" or "release" on the sample where the clutch changed


class Clutch:
    def __init__(
        self,
        home: Transform,
        workspace: WorkspaceBox,
        grab_above: float = GRAB_ABOVE,
        release_below: float = RELEASE_BELOW,
    ):
        if not 0.0 <= release_below < grab_above <= 1.0:
            raise ValueError(f"need 0 <= release_below < grab_above <= 1, got {release_below}, {grab_above}")
        self.grab_above = grab_above
        self.release_below = release_below
        self.clamp = WorkspaceClamp(workspace)
        self.payload, _ = self.clamp(home)
        self.clamp.clamped = 0  # a home outside the box is the cell file's problem, not a clamped sample
        self.grabbed = False
        self.grabs = 0
        self._anchor: Transform | None = None  # T_ctrl_at_grab⁻¹ T_payload_at_grab: the payload in the hand

    def update(self, ctrl: Transform, grip: float, tracked: bool) -> ClutchUpdate:
        event = None
        held = grip_holds(grip, self.grabbed, self.grab_above, self.release_below)
        if held != self.grabbed:
            event = "grab" if held else "release"
            self.grabs += 1 if held else 0
            self.grabbed = held

        if not (self.grabbed and tracked):
            self._anchor = None
            return ClutchUpdate(self.payload, self.grabbed, False, False, event)
        if self._anchor is None:
            self._anchor = ctrl.inverse() @ self.payload
        self.payload, clamped = self.clamp(ctrl @ self._anchor)
        return ClutchUpdate(self.payload, True, True, clamped, event)
