"""The simulator service: the cell in pybullet, stepped in real time, following the planner's joint commands.

    python -m services.simulator.service --cell ur5_trio [--gui] [--rate 1000] [--state-rate 250]

Reads, under teleop/<cell>/: ``arm/<arm>/command`` for each arm, latest wins (each physics tick takes the newest
command per arm and never looks at the ones it superseded; it is the motor target if it passes the command
contract of kinematics/command_check.py: the arm of its key, within the joint limits and the velocity bound from
the last applied one over the commands in between) and ``payload/target`` (latest wins too; moves the visual
payload sphere). Publishes ``arm/<arm>/state`` for every arm at the state rate, ``simulator/diagnostics``
(commands applied and refused) every second, and holds the liveliness token ``health/simulator``.
"""

from __future__ import annotations

import argparse
import logging
import time
from dataclasses import dataclass, field

import numpy as np
import zenoh

from kinematics.cell_model import CellModel
from kinematics.command_check import DEFAULT_MAX_STEP_S, CommandCheck
from schemas.bounds import MAX_DETAIL_LENGTH, MAX_NAME_LENGTH
from schemas.cell import CellFileError
from schemas.messages import JointCommand, JointState, PayloadTarget, SimulatorDiagnostics
from services.runtime.bus import (
    LatestSubscriber,
    TypedPublisher,
    add_bus_arguments,
    bus_config_from_args,
    declare_health,
    open_session,
)
from services.runtime.lifecycle import Lifecycle, add_run_arguments, config_from_args, freeze_heap, setup_logging

from .config import DEFAULT_RATE_HZ, DEFAULT_STATE_RATE_HZ, SimulatorConfig
from .world import Gains, World, WorldError

log = logging.getLogger("simulator")

SERVICE_NAME = "simulator"
# How far past a joint limit a start configuration may be (and is clipped from).
INITIAL_Q_TOLERANCE = 0.01
# Busy times of the last this many ticks are kept for the exit report's percentiles.
TIMING_WINDOW = 20_000


class CommandInbox:
    """The latest applied command per arm, in the cell's joint order, after the command contract's check
    (kinematics/command_check.py: joint names, finite, within the joint limits, within the velocity bound of the
    last applied command). The stepping loop takes the newest command per arm and puts it here; the ones it
    superseded were never looked at, so the bound spans the commands in between, by sequence number, and no more
    than the time since the last applied command allows (a stalled loop then catches up on a moving arm instead
    of refusing every later command). Only q is used; dq is not fed forward (see world.Gains)."""

    def __init__(self, cell: CellModel, q0: np.ndarray | None = None, max_step_s: float = DEFAULT_MAX_STEP_S):
        self.check = CommandCheck(cell, cell.rest_q if q0 is None else q0, max_step_s)
        self.max_step_s = max_step_s
        self._latest: dict[str, np.ndarray] = {}
        self._applied: dict[str, tuple[int, float]] = {}  # arm -> (header seq, monotonic time) of the last applied
        self.last_refusal: str | None = None

    @property
    def accepted(self) -> int:
        return self.check.accepted

    @property
    def rejected(self) -> dict[str, int]:
        return dict(self.check.refused)

    def spans(self, arm: str, seq: int, now: float) -> float:
        """How many commands' bounds a move from the last applied command to the one numbered ``seq`` may take:
        the commands in between and this one, if the numbers go up (a restarted planner counts from 0 again), and
        at most what the time since then allows, a command per ``max_step_s`` plus one of delivery jitter."""
        last = self._applied.get(arm)
        if last is None or seq <= last[0]:
            return 1.0
        return float(min(seq - last[0], 2.0 + (now - last[1]) / self.max_step_s))

    def put(self, msg: JointCommand, key_arm: str | None = None, now: float | None = None) -> bool:
        """Check ``msg`` and keep it as its arm's latest if it passes; ``key_arm``: the arm of the key it came on,
        which it must name."""
        if key_arm is not None and msg.arm != key_arm:
            self.check.refused["unknown_arm"] += 1
            self._refused("unknown_arm", f"{key_arm[:MAX_NAME_LENGTH]}'s key carried a command for another arm")
            return False
        now = time.monotonic() if now is None else now
        verdict = self.check(msg.arm, msg.names, msg.q, self.spans(msg.arm, msg.header.seq, now))
        if verdict.q is None:
            reason = verdict.reason or "refused"
            self._refused(reason, f"{msg.arm[:MAX_NAME_LENGTH]}: {reason}: {verdict.detail}")
            return False
        self._latest[msg.arm] = verdict.q
        self._applied[msg.arm] = (msg.header.seq, now)
        return True

    def _refused(self, reason: str, text: str) -> None:
        self.last_refusal = text[:MAX_DETAIL_LENGTH]
        if self.check.refused[reason] == 1:
            log.warning("refused a command (%s); further ones are only counted", self.last_refusal)

    def get(self, arm: str) -> np.ndarray | None:
        return self._latest.get(arm)


