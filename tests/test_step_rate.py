"""The planner's step rate (services/planner/step_rate.py): a token bucket, on plain numbers."""

import numpy as np
import pytest

from services.planner.step_rate import StepRate

MS = 1_000_000


def _stepped(rate: StepRate, arrivals_ns) -> tuple[list[int], list[float]]:
    """Each target stepped when it arrives or once its wait is over (the planner's order); step times and waits."""
    times, waits, free_ns = [], [], 0
    for t in arrivals_ns:
        t = max(t, free_ns)
        w = rate.wait_s(t)
        start = t + round(w * 1e9)
        rate.took(start)
        times.append(start)
        waits.append(w)
        free_ns = start + MS // 2  # a step of 0.5 ms
    return times, waits


def test_a_jittery_144_hz_stream_with_bunched_pairs_never_waits():
    rng = np.random.default_rng(7)
    t = np.cumsum(np.full(600, 1e9 / 144)) + rng.uniform(-2, 2, 600) * MS
    t[100::50] = t[99::50][: len(t[100::50])] + 1 * MS  # a target a millisecond after the one before, now and then
    _, waits = _stepped(StepRate(250.0), np.sort(t).astype(int).tolist())
    assert max(waits) == 0.0


def test_a_1_khz_stream_is_held_to_the_rate_after_a_pair():
    times, waits = _stepped(StepRate(250.0), [k * MS for k in range(1000)])
    assert waits[0] == waits[1] == 0.0 and waits[2] > 0
    span_s = (times[-1] - times[1]) / 1e9
    assert (len(times) - 2) / span_s == pytest.approx(250.0, rel=0.01)


def test_no_rate_never_waits_and_a_bad_rate_or_burst_is_refused():
    r = StepRate(None)
    assert all(r.wait_s(k) == 0.0 for k in range(10))
    for bad in (0.0, -1.0):
        with pytest.raises(ValueError):
            StepRate(bad)
    with pytest.raises(ValueError):
        StepRate(250.0, burst=0.5)
