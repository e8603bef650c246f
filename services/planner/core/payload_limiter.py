"""The payload target under velocity, acceleration and jerk limits, before the IK sees it: a candidate first stage
of the command limiter, the joint limiter (``limiter.py``) staying the last. Measured, not used by the planner
(analysis/limiter_candidates.py, docs/results.md).

The arms hold one rigid payload. A joint limiter alone lags a fast operator arm by arm: every joint is within its
limits, but the arms' joints progress unequally while they catch up, and the tools' arrangement deforms. Limiting
the payload's own motion first keeps the arrangement wherever the joint limiter then does not bind: every
frame's IK solves for one payload pose, so every frame's solution holds one rigid payload, and the lag behind
the operator is the payload's, common to all arms. Where the payload's limits still ask more of a joint than its
own (the UR5's 5 rad/s^2 against a payload's 2 m/s^2 at the reach's far end, the tracker's jitter at any
payload jerk limit that does not add lag of its own), the joint limiter binds, and deforms again: on the
teleoperation runs it did not beat the joint limiter alone with its tuned tracking.

The payload pose is six numbers: its position and the rotation vector of its orientation relative to the
orientation it was reset at, in the cell frame (a fixed chart: the rotation vector's rate is the angular
velocity to within a few percent up to 0.5 rad from that orientation; the operator's payload turns less). One
ruckig problem over the six, as the joints' (``JointLimiter``, no position limits): the same target-derivative
estimate, phase synchronisation and velocity loop.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from .limiter import JointLimiter, LimiterStep


class PayloadLimiter:
    """``reset(pose)`` once (at rest), then ``limiter(target, dt) -> pose`` per frame. ``linear`` is (velocity
    [m/s], acceleration [m/s^2], jerk [m/s^3]) of the payload's centre, ``angular`` the same in rad."""

    def __init__(self, linear: tuple[float, float, float], angular: tuple[float, float, float], **kwargs):
        lin, ang = (np.asarray(x, dtype=float) for x in (linear, angular))
        if lin.shape != (3,) or ang.shape != (3,):
            raise ValueError("payload limits are (velocity, acceleration, jerk), linear and angular")
        v, a, j = (np.concatenate([np.full(3, lin[k]), np.full(3, ang[k])]) for k in range(3))
        self.joint = JointLimiter(v, a, j, **kwargs)
        self._r0 = np.eye(3)
        self.last: LimiterStep | None = None

    def _chart(self, pose: pin.SE3, near: np.ndarray | None) -> np.ndarray:
        r = pin.log3(pose.rotation @ self._r0.T)
        if near is not None:  # the representative of the rotation nearest the state's (log3 wraps at pi)
            angle = float(np.linalg.norm(r))
            if angle > 1e-9:
                alt = r * (1.0 - 2.0 * np.pi / angle)
                if np.linalg.norm(alt - near) < np.linalg.norm(r - near):
                    r = alt
        return np.concatenate([pose.translation, r])

    def _pose(self, x: np.ndarray) -> pin.SE3:
        return pin.SE3(pin.exp3(x[3:]) @ self._r0, x[:3].copy())

    def reset(self, pose: pin.SE3) -> None:
        self._r0 = pose.rotation.copy()
        self.joint.reset(self._chart(pose, None))
        self.last = None

    @property
    def behind(self) -> bool:
        """The last frame did not reach its target: the payload still lags the operator's."""
        return self.last is not None and self.last.limited

    def __call__(self, target: pin.SE3, dt: float) -> pin.SE3:
        if self.joint.q is None:
            raise RuntimeError("call reset() with the payload's pose before the first target")
        self.last = self.joint(self._chart(target, self.joint.q[3:]), dt)
        return self._pose(self.last.q)