@dataclass
class SimStats:
    steps: int = 0
    states_published: int = 0
    commands_applied: int = 0
    overruns: int = 0  # times the loop fell more than max_lag_s behind and dropped the backlog
    non_finite_states: int = 0  # arm states not published: pybullet's were not finite
    busy_s: np.ndarray = field(default_factory=lambda: np.zeros(TIMING_WINDOW))

    def busy_percentiles_us(self) -> dict[str, float]:
        n = min(self.steps, TIMING_WINDOW)
        if n == 0:
            return {}
        b = self.busy_s[:n] * 1e6
        return {"p50": float(np.median(b)), "p99": float(np.percentile(b, 99)), "max": float(b.max())}


class Simulator:
    """The service's shell around a :class:`World`: subscriptions, publishers, liveliness and the real-time loop.

    ``with Simulator(config) as sim: sim.serve(lifecycle)``. Pass ``session`` to share an open one.
    """

    def __init__(self, config: SimulatorConfig, session: zenoh.Session | None = None, cell: CellModel | None = None):
        self.config = config
        self.cell = cell or CellModel.load(config.cell)
        self.name = self.cell.config.name
        self.session = session
        self._own_session = session is None
        self.world: World | None = None
        self.inbox = CommandInbox(self.cell, self.initial_q(), config.max_command_step_s)
        self.stats = SimStats()

    def initial_q(self) -> np.ndarray:
        q = self.cell.rest_q.copy()
        for name, values in (self.config.initial_q or {}).items():
            arm = self.cell.arm(name)
            if len(values) != arm.nq:
                raise WorldError(f"initial_q for arm {name!r} has {len(values)} values, the arm {arm.nq} joints")
            v = np.asarray(values, dtype=float)
            # a restart passes the last measured state, which may overshoot a limit by a hair; more is a typo
            outside = (v < arm.lower - INITIAL_Q_TOLERANCE) | (v > arm.upper + INITIAL_Q_TOLERANCE)
            if outside.any():
                i = int(np.argmax(outside))
                raise WorldError(
                    f"initial_q for arm {name!r}: {arm.joint_names[i]} at {v[i]:g} rad is outside its limits "
                    f"[{arm.lower[i]:g}, {arm.upper[i]:g}]"
                )
            q[arm.q_idx] = np.clip(v, arm.lower, arm.upper)
        return q

    def __enter__(self) -> Simulator:
        cfg = self.config
        try:
            self.world = World(
                self.cell,
                gui=cfg.gui,
                time_step=1.0 / cfg.rate_hz,
                gravity=cfg.gravity,
                q0=self.initial_q(),
                gains=Gains(position_gain=cfg.position_gain, velocity_gain=cfg.velocity_gain),
            )
            session = self.session = self.session if self.session is not None else open_session(cfg.bus)
            self.pub_state: dict[str, TypedPublisher[JointState]] = {
                a.name: TypedPublisher(session, "state", self.name, a.name) for a in self.cell.arms
            }
            self.pub_diagnostics: TypedPublisher[SimulatorDiagnostics] = TypedPublisher(
                session, "simulator_diagnostics", self.name
            )
            # latest wins, read by the stepping loop itself (no thread): one ring of one per arm's key
            self.sub_commands: dict[str, LatestSubscriber[JointCommand]] = {
                a.name: LatestSubscriber(session, "command", self.name, a.name, wake=False) for a in self.cell.arms
            }
            self.sub_payload: LatestSubscriber[PayloadTarget] = LatestSubscriber(
                session, "payload_target", self.name, wake=False
            )
            self.token = declare_health(session, self.name, SERVICE_NAME)
        except BaseException:
            self._close()
            raise
        log.info(
            "cell %s: %d arms, physics %g Hz, states %g Hz, publishing under teleop/%s/",
            self.name,
            len(self.cell.arms),
            cfg.rate_hz,
            cfg.state_rate_hz,
            self.name,
        )
        return self

    def __exit__(self, *exc) -> None:
        try:
            if self.session is not None and not self.session.is_closed():
                self.token.undeclare()
                for sub in self.sub_commands.values():
                    sub.undeclare()
                self.sub_payload.undeclare()
        finally:
            self._close()
        self._report()

    def _close(self) -> None:
        if self._own_session and self.session is not None:
            self.session.close()
        if self.world is not None:
            self.world.close()

    def _entered_world(self) -> World:
        if self.world is None:
            raise RuntimeError("the simulator runs inside its with block")
        return self.world

    def serve(self, life: Lifecycle) -> SimStats:
        cfg, world, stats = self.config, self._entered_world(), self.stats
        period = 1.0 / cfg.rate_hz
        state_every = cfg.rate_hz / cfg.state_rate_hz  # in steps; fractional, so any rate averages out exactly
        arms = [a.name for a in self.cell.arms]
        applied: dict[str, np.ndarray | None] = {a: None for a in arms}
        self.publish_states()
        self.publish_diagnostics()
        next_state = state_every
        t0 = time.perf_counter()
        next_diagnostics = t0 + cfg.diagnostics_period_s
        k = 0
        while life.running:
            start = time.perf_counter()
            for a, sub in self.sub_commands.items():
                msg = sub.take()
                if msg is not None:
                    self.inbox.put(msg, key_arm=a)
                cmd = self.inbox.get(a)
                if cmd is not None and cmd is not applied[a]:
                    world.command(a, cmd)
                    applied[a] = cmd
                    stats.commands_applied += 1
            world.step()
            k += 1
            if k >= next_state:
                next_state += state_every
                self.publish_states()
                target = self.sub_payload.take()
                if target is not None:
                    world.set_payload(target.pose.position.as_list(), target.pose.orientation.as_list())
            now = time.perf_counter()
            if now >= next_diagnostics:
                self.publish_diagnostics()
                next_diagnostics = max(next_diagnostics + cfg.diagnostics_period_s, now)
            stats.busy_s[stats.steps % TIMING_WINDOW] = now - start
            stats.steps += 1
            # Deadlines from one origin: sleep overshoot never accumulates into drift.
            slack = t0 + k * period - now
            if slack > 0:
                time.sleep(slack)
            elif -slack > cfg.max_lag_s:
                stats.overruns += 1
                t0 -= slack  # re-anchor: simulated time slips behind the wall clock rather than racing to catch up
                world.lost(-slack)  # ... but the mobile bases make it up
        return stats

    def publish_states(self) -> None:
        world = self._entered_world()
        for a in self.cell.arms:
            q, dq = world.joint_state(a.name)
            pub = self.pub_state[a.name]
            if not (np.all(np.isfinite(q)) and np.all(np.isfinite(dq))):
                # physics gone wrong: say so rather than publish what no consumer may take (or stop the loop)
                self.stats.non_finite_states += 1
                if self.stats.non_finite_states == 1:
                    log.error("arm %s: pybullet's joint state is not finite; not published", a.name)
                continue
            pub.put(
                JointState(
                    header=pub.next_header(), arm=a.name, names=list(a.joint_names), q=q.tolist(), dq=dq.tolist()
                )
            )
            self.stats.states_published += 1

    def publish_diagnostics(self) -> SimulatorDiagnostics:
        # what never became a command: over the size bound, or not a JointCommand
        stats = [sub.stats for sub in self.sub_commands.values()]
        oversized = sum(s.oversized for s in stats)
        undecodable = {"oversized": oversized, "undecodable": sum(s.decode_errors for s in stats) - oversized}
        last_error = next((s.last_error for s in stats if s.last_error), None)
        diag = SimulatorDiagnostics(
            header=self.pub_diagnostics.next_header(),
            applied=self.inbox.accepted,
            refused=self.inbox.rejected | {k: n for k, n in undecodable.items() if n},
            last_refusal=(self.inbox.last_refusal or last_error or "")[:MAX_DETAIL_LENGTH] or None,
        )
        self.pub_diagnostics.put(diag)
        return diag

    def _report(self) -> None:
        s, world = self.stats, self.world
        busy = s.busy_percentiles_us()
        log.info(
            "stopped after %d steps (%.2f s simulated): %d state messages, %d commands applied "
            "(refused: %s), %d overruns; tick busy time us %s",
            s.steps,
            world.time if world is not None else 0.0,
            s.states_published,
            s.commands_applied,
            self.inbox.rejected or "none",
            s.overruns,
            ", ".join(f"{k} {v:.0f}" for k, v in busy.items()) or "n/a",
        )


