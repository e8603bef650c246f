"""When the planner may step the next target: at most ``rate_hz`` steps a second on average, with a burst of
``burst`` steps at once (a token bucket, one token a step, refilled at ``rate_hz``).

The cap is for 1 kHz input (services/planner/service.py, ``max_step_rate_hz``): stepped on every target the
pipeline saturated the two cores. A fixed least spacing between steps (1/rate) did that, but also held back a
144 Hz stream whose targets came bunched: two targets 1 ms apart (a bridge or a sender late by a frame, then on
time) are 6.9 ms apart on average, well under the cap, yet the second one waited 3 ms for its step, and one more
coming meanwhile replaced it (the latency bench's 144 Hz phase: 34-157 of ~600 targets skipped). A bucket of two
steps passes such a pair at once and still holds a sustained 1 kHz stream to ``rate_hz`` steps a second.
"""

from __future__ import annotations

BURST = 2.0


class StepRate:
    """``wait_s(now)`` before a step (0: at once), ``took(now)`` as it begins; one monotonic clock [ns]."""

    def __init__(self, rate_hz: float | None, burst: float = BURST):
        if rate_hz is not None and not rate_hz > 0:
            raise ValueError(f"the step rate must be positive, got {rate_hz}")
        if not burst >= 1:
            raise ValueError(f"the burst must be at least one step, got {burst}")
        self.rate_hz, self.burst = rate_hz, burst
        self.tokens = burst
        self._last_ns: int | None = None

    def _refill(self, now_ns: int) -> None:
        if self._last_ns is not None and self.rate_hz is not None:
            self.tokens = min(self.burst, self.tokens + max(now_ns - self._last_ns, 0) * 1e-9 * self.rate_hz)
        self._last_ns = now_ns if self._last_ns is None else max(self._last_ns, now_ns)

    def wait_s(self, now_ns: int) -> float:
        """Seconds until a step may begin."""
        if self.rate_hz is None:
            return 0.0
        self._refill(now_ns)
        return 0.0 if self.tokens >= 1.0 else (1.0 - self.tokens) / self.rate_hz

    def took(self, now_ns: int) -> None:
        """A step begins: it takes a token (a step that did not wait for it leaves the bucket short, and the next
        one waits the longer)."""
        if self.rate_hz is None:
            return
        self._refill(now_ns)
        self.tokens -= 1.0
