"""``python -m bench.recorder_profile``: where the recorder's time goes per message, stage by stage, and what a
second of 1 kHz headset input with every other topic costs it.

The stream is what the live pipeline puts on the bus while the payload moves (bench/recorder.py's: an offline
run of ``circle`` through the planner plus each arm's joint states at 250 Hz), with a controller state and a
payload target beside every planner step, as the bridge publishes them. Each message goes through the stages
of ``Recorder._record`` separately, timed with the thread's CPU clock (``time.thread_time_ns``; on the shared
machine wall time mostly measures preemption): ``to_bytes`` (the copy out of zenoh's buffer, on a real sample
of a real session), ``validate`` (the topic's pydantic model from the JSON), ``mcap_write`` (``write_json``:
the MCAP record into the open chunk, and every 256 KB the chunk closed, of which ``zstd`` is the compression),
and ``foxglove`` (the 3D channels' forward kinematics and transforms). A second of 1 kHz input is costed from
the per-topic figures at the rates the bench's pipeline runs at: 1000 controller states and up to 1000 payload
targets and planner steps a second (``--steps-per-s``), 750 joint states. Writes ``recorder_profile`` into
bench.json (other keys are kept).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from pathlib import Path

import zenoh

from foxglove_scene.log_sink import FoxgloveLog
from kinematics.cell_model import CellModel
from schemas.geometry import Pose
from schemas.messages import ControllerState, Header
from schemas.ranges import Frames, RateHz, Rounds
from schemas.topics import resolve, topic
from services.recorder.service import FOXGLOVE_PERIOD_NS
from services.runtime import mcap_log
from services.runtime.argtypes import ranged
from services.runtime.bus import BusConfig, open_session
from services.runtime.mcap_log import LogWriter

from .common import free_port
from .output import write_merged
from .recorder import live_like_stream

STAGES = ("to_bytes", "validate", "mcap_write", "zstd", "foxglove")
ROUNDS = 3
# Per second of 1 kHz headset input in the latency bench's pipeline (ur5_trio): what each topic puts on the bus.
PLANNER_TOPICS = ("command", "handle_target", "planner_diagnostics")


def with_controller_states(stream: list[tuple[str, bytes]], cell: str) -> list[tuple[str, bytes]]:
    """The stream with a controller state beside every payload target, as the bridge publishes them."""
    key = topic("controller").key(cell)
    out = []
    for k, payload in stream:
        out.append((k, payload))
        if k.endswith("/payload/target"):
            msg = ControllerState(
                header=Header(seq=len(out), stamp_ns=time.time_ns()),
                pose=Pose.from_xyz_quat((0.1, 0.2, 0.3), (0.0, 0.0, 0.0, 1.0)),
                grip=1.0,
                trigger=0.0,
                tracked=True,
                hand="right",
                sender_seq=len(out),
                sender_stamp_ns=time.time_ns(),
            )
            out.append((key, msg.model_dump_json().encode()))
    return out


class _Zstd:
    """Times the chunk compression of the LogWriters opened meanwhile (``mcap_log.chunk_compressor``'s, called
    as a chunk closes)."""

    def __init__(self) -> None:
        self.ns = 0
        self.chunks = 0
        self._make: Callable[[], Callable[[bytes], bytes]] = mcap_log.chunk_compressor

    def _timed(self) -> Callable[[bytes], bytes]:
        compress = self._make()

        def timed(data: bytes) -> bytes:
            t0 = time.thread_time_ns()
            out = compress(data)
            self.ns += time.thread_time_ns() - t0
            self.chunks += 1
            return out

        return timed

    def __enter__(self) -> _Zstd:
        mcap_log.chunk_compressor = self._timed
        return self

    def __exit__(self, *exc: object) -> None:
        mcap_log.chunk_compressor = self._make


def zenoh_samples(stream: list[tuple[str, bytes]]) -> list[zenoh.Sample]:
    """The stream as zenoh samples, put and received through a real session."""
    got: list[zenoh.Sample] = []
    with open_session(BusConfig(rendezvous=f"tcp/127.0.0.1:{free_port()}")) as session:
        sub = session.declare_subscriber("teleop/**", zenoh.handlers.FifoChannel(len(stream) + 10))
        for key, payload in stream:
            session.put(key, payload)
        deadline = time.monotonic() + 30
        while len(got) < len(stream) and time.monotonic() < deadline:
            sample = sub.try_recv()
            if sample is None:
                time.sleep(0.001)
            else:
                got.append(sample)
        sub.undeclare()
    if len(got) != len(stream):
        raise RuntimeError(f"only {len(got)} of {len(stream)} samples came back through zenoh")
    return got


def profile_round(cell_name: str, samples: list[zenoh.Sample], tmp: Path) -> dict[str, dict[str, int]]:
    """CPU ns per stage per topic for one pass over the samples, through a LogWriter like the recorder's."""
    cell = CellModel.load(cell_name)
    ns: dict[str, dict[str, int]] = defaultdict(lambda: dict.fromkeys(STAGES, 0))
    count: dict[str, int] = defaultdict(int)
    clock = time.thread_time_ns
    with (
        _Zstd() as zstd,
        LogWriter(tmp / "profile.mcap", cell.meta(), {"source": "bench"}, cell.urdf_texts()) as writer,
    ):
        fox = FoxgloveLog(writer, cell, start_ns=time.time_ns())
        t_ns = time.time_ns()
        for sample in samples:
            key = str(sample.key_expr)
            t, _, arm = resolve(key)
            stage = ns[t.name]
            count[t.name] += 1
            t0 = clock()
            payload = sample.payload.to_bytes()
            t1 = clock()
            msg = t.model.model_validate_json(payload)
            t2 = clock()
            z0 = zstd.ns
            writer.write_json(key, payload, t_ns)
            t3 = clock()
            z1 = zstd.ns
            fox.feed(t.name, arm, msg, t_ns)
            t4 = clock()
            stage["to_bytes"] += t1 - t0
            stage["validate"] += t2 - t1
            stage["mcap_write"] += t3 - t2 - (z1 - z0)
            stage["foxglove"] += t4 - t3 - (zstd.ns - z1)
            stage["zstd"] += zstd.ns - z0
        fox.finish()
    return {name: {**stages, "messages": count[name]} for name, stages in ns.items()}


