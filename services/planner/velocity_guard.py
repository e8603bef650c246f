"""The last safety step before a joint command leaves the planner: no joint may move faster than its URDF
velocity limit (times a factor <= 1) over the time since the previous command.

Time is the commands' own stamps (``Header.stamp_ns``), so the bound can be checked from any log exactly.
The elapsed time is capped at ``max_dt_s``: after a pause in the target stream the first command may not jump by
however far the arms could have travelled in the pause. After ``reset()`` (a start, a restart) the first command
is credited at most ``reset_credit_s``, one frame: a planner that took seconds to settle must not spend them as
one long step away from the measured state.

A step that would break the bound is either limited or raised, an explicit choice (``mode``). Limiting scales the
whole step of every arm by one factor rather than clipping joints one by one: the arms hold one payload, and a
per-joint clip would bend one arm's path away from the others'. The limited command is where the arms go, and
the next step starts from it, so the arms catch up with the planner at the velocity limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.options import GUARD_MODES, GuardMode

# Relative slack on the bound, so a step computed exactly at the limit is not flagged by rounding.
RTOL = 1e-9


class VelocityLimitExceeded(RuntimeError):
    """A step broke the velocity bound in ``raise`` mode; the guard's state is left at the previous command."""


@dataclass(frozen=True)
class GuardStep:
    q: np.ndarray  # the command to send
    scale: float  # 1.0: the step went through untouched; below 1: the fraction of it that was kept
    dt_s: float  # the elapsed time the bound was computed from (after the cap)

    @property
    def limited(self) -> bool:
        return self.scale < 1.0


class VelocityGuard:
    """``guard.reset(q_measured, stamp_ns)`` once, then ``q_cmd = guard(q_planned, stamp_ns).q`` per command."""

    def __init__(
        self,
        v_max: np.ndarray,
        factor: float = 1.0,
        mode: GuardMode = "limit",
        max_dt_s: float = 0.05,
        reset_credit_s: float | None = None,
    ):
        v_max = np.asarray(v_max, dtype=float)
        if v_max.ndim != 1 or not np.all(np.isfinite(v_max)) or np.any(v_max <= 0):
            raise ValueError("v_max must be a vector of positive, finite velocity limits")
        if not 0.0 < factor <= 1.0:
            raise ValueError(f"factor must be in (0, 1], got {factor}")
        if mode not in GUARD_MODES:
            raise ValueError(f"unknown mode {mode!r}; choose one of {', '.join(GUARD_MODES)}")
        if not max_dt_s > 0:
            raise ValueError(f"max_dt_s must be positive, got {max_dt_s}")
        if reset_credit_s is not None and not 0 < reset_credit_s <= max_dt_s:
            raise ValueError(f"reset_credit_s must be in (0, max_dt_s], got {reset_credit_s}")
        self.v_max = v_max
        self.factor = factor
        self.mode = mode
        self.max_dt_s = max_dt_s
        self.reset_credit_s = max_dt_s if reset_credit_s is None else reset_credit_s
        self._cap_s = max_dt_s  # the elapsed time the next command is credited at most
        self.q: np.ndarray | None = None  # the last command let through
        self.stamp_ns: int | None = None
        self.steps = 0
        self.limited_steps = 0
        self.min_scale = 1.0

    def reset(self, q: np.ndarray, stamp_ns: int) -> None:
        """Start from ``q`` (the arms' measured configuration) at ``stamp_ns``; counters are kept."""
        q = np.asarray(q, dtype=float)
        if q.shape != self.v_max.shape:
            raise ValueError(f"q has shape {q.shape}, the guard {self.v_max.shape[0]} joints")
        self.q, self.stamp_ns = q.copy(), int(stamp_ns)
        self._cap_s = self.reset_credit_s

    def moved_to(self, q: np.ndarray) -> None:
        """The command that went out is ``q``, not the guard's last output (a differential-drive base put back on
        its arc after it): the next step is measured from there."""
        if self.q is None:
            raise RuntimeError("call reset() with the measured configuration before the first command")
        q = np.asarray(q, dtype=float)
        if q.shape != self.q.shape or not np.all(np.isfinite(q)):
            raise ValueError(f"q must be {self.q.shape[0]} finite numbers")
        self.q = q.copy()

    def bound(self, dt_s: float) -> np.ndarray:
        """The largest step per joint over ``dt_s`` (before the cap)."""
        return self.factor * self.v_max * min(max(dt_s, 0.0), self.max_dt_s)

    def __call__(self, q: np.ndarray, stamp_ns: int) -> GuardStep:
        if self.q is None or self.stamp_ns is None:
            raise RuntimeError("call reset() with the measured configuration before the first command")
        q = np.asarray(q, dtype=float)
        if q.shape != self.q.shape:
            raise ValueError(f"q has shape {q.shape}, the guard {self.q.shape[0]} joints")
        if not np.all(np.isfinite(q)):
            raise ValueError("refusing a non-finite command")
        # A clock that steps back gives no time, hence no motion, rather than a negative bound.
        dt = min(max((int(stamp_ns) - self.stamp_ns) * 1e-9, 0.0), self._cap_s)
        bound = self.bound(dt)
        delta = q - self.q
        ratio = np.abs(delta) / np.maximum(bound, np.finfo(float).tiny)
        worst = int(np.argmax(ratio))
        over = ratio[worst]
        if over <= 1.0 + RTOL:
            out, scale = q.copy(), 1.0
        elif self.mode == "raise":
            raise VelocityLimitExceeded(
                f"joint {worst} would move {abs(delta[worst]):.4g} rad in {dt * 1e3:.3g} ms, over its bound "
                f"{bound[worst]:.4g} rad ({self.factor:g} x {self.v_max[worst]:.4g} rad/s)"
            )
        else:
            scale = 1.0 / over
            out = self.q + scale * delta
            self.limited_steps += 1
            self.min_scale = min(self.min_scale, scale)
        self.q, self.stamp_ns = out, int(stamp_ns)
        self._cap_s = self.max_dt_s
        self.steps += 1
        return GuardStep(out.copy(), scale, dt)
