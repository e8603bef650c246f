"""A long series as a min/max envelope of at most ``2 * buckets`` buckets, built as the frames stream by.

Buckets hold ``size`` consecutive frames; when there are twice ``buckets`` of them, neighbours merge and the
size doubles, so the envelope's memory is fixed whatever the length. A plot of it draws each bucket as its
minimum and its maximum: a spike of one frame stays in the figure at its full height."""

from __future__ import annotations

import numpy as np

BUCKETS = 2048


class MinMaxDecimator:
    def __init__(self, columns: int, buckets: int = BUCKETS):
        self.columns, self.buckets = columns, buckets
        self.size = 1
        self._lo = np.zeros(0, np.int64)  # first step of each full bucket
        self._hi = np.zeros(0, np.int64)
        self._min = np.zeros((0, columns))
        self._max = np.zeros((0, columns))
        self._part_steps = np.zeros(0, np.int64)  # frames of the bucket being filled
        self._part = np.zeros((0, columns))

    def add(self, steps: np.ndarray, values: np.ndarray) -> None:
        steps = np.concatenate([self._part_steps, np.asarray(steps, np.int64)])
        values = np.concatenate([self._part, np.asarray(values, float).reshape(-1, self.columns)])
        full = len(steps) // self.size * self.size
        if full:
            v = values[:full].reshape(-1, self.size, self.columns)
            s = steps[:full].reshape(-1, self.size)
            self._lo = np.concatenate([self._lo, s[:, 0]])
            self._hi = np.concatenate([self._hi, s[:, -1]])
            self._min = np.concatenate([self._min, v.min(axis=1)])
            self._max = np.concatenate([self._max, v.max(axis=1)])
        self._part_steps, self._part = steps[full:], values[full:]
        while len(self._lo) >= 2 * self.buckets:
            self._merge()

    def _merge(self) -> None:
        """Neighbours merge; an odd bucket left at the end stays as it is (an envelope's buckets need not be of
        one size)."""
        even = len(self._lo) // 2 * 2
        rest = slice(even, None)
        self._lo = np.concatenate([self._lo[:even:2], self._lo[rest]])
        self._hi = np.concatenate([self._hi[1:even:2], self._hi[rest]])
        self._min = np.concatenate([np.minimum(self._min[:even:2], self._min[1:even:2]), self._min[rest]])
        self._max = np.concatenate([np.maximum(self._max[:even:2], self._max[1:even:2]), self._max[rest]])
        self.size *= 2

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        """(steps (2n,), values (2n, columns)): per bucket its first step with its minima, then its last step
        with its maxima; the partial bucket's frames as they are."""
        n = len(self._lo)
        steps = np.empty(2 * n, np.int64)
        steps[0::2], steps[1::2] = self._lo, self._hi
        values = np.empty((2 * n, self.columns))
        values[0::2], values[1::2] = self._min, self._max
        return np.concatenate([steps, self._part_steps]), np.concatenate([values, self._part])
