"""Run a service until SIGINT/SIGTERM, a duration, or an explicit stop, then let it close cleanly."""

from __future__ import annotations

import argparse
import gc
import logging
import signal
import threading
import time
from collections.abc import Callable
from types import FrameType
from typing import Any, TypeVar

from pydantic import ValidationError

from schemas.ranges import DurationS
from schemas.validation import config_error

from .argtypes import ranged

log = logging.getLogger(__name__)

C = TypeVar("C")

_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM)
# Every record starts with its time stamp: the launcher tells a service's log records from what it prints for the
# operator on purpose (a pairing code, the page's address) by that.
LOG_FORMAT = "%(asctime)s %(name)s %(levelname)s %(message)s"

# what signal.signal() takes and returns: a handler, SIG_DFL/SIG_IGN, or None (installed from C)
SignalHandler = Callable[[int, FrameType | None], Any] | int | None


class Lifecycle:
    """``with Lifecycle(duration_s=...) as life: while life.running: ...`` or ``life.wait()``.

    Signal handlers are installed only when entered on the main thread (Python allows no other), and the previous
    handlers come back on exit, so a service can also run inside a test's thread and be stopped with ``stop()``.

    A signal that comes once a stop is under way sets ``forced``: the launcher kills what is still running then.
    ``on_signal(name, first)`` is told of each signal up to that one (``first``: it started the stop).
    """

    def __init__(self, duration_s: float | None = None, on_signal: Callable[[str, bool], None] | None = None):
        if duration_s is not None and duration_s < 0:
            raise ValueError(f"duration_s must be >= 0 or None, got {duration_s}")
        self.duration_s = duration_s
        self.stop_reason: str | None = None
        self.forced = threading.Event()
        self._announce = on_signal
        self._stop = threading.Event()
        self._deadline: float | None = None
        self._previous: dict[int, SignalHandler] = {}

    def __enter__(self) -> Lifecycle:
        if self.duration_s is not None:
            self._deadline = time.monotonic() + self.duration_s
        if threading.current_thread() is threading.main_thread():
            for sig in _STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()
        self.stop("exit")

    def _on_signal(self, signum: int, _frame: FrameType | None) -> None:
        name = signal.Signals(signum).name
        log.info("received %s, stopping", name)
        first, forced = not self._stop.is_set(), self.forced.is_set()
        if first:
            self.stop(name)
        else:
            self.forced.set()
        if self._announce is not None and not forced:
            self._announce(name, first)

    def stop(self, reason: str = "stop()") -> None:
        if not self._stop.is_set():
            self.stop_reason = reason
            self._stop.set()

    def remaining(self) -> float | None:
        """Seconds left of the duration (None without one)."""
        return None if self._deadline is None else max(0.0, self._deadline - time.monotonic())

    @property
    def running(self) -> bool:
        if self._stop.is_set():
            return False
        if self._deadline is not None and time.monotonic() >= self._deadline:
            self.stop("duration")
            return False
        return True

    def wait(self, timeout: float | None = None) -> bool:
        """Sleep until stopped, the duration ends or ``timeout`` passes; True while the service should go on."""
        remaining = self.remaining()
        if remaining is not None:
            timeout = remaining if timeout is None else min(timeout, remaining)
        self._stop.wait(timeout)
        return self.running


def freeze_heap() -> None:
    """Once a service has built what it serves with (its imports, models, compiled kernels: 45-135k objects),
    collect once and move every object alive to the permanent generation (``gc.freeze``), so the cyclic garbage
    collector never scans them again. Without it a full collection scanned them all every so often while serving
    and held the GIL meanwhile: 67-371 ms in the latency bench (the input bridge read no packet for 371 ms in its
    1 kHz phase). Collections of what is made afterwards stay short; refcounting frees as before."""
    gc.collect()
    gc.freeze()


def add_run_arguments(parser: argparse.ArgumentParser) -> None:
    """The options every service's command line has besides the bus's: how long to run, how much to log."""
    parser.add_argument("--duration", type=ranged(DurationS), default=None, help="stop after this many seconds")
    add_log_level_argument(parser)


def add_log_level_argument(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--log-level", default="INFO")


def config_from_args(parser: argparse.ArgumentParser, build: Callable[[], C]) -> C:
    """``build()``'s configuration, or the command line's usage error: a bad setting is one line naming the field."""
    try:
        return build()
    except ValidationError as exc:
        parser.error(config_error(exc))


def setup_logging(level: str) -> None:
    """Log records as every process of the pipeline writes them (``LOG_FORMAT``)."""
    logging.basicConfig(level=level.upper(), format=LOG_FORMAT)
