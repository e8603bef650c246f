"""The embedded default (what ``make run`` runs): the whole pipeline as local processes on one machine.

    python -m services.launch --cell ur5_trio [--scenario D] [--regularization R] [--duration S] [--logs DIR]
        [--wait-for-headset] [--udp-port 9870] [--trajectory teleop] [--gui] [--bus-rendezvous ENDPOINT]
        [--bus-auth usrpwd|mtls|none] [--credentials out/bus-credentials]

0. The bus: the roles' credentials made in ``--credentials`` if missing (0700/0600), then the authenticated zenoh
   router on the rendezvous endpoint (``tcp/127.0.0.1:7447``): only the roles' logins get in, and each may put
   and read what the topic registry says (services/launch/bus.py; ``--bus-auth none``: an open peer bus).
1. The recorder first, and its health token awaited, so its subscriber exists before anyone publishes.
2. The simulator, the planner and the input bridge, each a client of the router logged in as its role (no
   multicast, no Docker); their health tokens awaited, then the planner's start walk (the arms going from rest
   to the start solution under the limiter and the velocity guard) until the planner says it is over
   (``planner/status``: following).
3. Unless ``--wait-for-headset``: the simulated headset plays the trajectory through the bridge's UDP port as a
   headset would (grip open, grab, move, release). With it, the bridge waits for a real headset's packets.
4. A process that dies (the router, the recorder, the simulator, the planner, the bridge) is started again while
   the rest keep running (the clients log in to a restarted router by themselves): after ``--restart-delay``
   seconds, doubled for each further restart, at most ``--restarts`` times within ``--restart-window`` seconds
   (then the pipeline stops). A restarted planner settles at the last payload target from the measured state, its
   first command no larger than a frame's; a restarted simulator starts with the arms where they were; a
   restarted bridge holds the payload where it was; a restarted recorder writes the next segment of the log
   (``<run>_seg02.mcap``, ...; teleop-report reads them as one run). Once the pipeline runs, one standby process
   per restartable service is started (one at a time; services/runtime/standby.py): its imports done and, for
   the planner, numba's kernels loaded, it waits to be handed the restart's command line, so the service is back
   in about the time its bus session takes (``--no-standby``: every restart from scratch).
5. It stops on Ctrl-C/SIGTERM, after ``--duration`` seconds (counted from when the pipeline is up), or a short
   tail after the simulated headset has finished and the pipeline has taken its packets (the bridge read them
   all, the planner followed the last target): SIGINT to the headset, the bridge, the planner, the simulator,
   the recorder and the router last, each awaited (killed after ``--stop-timeout``), so the log is closed with
   its summary and index. A second Ctrl-C kills what is still running. The exit code is 1 if a service died
   (restarted or not), failed to start, exited non-zero or had to be killed.

Every run gets a directory ``<logs>/<cell>_<scenario>_<YYYYmmdd-HHMMSS>/`` holding the MCAP log and one output
file per process (``recorder.log``, ``simulator.log``, ...); warnings and errors are echoed to the console
tagged with the process's name.
"""

from __future__ import annotations

import argparse
import re
import shlex
import sys
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path
from typing import get_args

from pydantic import ValidationError

from schemas.cell import CellFileError, load_cell_file
from schemas.options import REGULARIZATIONS, SCENARIOS, WARM_STARTS
from services.runtime.bus import add_bus_arguments, bus_config_from_args
from services.runtime.credentials import CredentialsError
from services.runtime.lifecycle import Lifecycle

from .argv import HEADSET, SERVICES, run_metadata
from .bus import ensure_credentials
from .config import DEFAULT_CREDENTIALS, BusAuth, Echo, LaunchConfig, LaunchError
from .pipeline import Pipeline, stop_announcer
from .preflight import preflight
from .restarts import Restart

PROG = "python -m services.launch"
# After the simulated headset finished, how long the launcher waits at most for the bridge to read its packets
# and the planner to follow the last one before the tail (a loaded machine's are seconds behind at worst).
DRAIN_TIMEOUT_S = 30.0
# The option each LaunchConfig field comes from, for one-line errors that name it.
OPTION = {
    "scenario": "--scenario",
    "regularization": "--regularization",
    "theta_m": "--theta-m",
    "warm_start": "--warm-start",
    "duration_s": "--duration",
    "logs": "--logs",
    "udp_host": "--udp-host",
    "udp_port": "--udp-port",
    "trajectory": "--trajectory",
    "headset_rate_hz": "--headset-rate",
    "operator_xyz": "--operator-xyz",
    "operator_yaw_deg": "--operator-yaw-deg",
    "startup_timeout_s": "--startup-timeout",
    "stop_timeout_s": "--stop-timeout",
    "tail_s": "--tail",
    "echo": "--echo",
    "bridge_args": "--bridge-arg",
    "restarts": "--restarts",
    "restart_window_s": "--restart-window",
    "restart_delay_s": "--restart-delay",
    "bus_auth": "--bus-auth",
    "credentials": "--credentials",
}
_BOUNDS = {"greater_than_equal": ">=", "greater_than": ">", "less_than_equal": "<=", "less_than": "<"}


