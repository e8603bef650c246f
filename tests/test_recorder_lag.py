"""The recorder's receive-to-write lag histogram (services/recorder/service.py): bins, percentiles, bounds."""

from __future__ import annotations

import pytest

from services.recorder.service import LAG_BIN_NS, LAG_BINS, LagHistogram

MS = 1_000_000


def test_percentiles_are_upper_bin_edges_capped_by_the_max():
    h = LagHistogram()
    assert h.percentiles_ms() == {}
    h.add(100 * MS, [100 * MS - k * MS // 10 for k in range(100)])  # lags 0.0 .. 9.9 ms, one each
    p = h.percentiles_ms()
    assert p["max"] == pytest.approx(9.9)
    assert p["p50"] == pytest.approx(5.0)  # the 50th lag (4.9 ms) lies in the bin up to 5.0 ms
    assert p["p99"] == pytest.approx(9.9)  # the bin's edge (10.0) capped by the largest lag


def test_lags_past_the_last_bin_or_below_zero_are_counted_not_lost():
    h = LagHistogram()
    h.add(0, [LAG_BIN_NS])  # received after it was written: the wall clock stepped back
    h.add(LAG_BINS * LAG_BIN_NS * 3, [0])  # 30 s, past the last bin
    assert h.counts[0] == 1 and h.counts[LAG_BINS] == 1 and sum(h.counts) == 2
    assert h.percentiles_ms()["max"] == pytest.approx(LAG_BINS * LAG_BIN_NS * 3 / 1e6)
