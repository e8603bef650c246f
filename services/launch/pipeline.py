"""The pipeline's one start-up sequence, for the launcher, the benches and the tests.

    with Pipeline(cfg, run_dir, mcap=run_dir / "run.mcap") as p:
        ...  # p.session, p.endpoint, p.run_dir, p.pairing; p.start(HEADSET) for the simulated headset

0. On an authenticated bus (``cfg.bus_auth``, services/launch/bus.py): the credentials made if missing, and the
   router started and listening, before anyone joins; the launcher itself logs in as ``launcher``.
1. The recorder first (when it is one of ``services``), and its health token awaited, so its subscriber exists
   before anyone publishes.
2. The other services, each logged in to the router as its role (or, with ``bus_auth="none"``, as zenoh peers
   meeting at the rendezvous endpoint); their health tokens awaited, then the planner's start walk (the arms
   going from rest to the start solution under the limiter and the velocity guard) until the planner says it is
   over (``planner/status``: following; ``start_walk`` keeps that status).
3. While it runs, whoever calls ``supervisor.poll()`` (the launcher) has a service that dies started again
   (``cfg.restarts``): the planner settled at the last payload target, the simulator's arms where they were, the
   bridge's clutch holding the payload where it was, the recorder writing the run's next log segment; the router
   on its endpoint again (the clients log in again by themselves).
4. On exit, SIGINT to every process newest first (the recorder last, the router after it), each awaited and
   killed after ``cfg.stop_timeout_s``, or at once once ``life.forced`` is set.
"""

from __future__ import annotations

import os
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import zenoh

from schemas.messages import PlannerStatus
from services.runtime.bus import open_session
from services.runtime.credentials import CredentialsError
from services.runtime.lifecycle import Lifecycle
from services.runtime.segments import RUN_ID_KEY, SEGMENT_KEY, segment_path

from .argv import PAIRED, SERVICES, pairing_env, service_argv
from .bus import ROUTER, ensure_credentials, role_bus, router_argv, router_endpoint
from .child import Child
from .config import LaunchConfig, LaunchError
from .memory import BusMemory
from .progress import Progress
from .restarts import RestartPolicy
from .supervisor import Supervisor


def stop_announcer(say: Callable[[str], None]) -> Callable[[str, bool], None]:
    """What the console is told of SIGINT/SIGTERM, as ``Lifecycle(on_signal=...)``."""

    def announce(name: str, first: bool) -> None:
        say(
            f"{name}: stopping the pipeline (again to kill it)"
            if first
            else f"{name} again: killing what is still running"
        )

    return announce


