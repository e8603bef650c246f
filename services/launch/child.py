"""One child process of the pipeline: started in its own session with its output in a file, read back line by
line for the console, stopped with SIGINT and, failing that, killed."""

from __future__ import annotations

import contextlib
import ctypes
import json
import os
import select
import shlex
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _parent_death_signal() -> Callable[[], None] | None:
    """A preexec function that has Linux send the child SIGTERM when the launcher dies (even by SIGKILL), so a
    killed launcher leaves no services behind on the bus; None where prctl is not available."""
    if not sys.platform.startswith("linux"):
        return None
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl  # looked up here: the child only makes the call
    except (OSError, AttributeError):
        return None
    pr_set_pdeathsig = 1

    def preexec() -> None:
        prctl(pr_set_pdeathsig, int(signal.SIGTERM), 0, 0, 0)

    return preexec


_PREEXEC = _parent_death_signal()


def child_env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = dict(os.environ)
    env.update(extra or {})
    env["PYTHONUNBUFFERED"] = "1"  # the log files show what happened up to the moment something died
    # The services import from the repository root, also when the launcher runs from elsewhere.
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO), env.get("PYTHONPATH", "")) if p)
    return env


class Child:
    """One service process, its output going to ``log_path`` (stdout and stderr together)."""

    def __init__(self, name: str, argv: list[str], log_path: Path, env: dict[str, str] | None = None):
        self.name = name
        self.argv = argv
        self.log_path = log_path
        self.env = env or {}
        self.proc: subprocess.Popen | None = None
        self.stopped_by_us = False
        self.outcome: str | None = None
        self._offset = 0
        self._partial = ""
        self._header_at = 0  # where this process's command line starts in the file

    def start(self, append: bool = False, standby: Standby | None = None) -> Child:
        """Start the process; ``append`` keeps what an earlier process of this name wrote to the file. A
        ``standby`` that fits the command line becomes the process (else it is left as it is)."""
        with open(self.log_path, "ab" if append else "wb") as out:
            self._header_at = self._offset = out.tell()
            out.write(f"$ {shlex.join(self.argv)}\n".encode())
            out.flush()
            if standby is not None and standby.fits(self.argv, self.env):
                self.proc = standby.hand(self.argv, self.log_path)
                if self.proc is not None:
                    return self
            # Its own session: a Ctrl-C in the terminal reaches only the launcher, which then stops the services
            # in order (recorder last) instead of the terminal stopping all of them at once.
            self.proc = subprocess.Popen(
                self.argv,
                stdin=subprocess.DEVNULL,
                stdout=out,
                stderr=subprocess.STDOUT,
                env=child_env(self.env),
                start_new_session=True,
                preexec_fn=_PREEXEC,
            )
        return self

    @property
    def returncode(self) -> int | None:
        return None if self.proc is None else self.proc.poll()

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def new_lines(self) -> list[str]:
        """Complete lines written since the last call."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(self._offset)
                data = f.read()
        except OSError:
            return []
        self._offset += len(data)
        text = self._partial + data.decode("utf-8", errors="replace")
        lines = text.split("\n")
        self._partial = lines.pop()
        return [ln.rstrip("\r") for ln in lines]

    def tail(self, n: int = 15) -> list[str]:
        """The last lines this process wrote (not an earlier one of the same name), without its command line."""
        try:
            with open(self.log_path, "rb") as f:
                f.seek(self._header_at)
                lines = f.read().decode("utf-8", errors="replace").splitlines()
        except OSError:
            return []
        return lines[1:][-n:]

    def stop(self, timeout_s: float, force: threading.Event) -> str:
        """SIGINT, then wait up to ``timeout_s`` (or until ``force``), then SIGKILL. Returns what happened."""
        if self.proc is None:
            return "not started"
        if self.proc.poll() is not None:
            return self.outcome or f"exited {self.proc.returncode}"
        self.stopped_by_us = True
        self.proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline and not force.is_set():
            try:
                self.proc.wait(timeout=0.05)
                break
            except subprocess.TimeoutExpired:
                pass
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait()
            self.outcome = f"killed (no exit {timeout_s:g} s after SIGINT)" if not force.is_set() else "killed"
        else:
            self.outcome = f"exited {self.proc.returncode}"
        return self.outcome


STANDBY_MODULE = "services.runtime.standby"


class Standby:
    """A process waiting to become a service (services/runtime/standby.py): started with the service's command
    line for its warm-up, handed the (possibly different) command line of the run it is to be."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str] | None = None):
        if not self.usable_for(argv):
            raise ValueError(f"not a python -m command line: {argv}")
        self.name = name
        self.python, self.module = argv[0], argv[2]
        self.env = dict(env or {})
        self.ready = False
        self.handed = False  # became its service
        # what it says before it is handed (a failed import: why it died); its service's output goes to its log
        self._errors = tempfile.TemporaryFile()  # noqa: SIM115 (read by error() for its whole life)
        self.proc: subprocess.Popen | None = subprocess.Popen(
            [self.python, "-m", STANDBY_MODULE, self.module, *argv[3:]],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self._errors,
            env=child_env(self.env),
            start_new_session=True,
            preexec_fn=_PREEXEC,
        )

    @staticmethod
    def usable_for(argv: list[str]) -> bool:
        return len(argv) >= 3 and argv[1] == "-m"

    @property
    def running(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def check_ready(self) -> bool:
        """Whether its warm-up is done (it said ``ready``); never blocks. One that died before that never is
        (``running`` turns False; ``error`` says why)."""
        if not self.ready and self.running:
            assert self.proc is not None and self.proc.stdout is not None
            if select.select([self.proc.stdout], [], [], 0)[0]:
                self.ready = b"ready" in os.read(self.proc.stdout.fileno(), 4096)
        return self.ready

    def error(self) -> str:
        """The last line it wrote to stderr before it was handed (empty if none)."""
        self._errors.seek(0)
        lines = self._errors.read()[-4096:].decode(errors="replace").strip().splitlines()
        return lines[-1] if lines else ""

    def fits(self, argv: list[str], env: dict[str, str] | None) -> bool:
        return (
            self.running
            and self.usable_for(argv)
            and (argv[0], argv[2]) == (self.python, self.module)
            and dict(env or {}) == self.env
        )

    def hand(self, argv: list[str], log_path: Path) -> subprocess.Popen | None:
        """Have it run ``argv``'s options with its output appended to ``log_path``; its process, or None if it
        could not be told (it died meanwhile)."""
        proc, self.proc = self.proc, None
        if proc is None or proc.stdin is None:
            return None
        try:
            proc.stdin.write((json.dumps({"argv": argv[3:], "log": str(log_path)}) + "\n").encode())
            proc.stdin.close()
        except OSError:
            proc.kill()
            proc.wait()
            return None
        finally:
            if proc.stdout is not None:
                proc.stdout.close()
        self.handed = True
        return proc

    def close(self, timeout_s: float = 2.0) -> None:
        """End it unused: end of input, which it exits on; killed if it does not."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        for pipe in (proc.stdin, proc.stdout):
            if pipe is not None:
                with contextlib.suppress(OSError):
                    pipe.close()
        try:  # one that is still warming up reads its end of input only later: not worth waiting for
            proc.wait(timeout=timeout_s if self.ready else 0.05)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
