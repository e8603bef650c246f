"""``python -m bench.latency``: end-to-end latency of the live pipeline, measured through real processes, on the
authenticated bus of ``make run`` and beside it on the open one, so what the logins cost is measured in one run.

    python -m bench.latency [--out out/bench/bench.json] [--seconds 4] [--rates 144 1000]
        [--bus-auth none usrpwd mtls] [--rounds 2]

The router, recorder, simulator, planner and input bridge run as processes on a private endpoint and UDP port, as
``services.launch`` starts them, once per bus (``--bus-auth``: ``none`` the open peer bus, ``usrpwd`` the logins
and rules of ``make run``, ``mtls`` the same over TLS with client certificates) and round, the buses alternating
so a burst of the shared machine's other work does not land on one bus only. A sender process plays a headset:
grip open, grab, a smooth motion for ``--seconds``, release, once at 144 Hz and once at 1 kHz. Every packet's
``sender_time_ns`` (``time.time_ns()``) comes back as the payload target's ``origin_stamp_ns`` and the joint
commands' too, so on one host clock:

- ``packet_to_command``: receive time of the joint command (a subscriber in this process, logged in as a second
  recorder; the last arm of the step to arrive) minus the packet's send time, over the targets the planner
  followed.
- ``packet_to_recorder``: the recorder's log time of the payload target minus the packet's send time.
- ``zenoh_hop``: one put of a ~300 B payload from this process (the replay role's login) to a subscriber in
  another (the recorder's), on the same bus in the same run: one hop between peers on the open bus, two through
  the router on the others.

Loss is counted, not guessed: ``packet_to_recorder.lost`` are payload targets the bridge published (its header
seq numbers are contiguous) that the recorder did not record; ``skipped_by_planner`` are targets the planner
never commanded because a newer one had arrived (it is latest-wins by design); ``packet_to_command.lost`` are
packets sent while grabbed that produced no payload target, plus targets that no command followed at all (not
even a newer one's). ``packets`` holds what was sent, and what the bridge accepted (its diagnostics).

Each bus's figures pool its rounds' samples (``by_bus_auth``); the top-level figures are those of ``make run``'s
bus (``bus_auth``), and ``auth_cost`` is each authenticated bus's p50 over the open bus's. Writes the top-level
key ``latency_ms`` of the output JSON and keeps every other key (``bench.run`` does the same with its own keys).
Timing is never pass/fail: the machine is shared; quote medians.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from schemas.options import Scenario
from schemas.ranges import Messages, RateHz, Rounds, SequenceNumber, TimeoutS
from services.launch import LaunchConfig, LaunchError, Pipeline, bus_argv, child_env, isolated_bridge_args, role_bus
from services.launch.config import BusAuth
from services.launch.pipeline import stop_announcer
from services.runtime.argtypes import ranged
from services.runtime.bus import BusConfig, add_bus_arguments, bus_config_from_args, open_session
from services.runtime.lifecycle import Lifecycle, freeze_heap

from .common import free_port
from .latency_cpu import BENCH, SENDER, Counters, pooled, read_counters, snapshot, window
from .latency_cpu import phase_figures as cpu_phase_figures
from .latency_floor import floor_figures, measure_floor, udp_relay, zenoh_relay
from .latency_stages import REFERENCE, STAGES, stage_figures, stage_samples
from .latency_stats import (  # noqa: F401  (grabbed_mask, phase_figures: the bench's tests read them here)
    BUS_AUTHS,
    NO_AUTH,
    ROUNDS,
    PhaseSamples,
    auth_cost,
    figures,
    grabbed_mask,
    hop_figures,
    phase_figures,
    phase_samples,
)
from .output import write_merged

CELL = "ur5_trio"
SCENARIO: Scenario = "C"
RATES_HZ = (144.0, 1000.0)
# issue 10's, the ratios within one run: at 1 kHz input, packet -> command p99 at most 20 ms and 3x the 144 Hz p99,
# the recorder's lag p99 at most 50 ms (packet -> recorder, and its own receive -> write), nothing lost between
# bridge and recorder; at 144 Hz, p50 within 1 ms of the floor (latency_floor.py) and p99 at most 7 ms.
TARGETS = {
    "packet_to_command_1khz_p99_ms": 20.0,
    "packet_to_command_1khz_p99_over_144hz_p99": 3.0,
    "recorder_lag_1khz_p99_ms": 50.0,
    "recorder_lost_1khz": 0,
    "packet_to_command_144hz_p50_over_floor_ms": 1.0,
    "packet_to_command_144hz_p99_ms": 7.0,
}
# A registered topic under a cell of its own: on the authenticated bus the rules allow it for the two logins the hop
# uses (replay writes payload targets, recorder reads them), and no service of the pipeline's cell subscribes to it.
HOP_CELL = "latency_hop"
HOP_KEY = f"teleop/{HOP_CELL}/payload/target"
HOP_WRITER, HOP_READER = "replay", "recorder"
HOP_PAYLOAD_BYTES = 300
DEFAULT_BUS: BusAuth = "usrpwd"  # make run's: the top-level figures
# Before the phases: each process's counters without packets (the simulator stepping, its states recorded).
IDLE_WINDOW_S = 1.0
# The sender's script around the motion: still with the grip open, the squeeze, ..., the release, still.
LEAD_IN_S, GRIP_RAMP_S, TAIL_S = 0.25, 0.1, 0.25
# Motion: x, y = A sin^2(pi t / T): starts and ends at rest, a few cm at about the speed of a careful carry.
AMPLITUDE_M, PERIODS_S, YAW_DEG = 0.04, (2.0, 3.0), 5.0


def rate_label(rate_hz: float) -> str:
    return f"{rate_hz / 1000:g}khz" if rate_hz >= 1000 else f"{rate_hz:g}hz"


def _log(text: str) -> None:
    print(f"latency: {text}", flush=True)


# --- the headset: a separate process, so its pacing never holds this process's GIL -----------------------------
def motion(seconds: float, rate_hz: float = 1000.0):
    """The payload's motion relative to home, as a Trajectory (imported lazily: the planner core's module)."""
    from kinematics.trajectory import Trajectory

    t = np.arange(0.0, seconds + 0.5 / rate_hz, 1.0 / rate_hz)
    p = np.zeros((len(t), 3))
    p[:, 0] = AMPLITUDE_M * np.sin(np.pi * t / PERIODS_S[0]) ** 2
    p[:, 1] = AMPLITUDE_M * np.sin(np.pi * t / PERIODS_S[1]) ** 2
    yaw = np.radians(YAW_DEG) * np.sin(np.pi * t / 2.5) ** 2
    q = np.stack([np.zeros_like(t), np.zeros_like(t), np.sin(yaw / 2), np.cos(yaw / 2)], axis=1)
    return Trajectory("latency", t, p, q)


def send_phase(
    to: tuple[str, int], rate_hz: float, seconds: float, first_seq: int, cell: str, go: Path | None = None
) -> dict:
    """Send one phase in real time; returns every packet's (seq, sender_time_ns, grip), and this process's CPU
    counters (latency_cpu.py) over the sending. With ``go``: once ready to send (imports done, the session
    started), write ``go`` + ".ready" and wait for ``go`` to exist, so whoever reads the pipeline's counters
    around the phase leaves this process's start-up out."""
    from schemas.cell import load_cell_file
    from services.input_bridge.frames import OperatorPlacement
    from services.input_bridge.headset_sim import OperatorScript, packet_for
    from services.input_bridge.protocol import encode_packet
    from services.input_bridge.transform import Transform

    home = Transform.from_placement(load_cell_file(cell).payload.home)
    script = OperatorScript(motion(seconds), home, lead_in_s=LEAD_IN_S, grip_ramp_s=GRIP_RAMP_S, tail_s=TAIL_S)
    period = 1.0 / rate_hz
    placement = OperatorPlacement()
    packets, seq, last_ns = [], first_seq, 0
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        session = _session(sock, to)
        freeze_heap()  # a full collection amid the phase would hold the packets back (lifecycle.freeze_heap)
        if go is not None:
            _wait_for_go(go)
        counters_before = read_counters(os.getpid())
        start = time.perf_counter()
        tick = 0
        while (t := time.perf_counter() - start) <= script.duration_s:
            sample = script.at(t)
            now_ns = max(time.time_ns(), last_ns + 1)  # unique: the stamp identifies the packet downstream
            packet = packet_for(sample, seq, now_ns, placement)
            sock.sendto(session.sign(packet) if session else encode_packet(packet), to)
            if session is not None:
                session.poll()  # after the send: the measured path is the packet's alone
            packets.append((seq, now_ns, float(packet.grip)))
            seq, last_ns = seq + 1, now_ns
            tick = max(tick + 1, int(t / period) + 1)  # a fixed grid; after a stall, the next due frame
            delay = start + tick * period - time.perf_counter()
            if delay > 0:
                time.sleep(delay)  # sleeping, never spinning: the receiving side shares the 2 cores
        elapsed = time.perf_counter() - start
        counters_after = read_counters(os.getpid())
    cpu = None if counters_before is None or counters_after is None else counters_after - counters_before
    return {
        "rate_hz": rate_hz,
        "achieved_hz": len(packets) / elapsed,
        "packets": packets,
        "counters": None if cpu is None else vars(cpu),
    }


