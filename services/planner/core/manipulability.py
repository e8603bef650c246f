"""The paper's local manipulability step: m(q) = sqrt(det(J J^T)) and a first-order rotation about the handle.

q'± = q ± J⁺ M Δt with J⁺ the damped right pseudo-inverse J^T (J J^T + λ² I)^-1 of the tool-frame Jacobian
(the paper's (J^T J)^-1 J^T does not exist for a 7-DOF arm) and M the unit twist about the tool's local x
axis. The better of q'+ and q'- is kept as the next initial guess only if it raises m by more than θ_m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
import pinocchio as pin

from kinematics import numba_cache  # noqa: F401  (keys numba's cache by all kernel sources)
from kinematics.blocks import Blocks
from kinematics.tool_frames import ToolFrames, tool_kinematics

from . import kernels

E_ROT_X = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])  # Pinocchio twists are [v; w]


def free_rotation_step(jac_local: np.ndarray, damping: float) -> np.ndarray:
    """J⁺ M per arm: the joint motion that rotates each tool about its local x, to first order only that."""
    jjt = jac_local @ np.swapaxes(jac_local, -1, -2)
    jjt = jjt + (damping**2) * np.eye(6)
    y = np.linalg.solve(jjt, np.broadcast_to(E_ROT_X, jjt.shape[:-1])[..., None])[..., 0]
    return np.einsum("aij,ai->aj", jac_local, y)


@nb.njit(cache=True)
def _own_m_sums(jac_local, own_start, arm_stop, arm_block, n_blocks, m, sums):
    """m of each arm's own joints into ``m`` (A,) and their sums per block into ``sums`` (B,), in the arms' order
    (np.bincount's)."""
    for b in range(n_blocks):
        sums[b] = 0.0
    M = np.empty((6, 6))
    for a in range(m.shape[0]):
        kernels.jjt_into(jac_local, a, own_start[a], arm_stop[a], M)
        d = kernels._det(M)
        m[a] = np.sqrt(d) if d > 0.0 else 0.0
        sums[arm_block[a]] += m[a]


@nb.njit(cache=True)
def _m_and_own(jac_local, arm_start, own_start, arm_stop, m, own):
    """m over each arm's block (``kernels.manipulability``) and over its own joints, in one call."""
    M = np.empty((6, 6))
    for a in range(m.shape[0]):
        kernels.jjt_into(jac_local, a, arm_start[a], arm_stop[a], M)
        d = kernels._det(M)
        m[a] = np.sqrt(d) if d > 0.0 else 0.0
        kernels.jjt_into(jac_local, a, own_start[a], arm_stop[a], M)
        d = kernels._det(M)
        own[a] = np.sqrt(d) if d > 0.0 else 0.0


@nb.njit(cache=True)
def _step_kernel(
    q, jac_local, tk, arm_start, arm_stop, own_start, arm_ptr, block_arms, arm_block, slot, max_arms, damping, dt,
    theta_m, lower, upper, m, m_plus, m_minus, choice, q_next, m_own
):  # fmt: skip
    """``ManipulabilityStep.__call__``'s arithmetic in one compiled call, in its order (the same doubles): the
    free-rotation steps, each slot's two candidates through the tool kinematics (``tk``: ToolFrames.kernel_args),
    the arms' own m summed per block, the choice and the next guess."""
    A, nq = m.shape[0], q.shape[0]
    n_blocks = arm_ptr.shape[0] - 1
    dq = np.zeros((A, jac_local.shape[2]))
    kernels.free_rotation_step(jac_local, arm_start, arm_stop, arm_ptr, block_arms, damping, dt, m, dq)
    own, sums = np.empty(A), np.empty(n_blocks)
    _own_m_sums(jac_local, own_start, arm_stop, arm_block, n_blocks, own, sums)
    block_m = np.empty(A)
    for a in range(A):
        block_m[a] = sums[arm_block[a]]
        m_own[a] = own[a]
    (parent, kind, idx_q, P_rot, P_trans, o_rot, o_trans, Jw, tool_joint, oMi, iMf, col_ptr, cols) = tk
    rot, pos, jl = np.empty((A, 3, 3)), np.empty((A, 3)), np.empty((A, 6, jac_local.shape[2]))
    d, q_s = np.zeros(nq), np.empty(nq)
    for sl in range(max_arms):
        d[:] = 0.0
        for a in range(A):
            if slot[a] == sl:
                for j in range(nq):
                    d[j] += dq[a, j]
        for sign in (1.0, -1.0):
            for j in range(nq):
                v = q[j] + d[j] if sign > 0 else q[j] - d[j]
                v = max(v, lower[j])
                q_s[j] = min(v, upper[j])
            tool_kinematics(
                q_s, parent, kind, idx_q, P_rot, P_trans, o_rot, o_trans, Jw, tool_joint, oMi, iMf, col_ptr, cols,
                rot, pos, jl,
            )  # fmt: skip
            _own_m_sums(jl, own_start, arm_stop, arm_block, n_blocks, own, sums)
            for a in range(A):
                if slot[a] == sl:
                    if sign > 0:
                        m_plus[a] = sums[arm_block[a]]
                    else:
                        m_minus[a] = sums[arm_block[a]]
    for j in range(nq):
        d[j] = 0.0
    for a in range(A):
        best = 1 if m_plus[a] >= m_minus[a] else -1
        gain = max(m_plus[a], m_minus[a]) - block_m[a]
        choice[a] = best if gain > theta_m else 0
        if choice[a] != 0:
            for j in range(nq):
                d[j] += choice[a] * dq[a, j]
    for j in range(nq):
        v = max(q[j] + d[j], lower[j])
        q_next[j] = min(v, upper[j])


@dataclass
class StepResult:
    q_next: np.ndarray  # the next initial guess
    m: np.ndarray  # (A,) m at the solution
    # (A,) the m the step is judged by at the arm's + step: its block's summed m of the arms' own joints (the arm's
    # m on a fixed base; see ManipulabilityStep)
    m_plus: np.ndarray
    m_minus: np.ndarray
    choice: np.ndarray  # (A,) 0 none, +1 plus, -1 minus
    m_own: np.ndarray | None = None  # (A,) m of each arm's own joints at the solution


class ManipulabilityStep:
    """Evaluates q'± for all arms with two Jacobian passes over the cell (one for all + steps, one for all -).

    Where arms share a block (a robot's arms on one mobile base, kinematics/blocks.py) each arm's step turns its
    tool about its bar while holding the block's other tools (the block's stacked Jacobian,
    ``kernels.free_rotation_step``), and moves the base and the other arms' joints as well: it is judged by the
    block's m (the sum over its arms) at that arm's step alone, so the cell takes one pass a sign per arm of the
    largest block; the chosen steps are added. With one arm a block this is the paper's step, two passes.

    On a mobile base the step moves the base's joints like the arm's (J+ over all of them), but it is judged by
    the arms' own m (each arm's 6 or 7 columns, ``own_start``: the m of the tables and of a fixed cell), not by m
    over arm + base. θ_m is the paper's, an absolute gain on an arm's m (0.01-0.04 on a YuMi arm); over arm + base
    a YuMi arm's m is 0.87-0.96, dominated by the base's columns, and moves by other steps than the arm's: on
    yumi_pair_omni's right arms (free angle on its -45 degree bound) the step off the bound raised m over arm +
    base by 0.0018 where the arm's own fell by 4e-5, was taken on every frame, and the rest-regularised solve
    took it back (C's solution B's to 4e-6 rad), at 4.1 Newton iterations a frame against B's 0.95. Judged by the
    arm's own m it is never taken there, as on the fixed yumi_pair. Nor on the UR5s' bases (circle, carry): the
    base's yaw takes part of the rotation, and the arm's own m gains 2e-5 against θ_m = 1e-4 (over arm + base the
    step was taken on every frame and, at the bound, taken back). Without a base ``own_start`` is the block's
    start and nothing changes (the fixed cells' C, bit for bit)."""

    def __init__(
        self,
        model: pin.Model,
        frames: list[int],
        blocks: Blocks,
        dt: float,
        theta_m: float,
        damping: float,
        lower: np.ndarray,
        upper: np.ndarray,
        tools: ToolFrames | None = None,
        own_start: np.ndarray | None = None,
    ):
        """``own_start`` (A,): each arm's first own joint in q (past its mobile base's joints); default the
        block's start (a cell without bases)."""
        self.model = model
        self.frames, self.blocks = frames, blocks
        self.arm_start, self.arm_stop = blocks.arm_start, blocks.arm_stop
        # the IK's own (pass ik.tools): the same frames, and the step only runs between two solves
        self.tools = tools or ToolFrames(model, frames, self.arm_start, self.arm_stop, list(blocks.columns))
        self.dt, self.theta_m, self.damping = dt, theta_m, damping
        self.lower, self.upper = lower, upper
        self.own_start = self.arm_start if own_start is None else np.asarray(own_start, dtype=np.int64)
        self._own_differs = bool(np.any(self.own_start != self.arm_start))
        self._tk = self.tools.kernel_args() if self.tools.joints is not None else None
        self.compiled = self._tk is not None  # False: the numpy statement below (the tests compare the two)

    def m_at(self, q: np.ndarray) -> np.ndarray:
        return self.m_of(self.tools.compute(q)[2])

    def m_of(self, jac_local: np.ndarray) -> np.ndarray:
        out = np.empty(len(self.frames))
        kernels.manipulability(jac_local, self.arm_start, self.arm_stop, out)
        return out

    def m_and_own(self, jac_local: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(``m_of``, ``m_own``) in one compiled call (the same doubles); ``m_of`` twice without a base."""
        if not self._own_differs:
            m = self.m_of(jac_local)
            return m, m
        m, own = np.empty(len(self.frames)), np.empty(len(self.frames))
        _m_and_own(jac_local, self.arm_start, self.own_start, self.arm_stop, m, own)
        return m, own

    def m_own(self, jac_local: np.ndarray) -> np.ndarray:
        """(A,) m of each arm's own joints (``m_of`` where no arm is on a base)."""
        if not self._own_differs:
            return self.m_of(jac_local)
        out = np.empty(len(self.frames))
        kernels.manipulability(jac_local, self.own_start, self.arm_stop, out)
        return out

    def steps(self, jac_local: np.ndarray, scale: float) -> tuple[np.ndarray, np.ndarray]:
        """(m (A,), each arm's free-rotation step (A, nv), zero outside its block)."""
        b = self.blocks
        m, dq = np.empty(len(self.frames)), np.zeros((len(self.frames), jac_local.shape[2]))
        kernels.free_rotation_step(
            jac_local, self.arm_start, self.arm_stop, b.arm_ptr, b.arms, self.damping, scale, m, dq
        )
        return m, dq

    def __call__(self, q: np.ndarray, jac_local: np.ndarray) -> StepResult:
        if self.compiled and self._tk is not None:
            b, A = self.blocks, len(self.frames)
            m, m_plus, m_minus = np.empty(A), np.empty(A), np.empty(A)
            choice, q_next, m_own = np.empty(A, dtype=np.int64), np.empty(len(q)), np.empty(A)
            _step_kernel(
                np.asarray(q, dtype=float), jac_local, self._tk, self.arm_start, self.arm_stop, self.own_start,
                b.arm_ptr, b.arms, b.arm_block, b.slot, b.max_arms, float(self.damping), float(self.dt),
                float(self.theta_m), self.lower, self.upper, m, m_plus, m_minus, choice, q_next, m_own,
            )  # fmt: skip
            return StepResult(q_next, m, m_plus, m_minus, choice, m_own)
        return self.reference(q, jac_local)

    def reference(self, q: np.ndarray, jac_local: np.ndarray) -> StepResult:
        """The step in numpy, statement by statement what ``_step_kernel`` compiles."""
        b = self.blocks
        m, dq = self.steps(jac_local, self.dt)
        judged = self.m_own(jac_local) if self._own_differs else m
        block_m = b.sum(judged)[b.arm_block]  # m itself where every block is one arm
        m_plus, m_minus = np.empty_like(m), np.empty_like(m)
        for slot in range(b.max_arms):
            moved = b.slot == slot
            d = dq[moved].sum(axis=0)
            for sign, out in ((1.0, m_plus), (-1.0, m_minus)):
                q_s = np.minimum(np.maximum(q + d if sign > 0 else q - d, self.lower), self.upper)
                out[moved] = b.sum(self.m_own(self.tools.compute(q_s)[2]))[b.arm_block][moved]
        best = np.where(m_plus >= m_minus, 1, -1)
        gain = np.maximum(m_plus, m_minus) - block_m
        choice = np.where(gain > self.theta_m, best, 0)
        q_next = np.minimum(np.maximum(q + choice.astype(float) @ dq, self.lower), self.upper)
        return StepResult(q_next, m, m_plus, m_minus, choice, judged)
