"""The processes of one run, watched: health tokens from the bus, exits, and their output echoed to the console;
a service that dies is started again (``restarts.py`` says when) while the others keep running."""

from __future__ import annotations

import re
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path

import zenoh

from schemas.messages import BridgeDiagnostics, JointCommand, PlannerStatus
from services.runtime.bus import BusConfig, HealthWatch, TypedSubscriber, health_key, open_session
from services.runtime.lifecycle import Lifecycle

from .argv import HEADSET
from .child import Child, Standby
from .config import LaunchError
from .progress import Progress
from .restarts import Restart, RestartBook, RestartPolicy

# The command line and environment of a restarted service: (name, its restart number) -> (argv, env).
RestartArgv = Callable[[str, int], tuple[list[str], dict[str, str] | None]]

# Output lines of a child worth showing on the console by default: Python logging's levels, zenoh's (Rust)
# levels, tracebacks and the services' "error:" exits.
_NOTEWORTHY = re.compile(r"\b(WARN|WARNING|ERROR|CRITICAL|FATAL)\b|^Traceback|: error:|Error: ")
# Output of a child that is not a log record (no leading timestamp) is what it prints for the operator on
# purpose, e.g. the input bridge's pairing code and page address: shown too.
_LOG_RECORD = re.compile(r"^\d{4}-\d\d-\d\d[ T]\d\d:\d\d")
_ANNOUNCING = ("input_bridge",)
# A service's standby that died on its own this many times is not started again (its restarts start cold).
STANDBY_FAILURES = 2


def _worth_echoing(service: str, line: str) -> bool:
    if _NOTEWORTHY.search(line):
        return True
    return (
        service in _ANNOUNCING and bool(line.strip()) and not _LOG_RECORD.match(line) and not line.startswith("$ ")
    )  # the command line the launcher wrote first