def _wait_for_go(go: Path, timeout_s: float = 60.0) -> None:
    Path(f"{go}.ready").write_text("ready")
    deadline = time.monotonic() + timeout_s
    while not go.exists():
        if time.monotonic() > deadline:
            raise RuntimeError(f"no go ({go}) within {timeout_s:g} s")
        time.sleep(0.005)


def _session(sock: socket.socket, to: tuple[str, int]):
    """The bridge's session for the pairing code the bench gave it, to sign packets as a paired headset does (the
    session hello on the socket the packets go from); None without a code."""
    from services.input_bridge.pairing import ENV_VAR, derive_key
    from services.input_bridge.session import SessionClient

    code = os.environ.get(ENV_VAR)
    if not code:
        return None
    session = SessionClient(sock, to, derive_key(code))
    if not session.start(30.0):
        raise RuntimeError(f"no session reply from the bridge at {to[0]}:{to[1]}")
    return session


# --- the zenoh hop ---------------------------------------------------------------------------------------------
def hop_sink(bus: BusConfig, key: str, count: int, timeout_s: float, out: Path) -> None:
    """Another process's end of the hop: one-way latency of every sample (send stamp in its first field)."""
    latencies: list[int] = []
    with open_session(bus) as session:
        freeze_heap()

        def on_sample(sample) -> None:
            t = time.time_ns()
            stamp, seq, _ = sample.payload.to_bytes().split(b",", 2)
            if int(seq) >= 0:  # negative: warm-up
                latencies.append(t - int(stamp))

        sub = session.declare_subscriber(key, on_sample)
        deadline = time.monotonic() + timeout_s
        while len(latencies) < count and time.monotonic() < deadline:
            time.sleep(0.01)
        sub.undeclare()
    out.write_text(json.dumps({"latencies_ns": latencies}))