def main(config: SimulatorConfig, *, duration_s: float | None = None) -> SimStats:
    """Run the simulator until SIGINT/SIGTERM or ``duration_s``; returns its counters."""
    with Lifecycle(duration_s) as life, Simulator(config) as sim:
        freeze_heap()
        sim.serve(life)
    return sim.stats


def _initial_q(items: list[str], parser: argparse.ArgumentParser) -> dict[str, list[float]] | None:
    if not items:
        return None
    out = {}
    for item in items:
        arm, sep, values = item.partition("=")
        try:
            if not sep:
                raise ValueError
            out[arm] = [float(v) for v in values.split(",")]
        except ValueError:
            parser.error(f"--initial-q takes ARM=q1,q2,... (rad, the cell's joint order), got {item!r}")
    return out


def _parse_args(argv=None) -> tuple[SimulatorConfig, argparse.Namespace]:
    parser = argparse.ArgumentParser(
        prog="python -m services.simulator.service",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--cell", required=True, help="cell name (cells/<name>.yaml) or path to a cell file")
    parser.add_argument("--gui", action="store_true", help="open pybullet's window (default: headless DIRECT)")
    parser.add_argument("--rate", type=float, default=DEFAULT_RATE_HZ, help="physics steps per second")
    parser.add_argument("--state-rate", type=float, default=DEFAULT_STATE_RATE_HZ, help="joint states per second")
    parser.add_argument(
        "--initial-q",
        action="append",
        default=[],
        metavar="ARM=Q1,Q2,...",
        help="start configuration of one arm, repeatable (default: the cell's rest_q)",
    )
    parser.add_argument("--no-gravity", action="store_true")
    add_run_arguments(parser)
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    config = config_from_args(
        parser,
        lambda: SimulatorConfig(
            cell=args.cell,
            rate_hz=args.rate,
            state_rate_hz=args.state_rate,
            gui=args.gui,
            gravity=not args.no_gravity,
            initial_q=_initial_q(args.initial_q, parser),
            bus=bus_config_from_args(args),
        ),
    )
    return config, args


if __name__ == "__main__":
    _config, _args = _parse_args()
    setup_logging(_args.log_level)
    try:
        main(_config, duration_s=_args.duration)
    except (CellFileError, WorldError, KeyError) as exc:
        raise SystemExit(f"simulator: error: {exc}") from None