def run(cell_name: str = "ur5_trio", steps: int = 1000, rounds: int = ROUNDS, steps_per_s: float = 1000.0) -> dict:
    with tempfile.TemporaryDirectory(prefix="bench-recorder-profile-") as d:
        tmp = Path(d)
        stream, _ = live_like_stream(cell_name, steps, tmp)
        stream = with_controller_states(stream, cell_name)
        samples = zenoh_samples(stream)
        results = []
        for k in range(rounds):
            results.append(profile_round(cell_name, samples, tmp))
            total = sum(sum(v for s, v in r.items() if s != "messages") for r in results[-1].values())
            print(f"recorder profile [{k + 1}/{rounds}]: {len(samples)} messages, {total / 1e6:.0f} ms CPU", flush=True)
    per_topic: dict[str, dict[str, float]] = {}
    for name in results[0]:
        n = results[0][name]["messages"]
        per_topic[name] = {s: statistics.median(r[name][s] for r in results) / n / 1e3 for s in STAGES}
        per_topic[name]["messages"] = n
    rates = khz_rates(cell_name, steps_per_s)
    # the recorder draws the 3D channels for at most one step and one payload target per FOXGLOVE_PERIOD_NS
    drawn = 1e9 / FOXGLOVE_PERIOD_NS
    n_arms = len(CellModel.load(cell_name).arms)
    fox_rates = rates | {
        "payload_target": min(rates["payload_target"], drawn),
        "command": n_arms * min(steps_per_s, drawn),
        "handle_target": n_arms * min(steps_per_s, drawn),
    }

    def cost(stage: str, rate: dict[str, float]) -> float:
        return sum(per_topic[t][stage] * r for t, r in rate.items() if t in per_topic) / 1e6

    by_stage = {s: cost(s, fox_rates if s == "foxglove" else rates) for s in STAGES}
    every_step = cost("foxglove", rates)
    n_all = sum(int(p["messages"]) for p in per_topic.values())
    return {
        "cell": cell_name,
        "messages": n_all,
        "rounds": rounds,
        "clock": "thread CPU time, median of the rounds",
        "us_per_message": {s: sum(p[s] * p["messages"] for p in per_topic.values()) / n_all for s in STAGES},
        "us_per_message_by_topic": {t: {k: round(v, 2) for k, v in p.items()} for t, p in per_topic.items()},
        "khz_input": {
            "messages_per_s": rates,
            "planner_steps_per_s": steps_per_s,
            "foxglove_drawn_per_s": drawn,
            "cpu_s_per_s_by_stage": by_stage,
            "cpu_s_per_s": sum(by_stage.values()),
            "cpu_s_per_s_drawing_every_step": sum(by_stage.values()) - by_stage["foxglove"] + every_step,
        },
    }


def khz_rates(cell_name: str, steps_per_s: float) -> dict[str, float]:
    """Messages a second per topic with 1 kHz headset input: what the bench's pipeline publishes."""
    n_arms = len(CellModel.load(cell_name).arms)
    return {
        "controller": 1000.0,
        "payload_target": min(1000.0, steps_per_s),
        "command": n_arms * steps_per_s,
        "handle_target": n_arms * steps_per_s,
        "planner_diagnostics": steps_per_s,
        "state": n_arms * 250.0,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.recorder_profile", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench/bench.json"))
    ap.add_argument("--cell", default="ur5_trio")
    ap.add_argument("--steps", type=ranged(Frames), default=1000, help="planner steps of the stream")
    ap.add_argument("--rounds", type=ranged(Rounds), default=ROUNDS)
    ap.add_argument("--steps-per-s", type=ranged(RateHz), default=1000.0, help="planner steps a second at 1 kHz input")
    args = ap.parse_args(argv)
    r = run(args.cell, args.steps, args.rounds, args.steps_per_s)
    write_merged(args.out, {"recorder_profile": r})
    print(f"recorder, us a message by stage ({r['messages']} messages, {r['cell']}):")
    print(f"{'topic':<22}" + "".join(f"{s:>11}" for s in STAGES) + f"{'messages':>10}")
    for t, p in r["us_per_message_by_topic"].items():
        print(f"{t:<22}" + "".join(f"{p[s]:>11.2f}" for s in STAGES) + f"{int(p['messages']):>10}")
    print(f"{'all':<22}" + "".join(f"{r['us_per_message'][s]:>11.2f}" for s in STAGES))
    k = r["khz_input"]
    print(
        f"1 kHz input ({sum(k['messages_per_s'].values()):.0f} messages/s): {k['cpu_s_per_s']:.3f} CPU s a second "
        f"(3D channels {k['foxglove_drawn_per_s']:.0f} steps/s; "
        f"every step: {k['cpu_s_per_s_drawing_every_step']:.3f}); "
        + ", ".join(f"{s} {v:.3f}" for s, v in k["cpu_s_per_s_by_stage"].items())
    )
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