def measure_hop(
    session, sink_bus: BusConfig, run_dir: Path, count: int, rate_hz: float = 1000.0
) -> tuple[np.ndarray, int]:
    """(one-way latencies [ns], puts lost) of ``count`` puts from ``session`` to a sink process on ``sink_bus``."""
    out = run_dir / "hop.json"
    sink = _python(
        [
            "hop-sink",
            "--key",
            HOP_KEY,
            "--count",
            str(count),
            "--timeout",
            str(30 + count / rate_hz),
            "--result",
            str(out),
            *bus_argv(sink_bus),
        ],
        run_dir / "hop_sink.log",
        {},
    )
    try:
        pub = session.declare_publisher(HOP_KEY)
        deadline = time.monotonic() + 30
        while not pub.matching_status.matching:  # zenoh drops what is put before a subscriber is known
            if sink.poll() is not None or time.monotonic() > deadline:
                raise LaunchError(f"the hop sink did not come up; see {run_dir / 'hop_sink.log'}")
            time.sleep(0.02)
        pad = b"x" * HOP_PAYLOAD_BYTES
        for seq in range(-50, count):  # 50 warm-up puts: the first ones set up routes and buffers
            pub.put(f"{time.time_ns()},{seq},".encode() + pad[: HOP_PAYLOAD_BYTES - 30])
            time.sleep(1.0 / rate_hz)
        sink.wait(timeout=30 + count / rate_hz)
        pub.undeclare()
    finally:
        if sink.poll() is None:
            sink.kill()
            sink.wait()
    lat = np.array(json.loads(out.read_text())["latencies_ns"], dtype=float) if out.exists() else np.array([])
    return lat, int(count - len(lat))


def _python(args: list[str], log_path: Path, env: dict[str, str]) -> subprocess.Popen:
    with open(log_path, "wb") as f:
        return subprocess.Popen(
            [sys.executable, "-m", "bench.latency", *args],
            stdout=f,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=child_env(env),
        )


# --- the run ---------------------------------------------------------------------------------------------------
class _Collector:
    """This process's subscribers: callbacks only stamp and keep the raw payload (decoding happens afterwards),
    so a callback never delays the next sample's receive stamp."""

    def __init__(self, session, cell: str):
        self.commands: list[tuple[int, bytes]] = []
        self.targets: list[tuple[int, bytes]] = []
        self.diagnostics: list[bytes] = []
        self._subs = [
            session.declare_subscriber(
                f"teleop/{cell}/arm/*/command", lambda s: self.commands.append((time.time_ns(), s.payload.to_bytes()))
            ),
            session.declare_subscriber(
                f"teleop/{cell}/payload/target",
                lambda s: self.targets.append((time.time_ns(), s.payload.to_bytes())),
            ),
            session.declare_subscriber(
                f"teleop/{cell}/input/diagnostics", lambda s: self.diagnostics.append(s.payload.to_bytes())
            ),
        ]

    def bridge_counts_after(self, t_ns: int, timeout_s: float) -> tuple[int | None, int | None]:
        """(accepted, targets superseded) from the bridge's first diagnostics stamped after ``t_ns`` (they come
        every 1 s); (None, None) if none came."""
        from schemas.messages import BridgeDiagnostics

        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            for raw in list(self.diagnostics):
                d = BridgeDiagnostics.model_validate_json(raw)
                if d.header.stamp_ns > t_ns:
                    return d.accepted, d.counts.get("targets_superseded", 0)
            time.sleep(0.05)
        return None, None

    def undeclare(self) -> None:
        for s in self._subs:
            s.undeclare()


@dataclass
class BusRun:
    """One pipeline on one bus: each rate's samples, the hop's, the floor's three hops and the planner's step
    times at 144 Hz, and the recorder's lag (receive to write, its metadata)."""

    bus_auth: str
    phases: dict[str, PhaseSamples]
    hop: tuple[np.ndarray, int]
    up_s: float
    floor: tuple[np.ndarray, int] = (np.array([]), 0)
    step_us_144hz: np.ndarray = field(default_factory=lambda: np.array([]))
    recorder_lag_ms: dict[str, float] = field(default_factory=dict)
    stages: dict[str, dict[str, np.ndarray]] = field(default_factory=dict)  # per rate label (latency_stages.py)
    cpu: dict[str, dict] = field(default_factory=dict)  # per rate label (latency_cpu.py)