def _number(value) -> str:
    return f"{value:g}" if isinstance(value, int | float) else repr(value)


def option_error(e: ValidationError) -> str:
    """The first problem of a LaunchConfig, as one line naming the command-line option."""
    err = e.errors()[0]
    field = str(err["loc"][0]) if err["loc"] else ""
    name = OPTION.get(field, f"--{field.replace('_', '-')}")
    ctx = err.get("ctx") or {}
    for kind, op in _BOUNDS.items():
        if err["type"] == kind:
            return f"{name} must be {op} {_number(next(iter(ctx.values())))}, got {_number(err['input'])}"
    if err["type"] == "finite_number":
        return f"{name} must be a finite number, got {err['input']}"
    return f"{name}: {err['msg']}"


def _new_run_dir(logs: Path, stem: str) -> Path:
    for i in range(100):
        run_dir = logs / (stem if i == 0 else f"{stem}_{i}")
        try:
            run_dir.mkdir(parents=True)
            return run_dir
        except FileExistsError:
            continue
    raise LaunchError(f"cannot make a fresh run directory for {stem} under {logs}")


def _check_cell_model(cell: str) -> None:
    """The checks the services make of the cell against its URDFs (rest_q's joints and limits, tool frames), here,
    so a bad cell file is one line before anything starts instead of a planner traceback after."""
    from kinematics.cell_model import CellModel  # only here: the launcher itself needs no kinematics

    try:
        CellModel.load(cell)
    except (CellFileError, ValueError, OSError) as e:
        raise LaunchError(
            f"{cell}: " + "; ".join(line.strip() for line in str(e).splitlines() if line.strip())
        ) from None


def _remove_if_empty(run_dir: Path) -> None:
    """A start that failed before any service wrote a line leaves no run directory behind."""
    try:
        if not any(p.stat().st_size for p in run_dir.iterdir()):
            for p in run_dir.iterdir():
                p.unlink()
            run_dir.rmdir()
    except OSError:
        pass


def _command(script: str, module: str) -> str:
    """A console script as a fresh shell can run it: the venv's own by full path, else this Python's -m."""
    path = Path(sys.executable).parent / script
    return shlex.quote(str(path)) if path.exists() else f"{shlex.quote(sys.executable)} -m {module}"


def _show(path: Path) -> str:
    try:
        return str(path.resolve().relative_to(Path.cwd()))
    except ValueError:
        return str(path)


def _error(text: str) -> None:
    print(f"launch: error: {text}", file=sys.stderr, flush=True)


