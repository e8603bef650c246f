"""When the planner's serving loop sends a catch-up command (services/planner/catch_up.py): no clock, no bus."""

from __future__ import annotations

import pytest

from services.planner.catch_up import CATCH_UP_GRACE, catch_up_in

PERIOD = 1.0 / 144
MS = 1_000_000


def test_a_start_catches_up_at_once():
    assert catch_up_in(5 * MS, None, None, PERIOD) == 0.0


def test_without_targets_catch_ups_come_a_period_apart():
    assert catch_up_in(0, 0, None, PERIOD) == pytest.approx(PERIOD)
    assert catch_up_in(int(PERIOD * 1e9) + 1, 0, None, PERIOD) <= 0


def test_a_target_stream_at_the_catch_up_rate_gets_none_between_its_targets():
    """Targets 6.94 ms apart, one 2 ms late: before, the catch-up went out a period after the last command, just
    before that target, and the target waited for it."""
    target = command = 0
    late = int((PERIOD * 1e9) + 2 * MS)
    assert catch_up_in(late - 1, command, target, PERIOD) > 0
    # a pause: due the grace after the last target, then a period after each catch-up
    after = int(CATCH_UP_GRACE * PERIOD * 1e9) + 1
    assert catch_up_in(after, command, target, PERIOD) <= 0
    assert catch_up_in(after, after, target, PERIOD) == pytest.approx(PERIOD)