def measure(
    bus_auth: BusAuth,
    seconds: float = 4.0,
    rates_hz=RATES_HZ,
    hop_count: int = 3000,
    cell: str = CELL,
    run_dir: Path | None = None,
) -> BusRun:
    """Start the pipeline on ``bus_auth``'s bus, run the phases and the hop, stop it (recorder last), read the log."""
    from schemas.messages import ControllerState, JointCommand, PayloadTarget, PlannerDiagnostics
    from services.runtime.mcap_log import read_log

    with tempfile.TemporaryDirectory(prefix="latency_") as tmp:
        run_dir = Path(run_dir) if run_dir else Path(tmp)
        run_dir.mkdir(parents=True, exist_ok=True)
        udp_port = free_port(socket.SOCK_DGRAM)
        cfg = LaunchConfig(
            cell=cell,
            scenario=SCENARIO,
            udp_port=udp_port,
            bus=BusConfig(rendezvous=f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"),
            bus_auth=bus_auth,
            credentials=run_dir / "bus-credentials",
            wait_for_headset=True,
            bridge_args=tuple(isolated_bridge_args(run_dir / "bridge_state")),
        )
        mcap = run_dir / "latency.mcap"
        phases: list[dict] = []
        cpu: dict[str, dict] = {}
        t_setup = time.monotonic()
        with (
            Lifecycle(on_signal=stop_announcer(_log)) as life,
            Pipeline(cfg, run_dir, mcap=mcap, run_meta={"bench": "latency"}, life=life, say=_log) as pipeline,
            pipeline.open_session("recorder") as observer,
            pipeline.open_session(HOP_WRITER) as hop_writer,
        ):
            up_s = time.monotonic() - t_setup
            collector = _Collector(observer, cell)
            _log(f"pipeline up in {up_s:.1f} s on bus {pipeline.endpoint} (logins: {bus_auth})")
            pids = {n: c.proc.pid for n, c in pipeline.children.items() if c.proc is not None and c.running}
            pids[BENCH] = os.getpid()
            freeze_heap()  # this process stamps what arrives: no full collection of its imports amid a phase
            idle_start = snapshot(pids)
            time.sleep(IDLE_WINDOW_S)
            idle = window(idle_start, snapshot(pids))
            first_seq = 0
            for rate in rates_hz:
                phase = _run_phase(run_dir, rate, seconds, first_seq, udp_port, cell, pipeline.pairing, pids)
                cpu[rate_label(rate)] = cpu_phase_figures(phase.pop("cpu"), idle, len(phase["packets"]))
                # 0.1 s later than the last packet: a report stamped then has counted it (the bridge
                # reports once a second, between reads of its socket)
                accepted, superseded = collector.bridge_counts_after(phase["end_ns"] + 100_000_000, timeout_s=5.0)
                phase["accepted_total"], phase["superseded_total"] = accepted, superseded
                phases.append(phase)
                first_seq += len(phase["packets"])
                pipeline.check("died during the measurement")
                _log(
                    f"{rate_label(rate)}: sent {len(phase['packets'])} packets ({phase['achieved_hz']:.0f} Hz achieved)"
                )
            time.sleep(0.3)  # the last commands and targets still in flight
            floor = measure_floor(observer, _floor_relay(cfg, run_dir), run_dir, floor_count(phases))
            _log(f"floor: {len(floor[0])} samples over three hops")
            hop = measure_hop(hop_writer, role_bus(cfg, HOP_READER), run_dir, hop_count)
            _log(f"zenoh hop: {len(hop[0])} samples")
            collector.undeclare()

        log = read_log(mcap, topics=["payload_target", "controller", "planner_diagnostics"])
        controllers = {c.sender_stamp_ns for c in log.by_topic_as("controller", ControllerState)}
        recorder_meta = log.metadata.get("recorder", {})
        lag = {k[len("lag_ms_") :]: float(v) for k, v in recorder_meta.items() if k.startswith("lag_ms_")}
        # where a lag spike came from (services/recorder/service.py, RecorderStats)
        lag |= {
            f"{k[: -len('_us_max')]}_ms_max" if k.endswith("_us_max") else f"{k[: -len('_us')]}_ms": int(v) / 1e3
            for k, v in recorder_meta.items()
            if k in ("flush_us_max", "flush_cpu_us", "batch_us_max", "batch_cpu_us")
        }
        step_us = _step_times_us(log, phases, 144.0)
        targets = zip(log.by_topic_as("payload_target", PayloadTarget), log.log_times("payload_target"))
        # a target without an origin stamp (none from the bridge has one missing) cannot be timed
        recorded, target_stamp = {}, {}
        for t, log_ns in targets:
            if t.origin_stamp_ns is not None:
                recorded[t.header.seq] = (t.origin_stamp_ns, log_ns)
                target_stamp[t.header.seq] = t.header.stamp_ns
        seen = {s: o for s, (o, _) in recorded.items()}
        target_rx: dict[int, int] = {}
        for rx, raw in collector.targets:
            t = PayloadTarget.model_validate_json(raw)
            if t.origin_stamp_ns is not None:
                seen.setdefault(t.header.seq, t.origin_stamp_ns)
                target_stamp.setdefault(t.header.seq, t.header.stamp_ns)
                target_rx[t.header.seq] = rx
        first_rx: dict[tuple[int, str], int] = {}
        command_stamp: dict[int, int] = {}  # target seq -> its step's stamp (the first; catch-ups come later)
        step_of: dict[int, int] = {}
        for rx, raw in collector.commands:
            c = JointCommand.model_validate_json(raw)
            if c.target_seq is not None:
                if c.origin_stamp_ns is not None:
                    seen.setdefault(c.target_seq, c.origin_stamp_ns)
                key = (c.target_seq, c.arm)
                first_rx[key] = min(first_rx.get(key, rx), rx)  # catch-up commands repeat the last target_seq
                if c.header.stamp_ns < command_stamp.get(c.target_seq, c.header.stamp_ns + 1):
                    command_stamp[c.target_seq], step_of[c.target_seq] = c.header.stamp_ns, c.step
        arms = {a for _, a in first_rx}
        step_rx: dict[int, int] = {}
        step_first_rx: dict[int, int] = {}
        for (seq, _arm), rx in first_rx.items():
            step_rx[seq] = max(step_rx.get(seq, 0), rx)
            step_first_rx[seq] = min(step_first_rx.get(seq, rx), rx)
        complete = {s: rx for s, rx in step_rx.items() if all((s, a) in first_rx for a in arms)}
        frame_time_by_step = {
            d.step: d.frame_time_us for d in log.by_topic_as("planner_diagnostics", PlannerDiagnostics)
        }
        frame_us = {s: frame_time_by_step[k] for s, k in step_of.items() if k in frame_time_by_step}

    samples: dict[str, PhaseSamples] = {}
    stages: dict[str, dict[str, np.ndarray]] = {}
    previous_accepted = previous_superseded = 0
    for phase in phases:
        total, total_superseded = phase["accepted_total"], phase["superseded_total"]
        accepted = None if total is None else total - previous_accepted
        superseded = 0 if total_superseded is None else total_superseded - previous_superseded
        previous_accepted, previous_superseded = total or previous_accepted, total_superseded or previous_superseded
        packets = [tuple(p) for p in phase["packets"]]
        ps = phase_samples(packets, seen, recorded, complete, superseded, controllers, accepted)
        ps.counts["accepted"] = accepted
        ps.counts["rate_hz"] = phase["rate_hz"]
        ps.counts["achieved_hz"] = phase["achieved_hz"]
        samples[rate_label(phase["rate_hz"])] = ps
        sent_ns = {ns for _, ns, _ in packets}
        mine = [s for s in complete if seen.get(s) in sent_ns]
        stages[rate_label(phase["rate_hz"])] = stage_samples(
            mine, seen, target_stamp, command_stamp, frame_us, complete, target_rx, step_first_rx
        )
    return BusRun(bus_auth, samples, hop, up_s, floor, step_us, lag, stages, cpu)


def floor_count(phases: list[dict]) -> int:
    """As many datagrams through the floor's hops as the 144 Hz phase sent packets (600 without one)."""
    return next((len(p["packets"]) for p in phases if p["rate_hz"] == 144.0), 600)


def _step_times_us(log, phases: list[dict], rate_hz: float) -> np.ndarray:
    """The planner's step times (its diagnostics) while the phase at ``rate_hz`` was sending."""
    from schemas.messages import PlannerDiagnostics

    phase = next((p for p in phases if p["rate_hz"] == rate_hz and p["packets"]), None)
    if phase is None:
        return np.array([])
    t0, t1 = phase["packets"][0][1], phase["end_ns"]
    diags = zip(log.by_topic_as("planner_diagnostics", PlannerDiagnostics), log.log_times("planner_diagnostics"))
    return np.array([d.frame_time_us for d, t in diags if t0 <= t <= t1], dtype=float)


def _floor_relay(cfg: LaunchConfig, run_dir: Path):
    """Starts one of the floor's relays as a process, logged in as the service whose hop it stands for."""
    roles = {"udp": "input_bridge", "zenoh": "planner"}

    def start(kind: str, ready: Path) -> subprocess.Popen:
        argv = ["floor-relay", "--kind", kind, "--ready", str(ready), "--seconds", "120"]
        return _python([*argv, *bus_argv(role_bus(cfg, roles[kind]))], run_dir / f"floor_{kind}.log", {})

    return start


def bus_figures(runs: list[BusRun]) -> dict:
    """One bus's figures, its rounds pooled, and each round's p50s beside them."""
    out: dict[str, Any] = {"packet_to_command": {}, "packet_to_recorder": {}, "packets": {}}
    for label in runs[0].phases:
        to_cmd, to_rec, counts = figures([r.phases[label] for r in runs if label in r.phases])
        out["packet_to_command"][label], out["packet_to_recorder"][label], out["packets"][label] = (
            to_cmd,
            to_rec,
            counts,
        )
    out["stages"] = {
        label: stage_figures([r.stages[label] for r in runs if label in r.stages]) for label in runs[0].phases
    }
    out["cpu_per_packet"] = {
        label: pooled([r.cpu[label] for r in runs if label in r.cpu]) for label in runs[0].phases if runs[0].cpu
    }
    out["zenoh_hop"] = hop_figures([r.hop for r in runs], HOP_PAYLOAD_BYTES, 1000.0)
    out["floor"] = floor_figures([r.floor for r in runs], [r.step_us_144hz for r in runs])
    lags = [r.recorder_lag_ms for r in runs if r.recorder_lag_ms]
    out["recorder_lag"] = {
        "what": "receive to write, every message of the run (the recorder's metadata); the worst round's",
        **{k: max(lag[k] for lag in lags) for k in ("p50", "p99", "max") if all(k in lag for lag in lags) and lags},
        # each round's: the writer's longest flush and longest batch (wall), each with its CPU time
        "writer_rounds": [
            {k: lag[k] for k in ("flush_ms_max", "flush_cpu_ms", "batch_ms_max", "batch_cpu_ms") if k in lag}
            for lag in lags
        ],
    }
    out["rounds"] = [
        {
            **{f"packet_to_command_{label}_p50": figures([ps])[0]["p50"] for label, ps in r.phases.items()},
            "zenoh_hop_p50": hop_figures([r.hop], HOP_PAYLOAD_BYTES, 1000.0)["p50"],
            "floor_p50": floor_figures([r.floor], [r.step_us_144hz])["p50"],
            "recorder_lag_p99": r.recorder_lag_ms.get("p99"),
            "pipeline_up_s": round(r.up_s, 1),
        }
        for r in runs
    ]
    return out


def warm_kernels(cell: str) -> None:
    """Fill numba's kernel cache before the first round: after a checkout that changed a kernel file the planner
    compiles every kernel on its first start (60-100 s here), past the round's 60 s wait for the sender's go, and
    that round measured nothing. The planner's own standby warm-up, in a process of its own as the service's."""
    _log("loading the planner's compiled kernels (they compile first, about a minute, after a kernel change)")
    code = "import sys; from services.planner.service import warm_up; warm_up(sys.argv[1:])"
    argv = [sys.executable, "-c", code, "--cell", cell, "--scenario", SCENARIO]
    done = subprocess.run(argv, env=child_env(), capture_output=True, text=True, timeout=600, check=False)
    if done.returncode != 0:
        raise LaunchError(f"the planner's warm-up failed (exit {done.returncode}): {done.stderr.strip()[-500:]}")


def run(
    seconds: float = 4.0,
    rates_hz=RATES_HZ,
    hop_count: int = 3000,
    cell: str = CELL,
    keep_dir: Path | None = None,
    bus_auths: tuple[BusAuth, ...] = BUS_AUTHS,
    rounds: int = ROUNDS,
) -> dict:
    """The pipeline on each bus in ``bus_auths``, ``rounds`` times alternating; the pooled figures per bus, the
    default bus's at the top level, and the logins' cost."""
    if not bus_auths or rounds < 1:
        raise ValueError("the latency bench needs at least one bus and one round")
    warm_kernels(cell)
    load_before = _load()
    runs: dict[str, list[BusRun]] = {b: [] for b in bus_auths}
    for k in range(rounds):
        for bus in bus_auths:
            _log(f"round {k + 1}/{rounds}: the pipeline on bus '{bus}'")
            run_dir = None if keep_dir is None else Path(keep_dir) / f"{bus}_{k + 1}"
            runs[bus].append(measure(bus, seconds, rates_hz, hop_count, cell, run_dir))
    by_bus = {b: bus_figures(rs) for b, rs in runs.items()}
    top = DEFAULT_BUS if DEFAULT_BUS in by_bus else bus_auths[0]
    result: dict[str, Any] = {k: v for k, v in by_bus[top].items() if k != "rounds"}
    result["bus_auth"] = top
    result["by_bus_auth"] = by_bus
    result["auth_cost"] = auth_cost(by_bus)
    result["config"] = {
        "cell": cell,
        "scenario": SCENARIO,
        "seconds_per_rate": seconds,
        "rates_hz": list(rates_hz),
        "bus_auths": list(bus_auths),
        "rounds": rounds,
        "pooling": "per bus, every round's samples together; rounds alternate between the buses",
        "auth_cost": f"p50 on the bus / p50 on the open bus ('{NO_AUTH}')",
        "motion": f"x, y = {AMPLITUDE_M} m sin^2(pi t / T), T = {PERIODS_S} s, yaw {YAW_DEG} deg; grab after "
        f"{LEAD_IN_S + GRIP_RAMP_S} s",
        "clock": "time.time_ns() on one host: packet send stamp -> command receive stamp (this process) / "
        "recorder log time",
        "command_time": "the step's last arm command to arrive; catch-up repeats of a target are not counted",
        "hop": f"{HOP_WRITER} login in this process -> {HOP_READER} login in another, key {HOP_KEY}",
        "processes": [
            "router (not on 'none')",
            "recorder",
            "simulator",
            "planner",
            "input_bridge",
            "sender",
            "hop_sink",
            "this (subscriber)",
        ],
        # the figures depend on what else runs on the cores: the load average before and after says how busy
        "load_avg_before": load_before,
        "load_avg_after": _load(),
    }
    result["targets"] = TARGETS
    result["meets_targets"] = _meets(result)
    return result


def _meets(result: dict) -> dict:
    """Each target of TARGETS: True or False, or None when the run did not measure it."""

    def get(*path):
        value = result
        for key in path:
            if not isinstance(value, dict) or value.get(key) is None:
                return None
            value = value[key]
        return value

    def at_most(value, limit):
        return None if value is None else bool(value <= limit)

    khz_p99, hz_p99 = get("packet_to_command", "1khz", "p99"), get("packet_to_command", "144hz", "p99")
    hz_p50, floor = get("packet_to_command", "144hz", "p50"), get("floor", "p50")
    rec_p99, lag_p99 = get("packet_to_recorder", "1khz", "p99"), get("recorder_lag", "p99")
    return {
        "packet_to_command_1khz_p99_ms": at_most(khz_p99, TARGETS["packet_to_command_1khz_p99_ms"]),
        "packet_to_command_1khz_p99_over_144hz_p99": None
        if khz_p99 is None or not hz_p99
        else at_most(khz_p99 / hz_p99, TARGETS["packet_to_command_1khz_p99_over_144hz_p99"]),
        "recorder_lag_1khz_p99_ms": None
        if rec_p99 is None or lag_p99 is None
        else at_most(max(rec_p99, lag_p99), TARGETS["recorder_lag_1khz_p99_ms"]),
        "recorder_lost_1khz": None
        if get("packet_to_recorder", "1khz", "lost") is None
        else get("packet_to_recorder", "1khz", "lost") == 0,
        "packet_to_command_144hz_p50_over_floor_ms": None
        if hz_p50 is None or floor is None
        else at_most(hz_p50 - floor, TARGETS["packet_to_command_144hz_p50_over_floor_ms"]),
        "packet_to_command_144hz_p99_ms": at_most(hz_p99, TARGETS["packet_to_command_144hz_p99_ms"]),
    }


def _run_phase(
    run_dir: Path,
    rate: float,
    seconds: float,
    first_seq: int,
    udp_port: int,
    cell: str,
    pairing: dict[str, str],
    pids: dict[str, int],
) -> dict:
    """One sender's phase; its packets, and every process's counters over it (``cpu``, latency_cpu.window)."""
    out = run_dir / f"sender_{rate_label(rate)}.json"
    go = run_dir / f"sender_{rate_label(rate)}.go"
    proc = _python(
        [
            "send",
            "--to",
            f"127.0.0.1:{udp_port}",
            "--rate",
            str(rate),
            "--seconds",
            str(seconds),
            "--first-seq",
            str(first_seq),
            "--cell",
            cell,
            "--result",
            str(out),
            "--go",
            str(go),
        ],
        run_dir / f"sender_{rate_label(rate)}.log",
        pairing,
    )
    try:
        deadline = time.monotonic() + 60
        while not Path(f"{go}.ready").exists() and proc.poll() is None and time.monotonic() < deadline:
            time.sleep(0.005)
        before = snapshot(pids)
        go.write_text("go")
        rc = proc.wait(timeout=60 + 2 * seconds)  # it writes its result and exits right after its last packet
        after = snapshot(pids)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if rc != 0 or not out.exists():
        raise LaunchError(
            f"the {rate_label(rate)} sender failed (exit {rc}); see {run_dir / f'sender_{rate_label(rate)}.log'}"
        )
    phase = json.loads(out.read_text())
    phase["cpu"] = window(before, after)
    if phase.get("counters"):
        phase["cpu"]["by_process"][SENDER] = Counters(**phase.pop("counters"))
    phase["end_ns"] = phase["packets"][-1][1] if phase["packets"] else time.time_ns()
    return phase


def _load() -> list[float] | None:
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else None


def table(latency: dict) -> str:
    def f(v):
        return "n/a" if v is None else f"{v:.3f}"

    rows = [
        f"{'path':<20} {'rate':>6} {'p50 ms':>8} {'p99 ms':>8} {'samples':>8} {'lost':>5} {'skipped':>8} "
        f"{'sent':>6} {'accepted':>8} {'sent Hz':>8}"
    ]
    for path in ("packet_to_command", "packet_to_recorder"):
        for label, r in latency[path].items():
            pk = latency["packets"][label]
            accepted = "n/a" if pk["accepted"] is None else pk["accepted"]
            rows.append(
                f"{path:<20} {label:>6} {f(r['p50']):>8} {f(r['p99']):>8} {r['samples']:>8} {r['lost']:>5} "
                f"{r.get('skipped_by_planner', ''):>8} {pk['sent']:>6} {accepted:>8} "
                f"{pk['achieved_hz']:>8.0f}"
            )
    hop = latency["zenoh_hop"]
    rows.append(
        f"{'zenoh_hop':<20} {hop['rate_hz']:>5g}h {f(hop['p50']):>8} {f(hop['p99']):>8} {hop['samples']:>8} "
        f"{hop['lost']:>5}"
    )
    floor = latency.get("floor", {})
    hops = floor.get("three_hops", {})
    if hops:
        rows.append(
            f"{'floor: three hops':<20} {'144hz':>6} {f(hops['p50']):>8} {f(hops['p99']):>8} {hops['samples']:>8} "
            f"{hops['lost']:>5}; paced planner step p50 {f(floor['paced_step']['p50'])} ms; floor {f(floor['p50'])} ms"
        )
    for label, st in latency.get("stages", {}).items():
        rows.append(
            f"stages {label} p50 ms: "
            + ", ".join(f"{k} {f(st[k]['p50'])}" for k in (*STAGES, *REFERENCE))
            + f"; sum {f(st['sum_of_p50'])}"
        )
    for label, cpu in latency.get("cpu_per_packet", {}).items():
        med = cpu["median_of_rounds"]
        for key, what in (
            ("cpu_us_over_idle", "CPU us"),
            ("wait_us", "run-queue wait us"),
            ("wakeups_over_idle", "wake-ups"),
        ):
            rows.append(
                f"{label} {what} a packet (median of {cpu['rounds']} rounds): "
                + ", ".join(f"{n} {f(v.get(key, v.get(key.replace('_over_idle', ''))))}" for n, v in med.items())
            )
    lag = latency.get("recorder_lag", {})
    if "p99" in lag:
        rows.append(
            f"recorder lag (receive -> write, worst round): p50 {f(lag['p50'])} p99 {f(lag['p99'])} "
            f"max {f(lag['max'])} ms; the writer's longest flush / batch (wall, CPU) ms per round: "
            + "; ".join(
                f"{f(w.get('flush_ms_max'))}, {f(w.get('flush_cpu_ms'))} / {f(w.get('batch_ms_max'))}, "
                f"{f(w.get('batch_cpu_ms'))}"
                for w in lag.get("writer_rounds", [])
            )
        )
    for label, r in latency["packet_to_command"].items():
        if r.get("superseded_by_bridge"):
            rows.append(
                f"{label}: {r['superseded_by_bridge']} targets superseded in the bridge (latest wins), not lost"
            )
    rows.append(
        f"targets {latency['targets']}; meets: {latency['meets_targets']}; load average before/after "
        f"{latency['config']['load_avg_before']} / {latency['config']['load_avg_after']}"
    )
    rows.append(f"(above: bus '{latency.get('bus_auth')}'; p50 ms per bus, and over the open bus's:)")
    by_bus = latency.get("by_bus_auth", {})
    cost = latency.get("auth_cost", {})
    paths = [(p, label) for p in ("packet_to_command", "packet_to_recorder") for label in latency[p]]
    short = {"packet_to_command": "to command", "packet_to_recorder": "to recorder"}
    rows.append(
        f"{'bus':<8} " + " ".join(f"{short[p] + ' ' + label:>17}" for p, label in paths) + f" {'zenoh hop':>17}"
    )
    for bus, fig in by_bus.items():
        cells = []
        for path, label in paths:
            r = cost.get(bus, {}).get(f"{path}_{label}")
            cells.append(f"{f(fig[path][label]['p50'])}{'' if r is None else f' x{r:.2f}'}")
        r = cost.get(bus, {}).get("zenoh_hop")
        cells.append(f"{f(fig['zenoh_hop']['p50'])}{'' if r is None else f' x{r:.2f}'}")
        rows.append(f"{bus:<8} " + " ".join(f"{c:>17}" for c in cells))
    return "\n".join(rows)


def write_latency(path: Path, latency: dict) -> None:
    write_merged(path, {"latency_ms": latency})


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.latency", description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="command")
    ap.add_argument("--out", type=Path, default=Path("out/bench/bench.json"))
    ap.add_argument("--seconds", type=ranged(TimeoutS), default=4.0, help="seconds of motion per rate")
    ap.add_argument("--rates", type=ranged(RateHz), nargs="+", default=list(RATES_HZ), metavar="HZ")
    ap.add_argument("--hop-count", type=ranged(Messages), default=3000, help="puts for the zenoh hop (at 1 kHz)")
    ap.add_argument("--keep", type=Path, metavar="DIR", help="keep the runs' logs and process outputs in DIR")
    ap.add_argument(
        "--bus-auth",
        nargs="+",
        choices=BUS_AUTHS,
        default=list(BUS_AUTHS),
        help="the buses to run the pipeline on, alternating (default: all; 'none' is what the others are "
        "compared with)",
    )
    ap.add_argument(
        "--rounds", type=ranged(Rounds), default=ROUNDS, help="rounds over the buses (samples pooled per bus)"
    )
    # the two helper processes the bench starts itself
    send = sub.add_parser("send", help=argparse.SUPPRESS)
    send.add_argument("--to", required=True)
    send.add_argument("--rate", type=ranged(RateHz), required=True)
    send.add_argument("--seconds", type=ranged(TimeoutS), required=True)
    send.add_argument("--first-seq", type=ranged(SequenceNumber), default=0)
    send.add_argument("--cell", default=CELL)
    send.add_argument("--result", type=Path, required=True)
    send.add_argument("--go", type=Path, help="wait for this file before sending (see send_phase)")
    relay = sub.add_parser("floor-relay", help=argparse.SUPPRESS)
    relay.add_argument("--kind", choices=("udp", "zenoh"), required=True)
    relay.add_argument("--ready", type=Path, required=True)
    relay.add_argument("--seconds", type=ranged(TimeoutS), required=True)
    add_bus_arguments(relay)
    sink = sub.add_parser("hop-sink", help=argparse.SUPPRESS)
    sink.add_argument("--key", required=True)
    sink.add_argument("--count", type=ranged(Messages), required=True)
    sink.add_argument("--timeout", type=ranged(TimeoutS), required=True)
    sink.add_argument("--result", type=Path, required=True)
    add_bus_arguments(sink)
    args = ap.parse_args(argv)

    if args.command == "send":
        host, _, port = args.to.rpartition(":")
        result = send_phase((host, int(port)), args.rate, args.seconds, args.first_seq, args.cell, args.go)
        args.result.write_text(json.dumps(result))
        return 0
    if args.command == "floor-relay":
        (udp_relay if args.kind == "udp" else zenoh_relay)(bus_config_from_args(args), args.ready, args.seconds)
        return 0
    if args.command == "hop-sink":
        hop_sink(bus_config_from_args(args), args.key, args.count, args.timeout, args.result)
        return 0
    if not 0 < args.seconds <= 600 or not 1 <= args.hop_count <= 1_000_000 or not 1 <= args.rounds <= 20:
        ap.error("--seconds must be in (0, 600], --hop-count in [1, 1e6], --rounds in [1, 20]")
    try:
        latency = run(
            args.seconds,
            tuple(args.rates),
            args.hop_count,
            keep_dir=args.keep,
            bus_auths=tuple(dict.fromkeys(args.bus_auth)),
            rounds=args.rounds,
        )
    except LaunchError as e:
        print(f"latency: error: {e}", file=sys.stderr)
        return 1
    write_latency(args.out, latency)
    print(table(latency))
    print(f"wrote latency_ms into {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
