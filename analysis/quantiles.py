"""Statistics of a metric's samples in memory bounded by a cap, not by the log's length.

:class:`Samples` keeps every sample up to ``cap`` of them and then answers exactly as the in-memory report does
(the same numpy calls on the same array: the report of a log under the cap is byte-identical). Past the cap it
folds what it kept into streaming state and keeps no sample: count, mean and standard deviation by Chan et al.'s
pairwise update, min, max and sum exact (up to float rounding of the order of summation), and the percentiles
from :class:`LogHistogram`, whose value at any rank is within a relative ``REL_ERR`` of the true sample's.

Why not a library sketch: the ones installable here (ddsketch) add one value per Python call, which on an hour's
~20 M samples would cost more than the report's whole time budget; this histogram is DDSketch's log mapping
(Masson, Rim, Lee 2019) added a numpy block at a time.
"""

from __future__ import annotations

import math

import numpy as np

from . import metrics

REL_ERR = 0.001  # the histogram's relative error bound on any percentile
SAMPLE_CAP = 1 << 17  # samples kept per metric: the paper's logs (<= 12.9 k frames, 8 arms) stay under it


class LogHistogram:
    """Counts of samples in buckets (gamma^(i-1), gamma^i], gamma = (1 + a) / (1 - a), mirrored for negative
    values, zeros apart: the bucket's representative 2 gamma^i / (gamma + 1) is within a relative ``a`` of every
    value in it. Its size is the number of occupied octaves (about 350 buckets per factor 2 at a = 0.1 %)."""

    def __init__(self, rel_err: float = REL_ERR):
        if not 0.0 < rel_err < 1.0:
            raise ValueError(f"relative error {rel_err!r} must be in (0, 1)")
        self.rel_err = rel_err
        self.gamma = (1.0 + rel_err) / (1.0 - rel_err)
        self._log_gamma = math.log(self.gamma)
        self.zeros = 0
        self._pos = _Store()
        self._neg = _Store()

    @property
    def count(self) -> int:
        return self.zeros + self._pos.count + self._neg.count

    def add(self, x: np.ndarray) -> None:
        """Finite values only (the caller tracks non-finite ones)."""
        x = np.asarray(x, dtype=float).ravel()
        self.zeros += int(np.count_nonzero(x == 0.0))
        for store, v in ((self._pos, x[x > 0.0]), (self._neg, -x[x < 0.0])):
            if v.size:
                store.add(np.ceil(np.log(v) / self._log_gamma).astype(np.int64))

    def value_at_rank(self, rank: int) -> float:
        """An estimate of the ``rank``-th smallest sample (0-based), within ``rel_err`` of it."""
        if not 0 <= rank < self.count:
            raise IndexError(f"rank {rank} of {self.count} samples")
        n_neg = self._neg.count
        if rank < n_neg:  # negatives: the largest magnitude first
            return -self._value(self._neg.index_at(n_neg - 1 - rank))
        rank -= n_neg
        if rank < self.zeros:
            return 0.0
        return self._value(self._pos.index_at(rank - self.zeros))

    def percentile(self, q: float) -> float:
        """np.percentile's linear interpolation between the estimated order statistics around rank (n-1) q/100:
        a weighted mean of two estimates each within rel_err, so itself within rel_err of the exact percentile
        (for samples of one sign, which every metric here is)."""
        n = self.count
        h = (n - 1) * q / 100.0
        lo = math.floor(h)
        hi = min(lo + 1, n - 1)
        v_lo, v_hi = self.value_at_rank(lo), self.value_at_rank(hi)
        return v_lo + (v_hi - v_lo) * (h - lo)

    def _value(self, i: int) -> float:
        return 2.0 * math.exp(i * self._log_gamma) / (self.gamma + 1.0)