# --- the run ----------------------------------------------------------------------------------------------
def run(cfg: LaunchConfig) -> int:
    def say(text: str) -> None:
        print(f"launch: {text}", flush=True)

    try:
        cell_name = load_cell_file(cfg.cell).name
        _check_cell_model(cfg.cell)
        if not cfg.wait_for_headset:
            from kinematics.trajectory import TrajectoryError, load_trajectory

            try:
                trajectory = load_trajectory(cfg.trajectory)
            except TrajectoryError as e:
                raise LaunchError(str(e)) from None
        preflight(cfg)
        made = ensure_credentials(cfg)
        if made:
            say(f"bus credentials made in {_show(cfg.credentials)}/ (private: 0700, 0600): {', '.join(made)}")
    except (CellFileError, LaunchError, CredentialsError) as e:
        _error(str(e))
        return 2

    stem = f"{cell_name}_{cfg.scenario}_{datetime.now().strftime('%Y%m%d-%H%M%S')}"
    run_dir = _new_run_dir(Path(cfg.logs), stem)
    mcap = run_dir / f"{stem}.mcap"
    say(f"run directory {_show(run_dir)}/ (the log {mcap.name} and one output file per service)")
    failed: list[str] = []
    t_start = time.monotonic()

    with Lifecycle(on_signal=stop_announcer(say)) as life:
        pipeline = Pipeline(
            cfg,
            run_dir,
            cell_name=cell_name,
            mcap=mcap,
            run_meta=run_metadata(cfg),
            life=life,
            say=say,
            raise_on_failure=False,
        )
        with pipeline:
            if pipeline.start_error is not None:
                _error(str(pipeline.start_error))
                failed.append("start-up")
            if pipeline.up:
                walk = pipeline.start_walk
                walked = (
                    "" if walk is None else f"; the start walk: {walk.walk_rad:.3g} rad in {walk.walk_s or 0:.1f} s"
                )
                say(
                    f"pipeline up in {time.monotonic() - t_start:.1f} s: {', '.join(SERVICES)} on bus "
                    f"{pipeline.endpoint} (cell {cell_name}, scenario {cfg.scenario}, logins: {cfg.bus_auth}{walked})"
                )
                if cfg.bus_auth == "none":
                    say(f"warning: the bus is open (--bus-auth none): anyone reaching {pipeline.endpoint} can publish")
                say("processes: " + ", ".join(f"{n} pid {c.proc.pid}" for n, c in pipeline.children.items() if c.proc))
                _print_how_to_view(say, mcap)
                deadline = None if cfg.duration_s is None else time.monotonic() + cfg.duration_s
                if cfg.wait_for_headset:
                    say(
                        f"waiting for headset packets on udp {cfg.udp_host}:{cfg.udp_port} (docs/udp_protocol.md); "
                        f"Ctrl-C to stop"
                    )
                else:
                    pipeline.start(HEADSET)
                    say(
                        f"simulated headset: {trajectory.name} ({trajectory.duration:.1f} s of motion) at "
                        f"{cfg.headset_rate_hz:g} Hz into udp {cfg.udp_host}:{cfg.udp_port}"
                    )
                failed += _supervise(pipeline, cfg, life, deadline, say)

    sup = pipeline.supervisor
    for name, outcome in pipeline.outcomes.items():
        child = pipeline.children[name]
        # Interrupted before it was up (a Ctrl-C during start-up, or another service's failure), a service has
        # no stop handling yet and exits non-zero; the simulated headset never has any.
        interrupted = child.stopped_by_us and (name == HEADSET or name not in sup.ever_up)
        deaths = sup.book.died(name)
        expected = (outcome == "exited 0" or (interrupted and "killed" not in outcome)) and not deaths
        if not expected and name not in failed and "start-up" not in failed:
            failed.append(name)
        shown = (
            "interrupted (SIGINT)"
            if interrupted and outcome.startswith("exited") and outcome != "exited 0"
            else outcome
        )
        note = (
            f"  <-- {_restart_note(sup.restarts_of(name), deaths)}see {_show(child.log_path)}" if not expected else ""
        )
        say(f"  {name:<13} {shown}{note}")
    recorder = pipeline.children.get("recorder")
    if recorder is not None:
        summary = [ln for ln in recorder.tail(60) if ln.startswith("recorder: stopped")]
        if summary:
            say(summary[-1][len("recorder: ") :])
    if mcap.exists():
        _print_how_to_view(say, mcap, [p for p in pipeline.logs[1:] if p.exists()])
    if failed:
        if "start-up" in failed:
            _remove_if_empty(run_dir)
        say(f"FAILED: {', '.join(failed)}")
        return 1
    return 0


def _supervise(
    pipeline: Pipeline, cfg: LaunchConfig, life: Lifecycle, deadline: float | None, say: Callable[[str], None]
) -> list[str]:
    """Run until a stop, the duration, the headset's end (plus the tail) or a death; the names that died."""
    sup = pipeline.supervisor
    tail_until = None
    draining: tuple[int, float] | None = None  # the headset's packets, and until when to wait for their taking
    while life.running:
        dead = sup.poll()
        headset = sup.children.get(HEADSET)
        if headset in dead and headset.returncode == 0:
            dead.remove(headset)
            headset.stopped_by_us = True  # it finished as planned
            sent = _packets_sent(headset.tail(5))
            if sent is None:
                say(f"simulated headset finished; stopping in {cfg.tail_s:g} s")
                tail_until = time.monotonic() + cfg.tail_s
            else:
                say(
                    f"simulated headset finished ({sent} packets); stopping {cfg.tail_s:g} s after the planner "
                    "has followed the last of them"
                )
                draining = (sent, time.monotonic() + DRAIN_TIMEOUT_S)
        if draining is not None:
            # a busy machine's bridge may still read the socket and its planner still step when the headset is
            # done: the tail counts from when they are through, not from the headset's end
            sent, give_up = draining
            if pipeline.took_all(sent) or time.monotonic() >= give_up:
                if not pipeline.took_all(sent):
                    say(
                        f"warning: {DRAIN_TIMEOUT_S:g} s after the headset finished the pipeline has not followed "
                        f"its last packet (bridge read {sup.packets_taken()} of {sent}); stopping anyway"
                    )
                draining = None
                tail_until = time.monotonic() + cfg.tail_s
        if dead:
            for child in dead:
                _error(str(sup.failure(child, f"died (exit code {child.returncode})")))
            life.stop(f"{', '.join(c.name for c in dead)} died")
            return [c.name for c in dead]
        now = time.monotonic()
        if deadline is not None and now >= deadline:
            life.stop(f"--duration {cfg.duration_s:g} s")
        elif tail_until is not None and now >= tail_until:
            life.stop("simulated headset finished")
        else:
            life.wait(0.1)
    return []


