"""The blocks of a cell's q that the IK solves apart: arms that share joints (a robot's arms on one mobile base)
are one block, every other arm is a block of its own.

A block is a contiguous range of q; its arms' tool Jacobians are zero on the block's columns outside their own
chain (a YuMi's right arm on the left arm's joints), so per-arm quantities computed over the block's range (m,
its gradient) are the arm's own. On a cell without shared joints every block is one arm, in the arms' order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, eq=False)
class Blocks:
    arm_block: np.ndarray  # (A,) each arm's block
    start: np.ndarray  # (B,) first joint of each block in q
    stop: np.ndarray  # (B,) one past its last
    of: np.ndarray  # (nq,) each joint's block
    arm_ptr: np.ndarray  # (B + 1,) block b's arms are arms[arm_ptr[b]:arm_ptr[b + 1]]
    arms: np.ndarray  # (A,) arm indices, grouped by block, in the arms' order within each
    slot: np.ndarray  # (A,) the arm's place within its block (0 for the first)
    first: np.ndarray  # (B,) each block's first arm
    columns: tuple[np.ndarray, ...]  # each arm's own joints (its chain) in q, within its block

    @classmethod
    def of_arms(cls, q_idx: list[np.ndarray], nq: int) -> Blocks:
        """From each arm's joints (its chain's indices in q). Raises ValueError where a block is not a contiguous
        range of q or a joint of the cell belongs to no arm."""
        A = len(q_idx)
        root = list(range(A))

        def find(i: int) -> int:
            while root[i] != i:
                i = root[i]
            return i

        owner: dict[int, int] = {}
        for i, idx in enumerate(q_idx):
            for j in idx.tolist():
                if j in owner:
                    root[find(i)] = find(owner[j])
                else:
                    owner[j] = i
        if sorted(owner) != list(range(nq)):
            raise ValueError("every joint of the cell must belong to an arm")
        groups: dict[int, list[int]] = {}
        for i in range(A):
            groups.setdefault(find(i), []).append(i)
        ordered = sorted(groups.values(), key=lambda g: min(int(q_idx[i].min()) for i in g))
        start, stop = np.empty(len(ordered), dtype=np.int64), np.empty(len(ordered), dtype=np.int64)
        arm_block, slot = np.empty(A, dtype=np.int64), np.empty(A, dtype=np.int64)
        of = np.empty(nq, dtype=np.int64)
        for b, g in enumerate(ordered):
            joints = np.unique(np.concatenate([q_idx[i] for i in g]))
            if not np.array_equal(joints, np.arange(joints[0], joints[-1] + 1)):
                raise ValueError(f"the joints of arms {g} (one block: they share joints) are not contiguous in q")
            start[b], stop[b] = joints[0], joints[-1] + 1
            of[start[b] : stop[b]] = b
            for k, i in enumerate(g):
                arm_block[i], slot[i] = b, k
        arms = np.array([i for g in ordered for i in g], dtype=np.int64)
        ptr = np.concatenate([[0], np.cumsum([len(g) for g in ordered])]).astype(np.int64)
        first = np.array([g[0] for g in ordered], dtype=np.int64)
        return cls(arm_block, start, stop, of, ptr, arms, slot, first, tuple(np.asarray(i) for i in q_idx))

    @property
    def n(self) -> int:
        return len(self.start)

    @property
    def coupled(self) -> bool:
        """Some block holds more than one arm."""
        return self.n < len(self.arm_block)

    @property
    def max_arms(self) -> int:
        return int(np.max(np.diff(self.arm_ptr)))

    @property
    def arm_start(self) -> np.ndarray:
        """(A,) each arm's block's first joint: the range per-arm kernels run over."""
        return self.start[self.arm_block]

    @property
    def arm_stop(self) -> np.ndarray:
        return self.stop[self.arm_block]

    def any(self, x: np.ndarray) -> np.ndarray:
        """(B,) per block: any of its arms' ``x`` (A,) set."""
        if not self.coupled:
            return x.astype(bool)
        out = np.zeros(self.n, dtype=bool)
        np.logical_or.at(out, self.arm_block, x)
        return out

    def all(self, x: np.ndarray) -> np.ndarray:
        """(B,) per block: all of its arms' ``x`` (A,) set."""
        return ~self.any(~np.asarray(x, dtype=bool))

    def sum(self, x: np.ndarray) -> np.ndarray:
        """(B,) per block: its arms' ``x`` (A,) summed (``x`` itself on a cell of one arm a block)."""
        if not self.coupled:
            return x
        return np.bincount(self.arm_block, weights=x, minlength=self.n)