class _Store:
    """Dense counts over the occupied bucket indices."""

    def __init__(self) -> None:
        self.lo = 0
        self.counts = np.zeros(0, dtype=np.int64)
        self.count = 0

    def add(self, idx: np.ndarray) -> None:
        lo, hi = int(idx.min()), int(idx.max())
        if self.counts.size == 0:
            self.lo, self.counts = lo, np.zeros(hi - lo + 1, dtype=np.int64)
        elif lo < self.lo or hi >= self.lo + self.counts.size:
            new_lo = min(lo, self.lo)
            grown = np.zeros(max(hi, self.lo + self.counts.size - 1) - new_lo + 1, dtype=np.int64)
            grown[self.lo - new_lo : self.lo - new_lo + self.counts.size] = self.counts
            self.lo, self.counts = new_lo, grown
        self.counts += np.bincount(idx - self.lo, minlength=self.counts.size)
        self.count += idx.size

    def index_at(self, rank: int) -> int:
        return self.lo + int(np.searchsorted(np.cumsum(self.counts), rank, side="right"))


class Samples:
    """One metric's samples, added a block at a time in frame order (each block raveled as the in-memory
    report ravels its (frames, arms) array)."""

    def __init__(self, cap: int = SAMPLE_CAP, rel_err: float = REL_ERR):
        self.cap = cap
        self._kept: list[np.ndarray] | None = []
        self.count = 0
        self._mean = 0.0
        self._m2 = 0.0
        self._sum = 0.0
        self._sum_c = 0.0  # Neumaier's compensation
        self._min = math.inf
        self._max = -math.inf
        self._nonfinite = False
        self.hist = LogHistogram(rel_err)

    @property
    def exact(self) -> bool:
        return self._kept is not None

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=float).ravel()
        if x.size == 0:
            return
        self.count += x.size
        if self._kept is not None:
            self._kept.append(x.copy())
            if self.count <= self.cap:
                return
            x, self._kept = np.concatenate(self._kept), None  # past the cap: fold what was kept, keep no more
        self._fold(x)

    def _fold(self, x: np.ndarray) -> None:
        finite = np.isfinite(x)
        if not finite.all():
            self._nonfinite = True
            x = x[finite]
        if x.size == 0:
            return
        n_a, n_b = self.count - x.size, x.size  # count already includes the block
        mean_b = float(x.mean())
        m2_b = float(np.square(x - mean_b).sum())
        delta = mean_b - self._mean
        n = n_a + n_b
        self._mean += delta * n_b / n
        self._m2 += m2_b + delta * delta * n_a * n_b / n
        s = float(x.sum())
        t = self._sum + s
        self._sum_c += (self._sum - t) + s if abs(self._sum) >= abs(s) else (s - t) + self._sum
        self._sum = t
        self._min = min(self._min, float(x.min()))
        self._max = max(self._max, float(x.max()))
        self.hist.add(x)

    def _all(self) -> np.ndarray:
        assert self._kept is not None
        return np.concatenate(self._kept) if self._kept else np.zeros(0)

    def _streamed(self, value: float) -> float:
        return float("nan") if self._nonfinite or self.count == 0 else value

    def mean_std(self) -> dict[str, float]:
        if self.exact:
            return metrics.mean_std(self._all())
        return {"mean": self._streamed(self._mean), "std": self._streamed(math.sqrt(self._m2 / self.count))}

    def distribution(self) -> dict[str, float]:
        if self.exact:
            return metrics.distribution(self._all())
        return self.mean_std() | {
            "p50": self._streamed(self._clamped(50.0)),
            "p99": self._streamed(self._clamped(99.0)),
            "max": self._streamed(self._max),
        }

    def mean_std_min(self) -> dict[str, float]:
        if self.exact:
            return metrics.mean_std_min(self._all())
        return self.mean_std() | {"min": self._streamed(self._min)}

    def median(self) -> float:
        if self.exact:
            x = self._all()
            return float(np.median(x)) if x.size else float("nan")
        return self._streamed(self._clamped(50.0))

    def frame_time_ms(self) -> dict[str, float]:
        """metrics.frame_time_stats_ms of samples added in µs."""
        if self.exact:
            return metrics.frame_time_stats_ms(self._all())
        return {k: v / 1000.0 for k, v in self.distribution().items() if k in ("mean", "p50", "p99")}

    def total(self) -> float:
        if self.exact:
            return float(self._all().sum())
        return self._streamed(self._sum + self._sum_c)

    def _clamped(self, q: float) -> float:
        if self.hist.count == 0:
            return float("nan")
        return min(self._max, max(self._min, self.hist.percentile(q)))