def _packets_sent(lines: list[str]) -> int | None:
    """The count of the simulated headset's last line (headset_sim: "sent N packets")."""
    for line in reversed(lines):
        m = re.search(r"\bsent (\d+) packets\b", line)
        if m:
            return int(m.group(1))
    return None


def _restart_note(restarts: list[Restart], deaths: int) -> str:
    if not deaths:
        return ""
    back = [f"{r.back_after_death_s:.1f} s" for r in restarts if r.back_after_death_s is not None]
    times = "1 time" if deaths == 1 else f"{deaths} times"
    return f"died {times}" + (f" (back after {', '.join(back)})" if back else "") + "; "


def _print_how_to_view(say: Callable[[str], None], mcap: Path, later: list[Path] | None = None) -> None:
    """The follow-up commands with absolute paths throughout, so each works pasted into a fresh shell (no venv
    active, any working directory)."""
    log, stem = shlex.quote(str(mcap.resolve())), str(mcap.resolve().with_suffix(""))
    say(f"log:    {_show(mcap)}")
    if later:
        say(f"        and its later segments {', '.join(_show(p) for p in later)} (the recorder restarted)")
    report, view, rerun = (
        _command("teleop-report", "analysis.report"),
        _command("teleop-view", "analysis.view"),
        _command("rerun", "rerun"),
    )
    md, js, rrd = (shlex.quote(stem + suffix) for suffix in ("_report.md", "_report.json", ".rrd"))
    say(f"report: {report} {log} --md {md} --json {js}")
    say(f"view:   {view} {log} --out {rrd} && {rerun} {rrd}")


