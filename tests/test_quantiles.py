"""The report's bounded-memory statistics: the log-bucketed histogram's percentiles within their stated relative
error, the capped samples exact below the cap, and the plots' min/max envelope keeping every peak."""

import numpy as np
import pytest

from analysis import metrics
from analysis.decimate import MinMaxDecimator
from analysis.quantiles import REL_ERR, LogHistogram, Samples


def _heavy_tailed(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.exp(rng.normal(0.0, 3.0, n))  # spans ~26 decades, as jerk does with an IK branch jump
    x[rng.integers(0, n, n // 50)] = 0.0
    return x


@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_histogram_percentiles_are_within_the_relative_error_of_numpys(sign):
    x = sign * _heavy_tailed(200_000)
    h = LogHistogram()
    for block in np.array_split(x, 7):
        h.add(block)
    assert h.count == x.size
    for q in (0.0, 1.0, 10.0, 50.0, 90.0, 99.0, 99.9, 100.0):
        exact = float(np.percentile(x, q))
        assert abs(h.percentile(q) - exact) <= REL_ERR * abs(exact) * (1 + 1e-9), q
    # a few hundred buckets, not a sample each
    assert h._pos.counts.size + h._neg.counts.size < 50_000


def test_samples_answer_as_numpy_below_the_cap_and_stream_past_it():
    x = _heavy_tailed(50_000, seed=1)
    below = Samples(cap=x.size)
    past = Samples(cap=4096)
    for block in np.array_split(x, 13):
        below.add(block)
        past.add(block)
    assert below.exact and below.distribution() == metrics.distribution(x)
    assert below.mean_std_min() == metrics.mean_std_min(x) and below.median() == float(np.median(x))
    assert not past.exact and past._kept is None
    d, want = past.distribution(), metrics.distribution(x)
    for k in ("mean", "std"):
        assert d[k] == pytest.approx(want[k], rel=1e-12)
    assert d["max"] == want["max"]
    for k in ("p50", "p99"):
        assert abs(d[k] - want[k]) <= REL_ERR * want[k] * (1 + 1e-9)
    assert past.total() == pytest.approx(float(x.sum()), rel=1e-14)
    assert past.mean_std_min()["min"] == 0.0


def test_samples_with_a_nan_past_the_cap_give_nan_as_numpy_would():
    s = Samples(cap=10)
    s.add(np.arange(20.0))
    s.add(np.array([np.nan]))
    d = s.distribution()
    assert all(np.isnan(v) for v in d.values())


def test_the_envelope_keeps_every_peak_in_a_fixed_number_of_buckets():
    rng = np.random.default_rng(2)
    n = 100_003
    values = rng.normal(size=(n, 2))
    values[31_337, 0], values[77_001, 1] = 50.0, -40.0  # one-frame spikes
    steps = np.arange(n) + 10
    env = MinMaxDecimator(2, buckets=256)
    for lo in range(0, n, 4_999):
        env.add(steps[lo : lo + 4_999], values[lo : lo + 4_999])
    s, v = env.result()
    assert len(s) <= 2 * 2 * 256 + 2 * env.size  # buckets, each twice, plus the partial one
    assert v[:, 0].max() == 50.0 and v[:, 1].min() == -40.0
    assert v.max(axis=0).tolist() == values.max(axis=0).tolist()
    assert v.min(axis=0).tolist() == values.min(axis=0).tolist()
    assert s[0] == 10 and s[-1] == n + 9 and np.all(np.diff(s) >= 0)
