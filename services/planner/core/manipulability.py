"""The paper's local manipulability step: m(q) = sqrt(det(J J^T)) and a first-order rotation about the handle.

q'± = q ± J⁺ M Δt with J⁺ the damped right pseudo-inverse J^T (J J^T + λ² I)^-1 of the tool-frame Jacobian
(the paper's (J^T J)^-1 J^T does not exist for a 7-DOF arm) and M the unit twist about the tool's local x
axis. The better of q'+ and q'- is kept as the next initial guess only if it raises m by more than θ_m.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from kinematics.blocks import Blocks
from kinematics.tool_frames import ToolFrames

from . import kernels

E_ROT_X = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0])  # Pinocchio twists are [v; w]


def free_rotation_step(jac_local: np.ndarray, damping: float) -> np.ndarray:
    """J⁺ M per arm: the joint motion that rotates each tool about its local x, to first order only that."""
    jjt = jac_local @ np.swapaxes(jac_local, -1, -2)
    jjt = jjt + (damping**2) * np.eye(6)
    y = np.linalg.solve(jjt, np.broadcast_to(E_ROT_X, jjt.shape[:-1])[..., None])[..., 0]
    return np.einsum("aij,ai->aj", jac_local, y)


@dataclass
class StepResult:
    q_next: np.ndarray  # the next initial guess
    m: np.ndarray  # (A,) m at the solution
    m_plus: np.ndarray  # (A,) m at the arm's + step (its block's summed m, where the block has more arms)
    m_minus: np.ndarray
    choice: np.ndarray  # (A,) 0 none, +1 plus, -1 minus


class ManipulabilityStep:
    """Evaluates q'± for all arms with two Jacobian passes over the cell (one for all + steps, one for all -).

    Where arms share a block (a robot's arms on one mobile base, kinematics/blocks.py) each arm's step turns its
    tool about its bar while holding the block's other tools (the block's stacked Jacobian,
    ``kernels.free_rotation_step``), and moves the base and the other arms' joints as well: it is judged by the
    block's m (the sum over its arms) at that arm's step alone, so the cell takes one pass a sign per arm of the
    largest block; the chosen steps are added. With one arm a block this is the paper's step, two passes."""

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
    ):
        self.model = model
        self.frames, self.blocks = frames, blocks
        self.arm_start, self.arm_stop = blocks.arm_start, blocks.arm_stop
        # the IK's own (pass ik.tools): the same frames, and the step only runs between two solves
        self.tools = tools or ToolFrames(model, frames, self.arm_start, self.arm_stop, list(blocks.columns))
        self.dt, self.theta_m, self.damping = dt, theta_m, damping
        self.lower, self.upper = lower, upper

    def m_at(self, q: np.ndarray) -> np.ndarray:
        return self.m_of(self.tools.compute(q)[2])

    def m_of(self, jac_local: np.ndarray) -> np.ndarray:
        out = np.empty(len(self.frames))
        kernels.manipulability(jac_local, self.arm_start, self.arm_stop, out)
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
        b = self.blocks
        m, dq = self.steps(jac_local, self.dt)
        block_m = b.sum(m)[b.arm_block]  # m itself where every block is one arm
        m_plus, m_minus = np.empty_like(m), np.empty_like(m)
        for slot in range(b.max_arms):
            moved = b.slot == slot
            d = dq[moved].sum(axis=0)
            for sign, out in ((1.0, m_plus), (-1.0, m_minus)):
                q_s = np.minimum(np.maximum(q + d if sign > 0 else q - d, self.lower), self.upper)
                out[moved] = b.sum(self.m_at(q_s))[b.arm_block][moved]
        best = np.where(m_plus >= m_minus, 1, -1)
        gain = np.maximum(m_plus, m_minus) - block_m
        choice = np.where(gain > self.theta_m, best, 0)
        q_next = np.minimum(np.maximum(q + choice.astype(float) @ dq, self.lower), self.upper)
        return StepResult(q_next, m, m_plus, m_minus, choice)