def _parse_args(argv: list[str] | None = None) -> LaunchConfig:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--cell", required=True, help="cell name (cells/<name>.yaml) or path to a cell file")
    parser.add_argument("--scenario", choices=SCENARIOS, default="D")
    parser.add_argument(
        "--regularization", choices=REGULARIZATIONS, help="planner regularisation (default: the cell's)"
    )
    parser.add_argument(
        "--theta-m",
        type=float,
        default=None,
        metavar="X",
        help="the manipulability step's threshold (default: the cell's; 0 keeps every step that "
        "raises m: docs/results.md)",
    )
    parser.add_argument(
        "--warm-start",
        choices=WARM_STARTS,
        default=None,
        help="where each frame's solve starts: previous (the paper's) or extrapolate (default: the cell's)",
    )
    parser.add_argument(
        "--limit-commands",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="the planner acceleration- and jerk-limits every command (the cell's limits; default: on)",
    )
    parser.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="S",
        help="stop S seconds after the pipeline is up (default: when the simulated headset is done, "
        "or on Ctrl-C with --wait-for-headset)",
    )
    parser.add_argument(
        "--logs",
        type=Path,
        default=Path("logs"),
        metavar="DIR",
        help="directory for the run directories (default: logs/)",
    )
    parser.add_argument(
        "--wait-for-headset", action="store_true", help="no simulated headset: wait for a real one's UDP packets"
    )
    parser.add_argument(
        "--udp-host",
        default="127.0.0.1",
        help="address the input bridge binds (0.0.0.0 for a headset on the LAN; its packets must "
        "carry the pairing code's HMAC)",
    )
    parser.add_argument("--udp-port", type=int, default=9870, help="the input bridge's UDP port")
    parser.add_argument(
        "--trajectory",
        default="teleop",
        help="the simulated headset's trajectory: bundled name or CSV path (default: teleop)",
    )
    parser.add_argument(
        "--headset-rate", type=float, default=144.0, metavar="HZ", help="the simulated headset's frame rate"
    )
    parser.add_argument(
        "--operator-xyz",
        type=float,
        nargs=3,
        default=(0.0, 0.0, 0.0),
        metavar=("X", "Y", "Z"),
        help="where the headset's XR origin stands in the cell frame [m]",
    )
    parser.add_argument("--operator-yaw-deg", type=float, default=0.0, help="the XR origin's yaw about the cell's z")
    parser.add_argument("--gui", action="store_true", help="open the simulator's pybullet window")
    parser.add_argument(
        "--startup-timeout", type=float, default=60.0, metavar="S", help="how long each start-up stage may take"
    )
    parser.add_argument(
        "--stop-timeout",
        type=float,
        default=10.0,
        metavar="S",
        help="how long a service may take to exit after SIGINT before it is killed",
    )
    parser.add_argument(
        "--tail",
        type=float,
        default=1.5,
        metavar="S",
        help="how long to keep recording after the simulated headset has finished (counted from when the bridge "
        "has read its packets and the planner followed the last one)",
    )
    parser.add_argument(
        "--echo",
        choices=get_args(Echo),
        default="warnings",
        help="which lines of the services' output to echo to the console",
    )
    parser.add_argument(
        "--bridge-arg",
        action="append",
        default=[],
        metavar="ARG",
        help="an option passed as it is to the input bridge, repeatable (e.g. --bridge-arg=--grab-hand"
        " --bridge-arg=left); see python -m services.input_bridge.service --help",
    )
    parser.add_argument(
        "--restarts",
        type=int,
        default=3,
        metavar="N",
        help="start a service that dies again, up to N times within --restart-window (0: a death stops the "
        "pipeline; default 3)",
    )
    parser.add_argument(
        "--restart-window", type=float, default=60.0, metavar="S", help="the window --restarts counts in"
    )
    parser.add_argument(
        "--restart-delay",
        type=float,
        default=0.1,
        metavar="S",
        help="wait before a restart (default 0.1 s), doubled for each further one within the window (up to 8 s)",
    )
    parser.add_argument(
        "--no-standby",
        action="store_true",
        help="keep no standby processes (each restartable service's imports done ahead, waiting): a restart then "
        "starts its service from scratch",
    )
    add_bus_arguments(parser)
    g = parser.add_argument_group("bus logins (services/launch/bus.py)")
    g.add_argument(
        "--bus-auth",
        choices=get_args(BusAuth),
        default="usrpwd",
        help="usrpwd (default): the launcher's router on the rendezvous endpoint lets in only the roles' logins "
        "and the registry's rules; mtls: the same over TLS with client certificates; none: an open peer bus, "
        "for measurements only",
    )
    g.add_argument(
        "--credentials",
        type=Path,
        default=DEFAULT_CREDENTIALS,
        metavar="DIR",
        help=f"the roles' logins and certificates, made here on the first start (default {DEFAULT_CREDENTIALS}/)",
    )
    args = parser.parse_args(argv)
    if args.bus_credentials is not None:
        parser.error(
            "--bus-credentials is a service's option: the launcher gives each process its role's from --credentials"
        )
    try:
        bus = bus_config_from_args(args)
    except ValueError as e:
        parser.error(str(e))
    try:
        return LaunchConfig(
            cell=args.cell,
            scenario=args.scenario,
            regularization=args.regularization,
            theta_m=args.theta_m,
            warm_start=args.warm_start,
            limit_commands=args.limit_commands,
            duration_s=args.duration,
            logs=args.logs,
            wait_for_headset=args.wait_for_headset,
            udp_host=args.udp_host,
            udp_port=args.udp_port,
            trajectory=args.trajectory,
            headset_rate_hz=args.headset_rate,
            gui=args.gui,
            operator_xyz=tuple(args.operator_xyz),
            operator_yaw_deg=args.operator_yaw_deg,
            bus=bus,
            bus_auth=args.bus_auth,
            credentials=args.credentials,
            startup_timeout_s=args.startup_timeout,
            stop_timeout_s=args.stop_timeout,
            tail_s=args.tail,
            echo=args.echo,
            bridge_args=tuple(args.bridge_arg),
            restarts=args.restarts,
            restart_window_s=args.restart_window,
            restart_delay_s=args.restart_delay,
            standby=not args.no_standby,
        )
    except ValidationError as e:
        parser.error(option_error(e))


def main(argv: list[str] | None = None) -> int:
    return run(_parse_args(argv))
