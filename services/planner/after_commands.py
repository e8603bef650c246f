"""What a planner step publishes besides its commands (the handle targets and the diagnostics), sent a moment
after them from a thread of its own.

Why: on the 2-core bench machine a step's commands go out while the router fans them out to the simulator, the
recorder and the robots' side, all waking at once; building and putting the step's other messages (a handle
target per arm and the diagnostics, none of which a robot waits for) on the step's own thread right then kept a
core from that hand-over. Sent
``delay_s`` later instead, the commands reach their subscribers first (docs/results.md, "Latency, sixteenth
session"). The messages are built from values the step took, so what they say is the step's, whenever they go.

Order is kept (one thread, first in, first out), nothing is dropped, and ``close`` sends what is still waiting
before the caller closes its bus session. What a send raises is kept for the serving loop to raise.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable

_STOP = object()


class AfterCommands:
    """``submit(send)``: ``send()`` runs ``delay_s`` after the call, on this object's thread (``delay_s`` 0:
    at once, on the caller's thread, as if there were no such object)."""

    def __init__(self, delay_s: float, name: str = "planner-after-commands"):
        if not delay_s >= 0:
            raise ValueError(f"delay_s must be >= 0, got {delay_s}")
        self.delay_s = delay_s
        self.failure: BaseException | None = None
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread: threading.Thread | None = None
        if delay_s > 0:
            self._thread = threading.Thread(target=self._run, name=name, daemon=True)
            self._thread.start()

    def submit(self, send: Callable[[], None]) -> None:
        if self._thread is None:
            send()
        else:
            self._queue.put((time.monotonic() + self.delay_s, send))

    def _run(self) -> None:
        while True:
            item = self._queue.get()
            if item is _STOP:
                return
            due, send = item
            wait = due - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self._send(send)

    def _send(self, send: Callable[[], None]) -> None:
        if self.failure is not None:
            return  # the first failure stops the service; later sends would only repeat it
        try:
            send()
        except BaseException as exc:
            self.failure = exc

    def close(self, timeout_s: float = 5.0) -> None:
        """Send what is waiting (each at most ``delay_s`` later than submitted), then stop the thread."""
        thread, self._thread = self._thread, None
        if thread is None:
            return
        self._queue.put(_STOP)
        thread.join(timeout_s)