class Supervisor:
    """The processes of one run: started in order, watched (health tokens, exits, output), stopped in reverse.

    The launcher joins the bus itself only to watch: a peer that connects to the rendezvous and never listens
    on it, so the recorder, started first, is the one holding the rendezvous endpoint.
    """

    def __init__(
        self,
        cell: str,
        run_dir: Path,
        bus: BusConfig,
        echo: str = "warnings",
        say: Callable[[str], None] | None = None,
        policy: RestartPolicy | None = None,
        restartable: tuple[str, ...] = (),
        restart_argv: RestartArgv | None = None,
        back_timeout_s: float = 60.0,
        standby: bool = True,
    ):
        self.cell = cell
        self.run_dir = run_dir
        self.bus = bus
        self.echo_mode = echo
        self.say = say or (lambda text: print(f"launch: {text}", flush=True))
        self.children: dict[str, Child] = {}
        self.ever_up: set[str] = set()  # services whose health token was seen
        self.session: zenoh.Session | None = None
        self.watch: HealthWatch | None = None
        self.commands_seen = 0
        self.last_command = 0.0
        self._command_sub: zenoh.Subscriber | None = None
        self._status_sub: TypedSubscriber[PlannerStatus] | None = None
        self._bridge_sub: TypedSubscriber[BridgeDiagnostics] | None = None
        self.bridge: BridgeDiagnostics | None = None  # the input bridge's newest diagnostics
        self._newest_command: bytes | None = None
        self.walks: list[PlannerStatus] = []  # the planner's "following" statuses: each walk that ended
        self._walks_lock = threading.Lock()
        self._walks_said = 1  # the first start walk's end is the "up" line's; later ones poll() says
        self.book = RestartBook(policy or RestartPolicy(limit=0))
        self.restartable = restartable if restart_argv is not None else ()
        self._restart_argv = restart_argv
        self.back_timeout_s = back_timeout_s
        self._pending: dict[str, Restart] = {}  # died, to be started again at due_at
        self._awaiting: dict[str, Restart] = {}  # started again, its health token not seen yet
        self._token_put: dict[str, float] = {}  # when each service's health token last appeared
        self._token_sub: zenoh.Subscriber | None = None
        self.standby = standby
        self._standbys: dict[str, Standby] = {}  # one process per restartable service, imports done, waiting
        self._standby_failures: Counter[str] = Counter()
        self._said_ready = False

    def __enter__(self) -> Supervisor:
        session = self.session = open_session(self.bus.watcher())
        self.watch = HealthWatch(session, self.cell)
        # Declared before the planner starts, so its start walk cannot be over before anyone listened. (The
        # commands: which target the newest followed, and when a restarted planner's first one came, for
        # bench/restart.py.)
        self._status_sub = TypedSubscriber(session, "planner_status", self.cell, self._on_status)
        self._bridge_sub = TypedSubscriber(session, "bridge_diagnostics", self.cell, self._on_bridge)
        self._command_sub = session.declare_subscriber(f"teleop/{self.cell}/arm/*/command", self._on_command)
        self._token_sub = session.liveliness().declare_subscriber(health_key(self.cell, "*"), self._on_token)
        return self

    def _on_token(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            self._token_put[str(sample.key_expr)[len(health_key(self.cell, "")) :]] = time.monotonic()

    def _watching(self) -> HealthWatch:
        if self.watch is None:
            raise RuntimeError("the supervisor watches health inside its with block")
        return self.watch

    def __exit__(self, *exc) -> None:
        self.close_standbys()
        for handle in (self._status_sub, self._bridge_sub, self._command_sub, self._token_sub, self.watch):
            if handle is not None:
                handle.undeclare()
        self._status_sub = self._bridge_sub = self._command_sub = self._token_sub = self.watch = None
        if self.session is not None:
            self.session.close()
            self.session = None

    def _on_status(self, status: PlannerStatus) -> None:
        if status.phase == "following" and not status.repeat:  # the repeats are for late joiners: seen already
            with self._walks_lock:
                self.walks.append(status)

    def _on_bridge(self, diagnostics: BridgeDiagnostics) -> None:
        self.bridge = diagnostics

    def _on_command(self, sample: zenoh.Sample) -> None:
        self.commands_seen += 1
        self.last_command = time.monotonic()
        self._newest_command = sample.payload.to_bytes()  # decoded only when asked (followed_target)

    def followed_target(self) -> int | None:
        """The payload target (its header.seq) the newest command seen followed; None before one did."""
        raw = self._newest_command
        if raw is None:
            return None
        try:
            return JointCommand.model_validate_json(raw).target_seq
        except ValueError:
            return None

    def packets_taken(self) -> int | None:
        """Packets the input bridge has read so far, accepted or dropped (its newest diagnostics)."""
        d = self.bridge
        return None if d is None else d.accepted + sum(d.dropped.values())

    def start(self, name: str, argv: list[str], env: dict[str, str] | None = None) -> Child:
        child = Child(name, argv, self.run_dir / f"{name}.log", env).start()
        self.children[name] = child
        return child

    def died(self) -> list[Child]:
        """Started children that exited without being asked to (and are not waiting for their restart)."""
        return [
            c
            for c in self.children.values()
            if not c.stopped_by_us and c.returncode is not None and c.name not in self._pending
        ]

    # --- restarts -----------------------------------------------------------------------------------------
    def poll(self) -> list[Child]:
        """Echo the output; restart the restartable services that died (saying so) and report them back once
        their health token is seen again. Returns the children that died for good."""
        self.echo()
        now = time.monotonic()
        fatal = []
        for child in self.died():
            restart = self.book.on_death(child.name, child.returncode, now) if child.name in self.restartable else None
            if restart is None:
                if child.name in self.restartable and self.book.policy.limit:
                    p = self.book.policy
                    self.say(f"{child.name} died after {p.limit} restart(s) within {p.window_s:g} s: not restarting it")
                fatal.append(child)
                continue
            self._awaiting.pop(child.name, None)
            print(
                f"launch: error: {self.failure(child, f'died (exit code {child.returncode})')}",
                file=sys.stderr,
                flush=True,
            )
            p = self.book.policy
            self.say(
                f"restarting {child.name} in {restart.due_at - now:.2g} s (restart {restart.number}; at most "
                f"{p.limit} within {p.window_s:g} s); the rest keep running"
            )
            self._pending[child.name] = restart
        for name, restart in list(self._pending.items()):
            if time.monotonic() >= restart.due_at:
                self._restart(name, restart)
        self._keep_standbys()
        self._say_walks()
        for name, restart in list(self._awaiting.items()):
            seen = self._token_put.get(name)
            if restart.started_at is not None and seen is not None and seen >= restart.started_at:
                restart.back_at = seen
                del self._awaiting[name]
                self.say(
                    f"{name} is back: its health token {restart.back_after_death_s:.1f} s after it died "
                    f"({restart.back_after_start_s:.1f} s after its restart)"
                )
            elif restart.started_at is not None and time.monotonic() - restart.started_at > self.back_timeout_s:
                del self._awaiting[name]  # said once; it is still watched for dying
                self.say(f"warning: {name} restarted {self.back_timeout_s:g} s ago and its health token is not back")
        return fatal

    def _say_walks(self) -> None:
        """A restarted planner's start walk, or one after the simulator's restart, is over: said once each."""
        with self._walks_lock:
            new, self._walks_said = self.walks[self._walks_said :], max(self._walks_said, len(self.walks))
        for w in new:
            after = "its restart" if w.cause == "start" else "the simulator's restart"
            self.say(
                f"planner following again: the walk after {after}, {w.walk_rad:.3g} rad, took {w.walk_s or 0:.1f} s"
            )

    def _restart(self, name: str, restart: Restart) -> None:
        assert self._restart_argv is not None  # restartable is empty without it
        argv, env = self._restart_argv(name, restart.number)
        standby = self._standbys.pop(name, None)
        # the new process appends to the old one's file (whose last lines poll() has echoed)
        child = Child(name, argv, self.children[name].log_path, env).start(append=True, standby=standby)
        warm = standby is not None and standby.handed
        if standby is not None and not warm:  # it did not fit the command line, or died: not needed
            standby.close()
        self.children[name] = child  # same place in the order: stopped where the old one would have been
        restart.started_at = time.monotonic()
        del self._pending[name]
        self._awaiting[name] = restart
        how = ", its standby process" if warm else ""
        self.say(f"{name} restarted (pid {child.proc.pid if child.proc else '?'}{how})")

    def _keep_standbys(self) -> None:
        """One standby per restartable service, started one at a time (each once the one before has warmed up)
        and not while a restart is under way, so they take the cores from the running pipeline as little as
        possible."""
        if not self.standby or not self.book.policy.limit or self._pending or self._awaiting:
            return
        for name in [n for n, s in self._standbys.items() if not s.running]:
            died = self._standbys.pop(name)  # died on its own: started again below, twice at most
            self._standby_failures[name] += 1
            self.say(f"warning: {name}'s standby process died before it was needed: {died.error() or 'no message'}")
        if not all(s.check_ready() for s in self._standbys.values()):
            return
        eligible = [
            n
            for n in self.restartable
            if self._standby_failures[n] <= STANDBY_FAILURES
            and (child := self.children.get(n)) is not None
            and child.running
            and Standby.usable_for(child.argv)
        ]
        missing = [n for n in eligible if n not in self._standbys]
        if not missing:
            if self._standbys and not self._said_ready:
                self._said_ready = True
                self.say(f"standby processes ready for restarts: {', '.join(self._standbys)}")
            return
        child = self.children[missing[0]]
        try:
            self._standbys[missing[0]] = Standby(missing[0], child.argv, child.env)
        except OSError as exc:
            self.say(f"warning: no standby processes ({exc}); a restart starts its service cold")
            self.standby = False

    def standby_ready(self, name: str | None = None) -> bool:
        """Whether ``name``'s standby process (None: every restartable service's) is there and warmed up."""
        names = [name] if name is not None else list(self.restartable)
        return all((s := self._standbys.get(n)) is not None and s.check_ready() for n in names)

    def close_standbys(self) -> None:
        standbys, self._standbys = self._standbys, {}
        for s in standbys.values():
            s.close()

    def restarts_of(self, name: str) -> list[Restart]:
        return [r for r in self.book.restarts.get(name, []) if r.started_at is not None]

    def echo(self) -> None:
        for child in self.children.values():
            lines = child.new_lines()
            if child.name == HEADSET and child.stopped_by_us:
                continue  # it has no stop handling of its own: the traceback of its interruption says nothing
            for line in lines:
                if self.echo_mode == "all" or (self.echo_mode == "warnings" and _worth_echoing(child.name, line)):
                    print(f"[{child.name}] {line}", flush=True)

    def failure(self, child: Child, what: str) -> LaunchError:
        lines = child.tail()
        shown = "\n".join(f"    {ln}" for ln in lines) or "    (no output)"
        return LaunchError(f"{child.name} {what}; last lines of {child.log_path}:\n{shown}")

    def wait_healthy(self, names: list[str], timeout_s: float, life: Lifecycle, progress: Progress) -> bool:
        """Wait for every named service's health token; False if a stop was requested first. Raises
        LaunchError naming a service that exited or did not come up in time."""
        t0 = time.monotonic()
        while True:
            self.echo()
            for child in self.died():
                progress.clear()
                raise self.failure(child, f"exited with code {child.returncode} while starting")
            up = set(self._watching().alive)
            self.ever_up |= up
            missing = [n for n in names if n not in up]
            if not missing:
                progress.clear()
                return True
            if not life.running:
                progress.clear()
                return False
            elapsed = time.monotonic() - t0
            if elapsed > timeout_s:
                progress.clear()
                raise self.failure(
                    self.children[missing[0]],
                    f"did not come up within {timeout_s:g} s (no health token {health_key(self.cell, missing[0])})",
                )
            progress.update(
                f"launch: waiting for {', '.join(missing)} ({elapsed:.1f} s; up: "
                f"{', '.join(n for n in names if n in up) or 'none yet'})"
            )
            self._watching().wait_for(lambda alive: all(n in alive for n in names), 0.1)

    def start_walk(self) -> PlannerStatus | None:
        """The planner's status that ended its start walk (``following``); None while it walks or before."""
        with self._walks_lock:
            return next((w for w in self.walks if w.cause == "start"), None)

    def wait_start_walk(self, timeout_s: float, life: Lifecycle, progress: Progress) -> PlannerStatus | None:
        """Wait until the planner says its start walk is over (``planner/status``: following) and return that
        status; None on timeout or a stop."""
        t0 = time.monotonic()
        while life.running:
            self.echo()
            for child in self.died():
                progress.clear()
                raise self.failure(child, f"exited with code {child.returncode} while starting")
            done = self.start_walk()
            if done is not None:
                progress.clear()
                return done
            now = time.monotonic()
            if now - t0 > timeout_s:
                progress.clear()
                return None
            progress.update(
                f"launch: planner walking the arms to the start pose ({self.commands_seen} commands, {now - t0:.1f} s)"
            )
            time.sleep(0.05)
        progress.clear()
        return None

    def stop_all(self, timeout_s: float, force: threading.Event) -> dict[str, str]:
        """Stop every child, newest first (the recorder, started first, last)."""
        self.close_standbys()
        outcomes = {}
        for name in reversed(list(self.children)):
            outcomes[name] = self.children[name].stop(timeout_s, force)
            self.echo()
        return outcomes
