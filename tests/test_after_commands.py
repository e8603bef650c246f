"""services/planner/after_commands.py alone: order kept, nothing lost at close, a failure kept for the caller."""

from __future__ import annotations

import threading

import pytest

from services.planner.after_commands import AfterCommands


def test_sends_in_order_on_its_own_thread_and_close_sends_what_waits():
    after = AfterCommands(0.005)
    sent: list[tuple[int, str]] = []
    for k in range(50):
        after.submit(lambda k=k: sent.append((k, threading.current_thread().name)))
    after.close()  # most of the 50 still wait for their delay when it is called
    assert [k for k, _ in sent] == list(range(50))
    assert {name for _, name in sent} == {"planner-after-commands"}
    assert after.failure is None


def test_no_delay_sends_at_once_on_the_callers_thread():
    after = AfterCommands(0.0)
    sent: list[str] = []
    after.submit(lambda: sent.append(threading.current_thread().name))
    assert sent == [threading.current_thread().name]
    after.close()


def test_a_failing_send_is_kept_and_stops_the_later_ones():
    after = AfterCommands(0.001)
    sent: list[int] = []

    def fail() -> None:
        raise RuntimeError("the session is closed")

    after.submit(lambda: sent.append(1))
    after.submit(fail)
    after.submit(lambda: sent.append(3))
    after.close()
    assert sent == [1] and isinstance(after.failure, RuntimeError) and "closed" in str(after.failure)


@pytest.mark.parametrize("delay", [-0.001, float("nan")])
def test_refuses_a_delay_that_is_not_a_time(delay):
    with pytest.raises(ValueError, match="delay_s"):
        AfterCommands(delay)