class Pipeline:
    """``services`` started in order on ``cfg``'s bus, their output in ``run_dir``; stopped in reverse on exit.

    ``life`` is the run's stop flag (a signal, the caller's ``life.stop(reason)``); without one the pipeline has
    its own, with no signal handlers. A start-up failure raises :class:`LaunchError` once everything started is
    stopped again; with ``raise_on_failure=False`` it is kept in ``start_error`` instead and the block runs with
    ``up`` False (the launcher reports it in order with the stop).
    """

    def __init__(
        self,
        cfg: LaunchConfig,
        run_dir: Path,
        *,
        cell_name: str | None = None,
        services: tuple[str, ...] = SERVICES,
        mcap: Path | None = None,
        run_meta: dict[str, str] | None = None,
        life: Lifecycle | None = None,
        say: Callable[[str], None] | None = None,
        progress: Progress | None = None,
        wait_for_walk: bool = True,
        raise_on_failure: bool = True,
    ):
        if "recorder" in services and mcap is None:
            raise ValueError("a pipeline with the recorder needs the mcap path")
        self.cfg = cfg
        self.run_dir = Path(run_dir)
        self.cell = cell_name or cfg.cell
        self.services = tuple(services)
        self.mcap = mcap
        self.run_meta = run_meta or {}
        self.life = life or Lifecycle()
        self.say = say or (lambda text: print(f"launch: {text}", flush=True))
        self.progress = progress or Progress()
        self.wait_for_walk = wait_for_walk
        self.start_walk: PlannerStatus | None = None  # the planner's status that ended its start walk
        self.raise_on_failure = raise_on_failure
        self.pairing = pairing_env()
        self.run_id = uuid.uuid4().hex  # in every log segment's run metadata: they are one run
        self.segments = 1  # log segments so far (one more per recorder restart)
        self.memory: BusMemory | None = None
        try:  # before anything is built: every process's bus options name its role's directory in there
            self.credentials_made = ensure_credentials(cfg)
        except CredentialsError as exc:
            raise LaunchError(str(exc)) from None
        self.supervisor = Supervisor(
            self.cell,
            self.run_dir,
            role_bus(cfg, "launcher"),
            cfg.echo,
            self.say,
            policy=RestartPolicy(cfg.restarts, cfg.restart_window_s, cfg.restart_delay_s),
            restartable=tuple(n for n in self.services if n in SERVICES)
            + ((ROUTER,) if router_endpoint(cfg) is not None else ()),
            restart_argv=self._restart_argv,
            back_timeout_s=cfg.startup_timeout_s,
            standby=cfg.standby,
        )
        self.up = False
        self.start_error: LaunchError | None = None
        self.outcomes: dict[str, str] = {}
        self._stopped = False

    @property
    def session(self):
        """The launcher's own zenoh session (it only watches): for subscribers of the caller's."""
        return self.supervisor.session

    @property
    def endpoint(self) -> str:
        """Where a process joins this pipeline's bus."""
        bus = self.cfg.bus
        return router_endpoint(self.cfg) or bus.rendezvous or ",".join(bus.connect)

    def open_session(self, role: str) -> zenoh.Session:
        """Another session on this pipeline's bus, logged in as ``role`` (a bench's or a test's observer: the
        launcher's own may read only the commands). The caller closes it."""
        return open_session(role_bus(self.cfg, role).watcher())

    @property
    def children(self) -> dict[str, Child]:
        return self.supervisor.children

    @property
    def pairing_code(self) -> str | None:
        from services.input_bridge.pairing import ENV_VAR

        return self.pairing.get(ENV_VAR) or os.environ.get(ENV_VAR)

    @property
    def logs(self) -> list[Path]:
        """The run's log segments so far, in order (the first is ``mcap``)."""
        return [] if self.mcap is None else [segment_path(self.mcap, k) for k in range(1, self.segments + 1)]

    def start(self, name: str) -> Child:
        """Start one more process of the pipeline (e.g. the simulated headset); stopped first on exit."""
        return self.supervisor.start(name, self._argv(name), self.pairing if name in PAIRED else None)

    def _argv(self, name: str, segment: int = 1) -> list[str]:
        if name != "recorder" or self.mcap is None:
            return service_argv(name, self.cfg, run_meta=self.run_meta)
        meta = {**self.run_meta, RUN_ID_KEY: self.run_id, SEGMENT_KEY: str(segment)}
        return service_argv(name, self.cfg, mcap_path=segment_path(self.mcap, segment), run_meta=meta)

    def _restart_argv(self, name: str, _number: int) -> tuple[list[str], dict[str, str] | None]:
        """A dead service's command line again, resuming where the pipeline is (see the module's docstring)."""
        extra: list[str] = []
        if name == ROUTER:
            return router_argv(self.cfg, self.cell), None
        if name == "recorder":
            self.segments += 1
            argv = self._argv(name, self.segments)
        else:
            argv = self._argv(name)
            if self.memory is not None:
                resume = {
                    "planner": self.memory.planner_args,
                    "simulator": self.memory.simulator_args,
                    "input_bridge": self.memory.bridge_args,
                }
                extra = resume[name]() if name in resume else []
        return argv + extra, self.pairing if name in PAIRED else None

    def __enter__(self) -> Pipeline:
        try:
            self._start_router()
            self._join_bus()
            self._start_services()
        except LaunchError as e:
            self.start_error = e
            self.life.stop("start-up failure")
            if self.raise_on_failure:
                self.stop()
                raise
        except BaseException:
            self.life.stop("start-up failure")
            self.stop()
            raise
        if not self.up and self.raise_on_failure:
            self.stop()
            raise LaunchError(f"stopped while starting ({self.life.stop_reason})")
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _start_router(self) -> None:
        if self.credentials_made:
            self.say(f"bus credentials made in {self.cfg.credentials}/: {', '.join(self.credentials_made)}")
        if router_endpoint(self.cfg) is None:
            return
        router = self.supervisor.start(ROUTER, router_argv(self.cfg, self.cell))
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        while not any(line.startswith("router: listening") for line in router.tail(50)):
            if router.returncode is not None:
                raise self.supervisor.failure(router, f"exited with code {router.returncode} while starting")
            if time.monotonic() > deadline or not self.life.running:
                raise self.supervisor.failure(router, f"was not listening within {self.cfg.startup_timeout_s:g} s")
            time.sleep(0.02)

    def _join_bus(self) -> None:
        try:
            self.supervisor.__enter__()
        except zenoh.ZError as exc:
            raise LaunchError(f"the launcher cannot join the bus at {self.endpoint}: {exc}") from None
        if self.supervisor.session is not None:
            self.memory = BusMemory(self.supervisor.session, self.cell)

    def _start_services(self) -> None:
        cfg, sup, life = self.cfg, self.supervisor, self.life
        if "recorder" in self.services:
            self.start("recorder")
            if not sup.wait_healthy(["recorder"], cfg.startup_timeout_s, life, self.progress):
                return
        for name in self.services:
            if name != "recorder":
                self.start(name)
        if not sup.wait_healthy(list(self.services), cfg.startup_timeout_s, life, self.progress):
            return
        if self.wait_for_walk and "planner" in self.services:
            self.start_walk = sup.wait_start_walk(cfg.startup_timeout_s, life, self.progress)
            if self.start_walk is None and life.running:
                self.say(
                    f"warning: the planner's start walk did not finish within {cfg.startup_timeout_s:g} s; going on"
                )
        self.up = life.running

    def took_all(self, sent: int) -> bool:
        """The pipeline has taken ``sent`` packets of a headset: the bridge has read them all, and the newest
        command follows the newest payload target (there is none where no packet held the payload)."""
        taken = self.supervisor.packets_taken()
        if taken is None or taken < sent:
            return False
        target = self.memory.last_target() if self.memory is not None else None
        return target is None or self.supervisor.followed_target() == target.header.seq

    def check(self, what: str = "died") -> None:
        """Echo the processes' output; raise LaunchError if one has exited unasked."""
        self.supervisor.echo()
        dead = self.supervisor.died()
        if dead:
            raise self.supervisor.failure(dead[0], what)

    def stop(self) -> dict[str, str]:
        """Stop every process, newest first; what happened to each (also kept in ``outcomes``)."""
        if self._stopped:
            return self.outcomes
        self._stopped = True
        if self.children:
            reason = self.life.stop_reason or "done"
            self.say(f"stopping ({reason}): {', '.join(reversed(list(self.children)))}")
        self.outcomes = self.supervisor.stop_all(self.cfg.stop_timeout_s, self.life.forced)
        if self.memory is not None:
            self.memory.undeclare()
            self.memory = None
        self.supervisor.__exit__()
        return self.outcomes
