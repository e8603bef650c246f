"""When the planner's serving loop sends a catch-up command (the arms lag its solution and no target comes).

A catch-up is due a period after the last command, and, while targets come, not before ``CATCH_UP_GRACE`` periods
after the last target's step: a stream at the catch-up rate itself (a 144 Hz headset) has jitter, and a catch-up
fired because a target came a little late took the step lock the moment that target arrived, which then waited
behind it, and added a command nobody needed. In the latency bench's 144 Hz phase 169 catch-ups went out beside
589 steps (29% more commands for the router, the recorder, the simulator) before this rule.
"""

from __future__ import annotations

# A target later than this many catch-up periods after the last one means the stream paused.
CATCH_UP_GRACE = 1.5


def catch_up_in(
    now_ns: int, last_command_ns: int | None, last_target_ns: int | None, period_s: float, grace: float = CATCH_UP_GRACE
) -> float:
    """Seconds until a catch-up command is due (0 or less: due now), all on one monotonic clock. No command yet
    (a start): due now."""
    if last_command_ns is None:
        return 0.0
    due_ns = last_command_ns + period_s * 1e9
    if last_target_ns is not None:
        due_ns = max(due_ns, last_target_ns + grace * period_s * 1e9)
    return (due_ns - now_ns) * 1e-9
