"""``python -m bench.long_log``: a long session log, made without a lab: the teleop trajectory through the planner
once, played back and forth for as long as asked, with each arm's joint states at the simulator's rate.

The planner runs once (``teleop`` on the cell, scenario D with the limiter: the live default) and its frames are
then played forward, backward, forward... so the commands stay continuous at the turns (a loop that jumped back
to the start would put a jump in every derivative the report takes). Per 1/144 s step: the payload target, each
arm's handle target and command (dq recomputed from the played q), the planner's diagnostics; between them each
arm's joint state at 250 Hz (the simulator's default), q interpolated between the commands around it. Stamps and
log times run on at the nominal rates from 0, steps and sequence numbers count on. Written with the project's
LogWriter (registry channels, no Foxglove channels), the JSON by pydantic-core as the replay's: one hour holds
about 6.8 M messages on ur5_trio (4.1 M planner messages, 2.7 M joint states).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from pydantic_core import to_json

from kinematics.cell_model import CellModel
from schemas.messages import JointState
from schemas.topics import topic
from services.planner.replay import replay
from services.runtime.mcap_log import LogWriter, read_log

RATE_HZ = 144.0
STATE_RATE_HZ = 250.0  # services/simulator/config.py's DEFAULT_STATE_RATE_HZ
NS = 1_000_000_000


_SOURCES: dict[str, tuple[dict, list[dict]]] = {}


def _source(cell: str, tmp: Path) -> tuple[dict, list[dict]]:
    """The run's metadata and, per planner frame, its messages as dicts (in the replay's order); one replay a
    cell per process."""
    if cell in _SOURCES:
        return _SOURCES[cell]
    path = tmp / "teleop.mcap"
    replay("teleop", cell, "D", path, progress=False, foxglove=False, limit_commands=True)
    log = read_log(path)
    frames: list[dict] = []
    for m in log.messages():
        if m.topic_name == "payload_target":
            frames.append({"payload": m.msg.model_dump(), "handles": [], "commands": []})
        elif m.topic_name == "handle_target":
            frames[-1]["handles"].append(m.msg.model_dump())
        elif m.topic_name == "command":
            frames[-1]["commands"].append(m.msg.model_dump())
        elif m.topic_name == "planner_diagnostics":
            frames[-1]["diag"] = m.msg.model_dump()
    _SOURCES[cell] = {"run": log.run_meta, "cell": log.cell_meta, "urdf": log.urdf_texts}, frames
    return _SOURCES[cell]


def write_long_log(
    out: Path, minutes: float, cell_name: str = "ur5_trio", log=print, progress_every_min: int = 1
) -> dict:
    cell = CellModel.load(cell_name)
    with tempfile.TemporaryDirectory(prefix="long_log_") as tmp:
        meta, frames = _source(cell_name, Path(tmp))
    n_steps = round(minutes * 60 * RATE_HZ)
    n_src = len(frames)
    arms = [a.name for a in cell.arms]
    payload_key, diag_key = topic("payload_target").key(cell_name), topic("planner_diagnostics").key(cell_name)
    keys = {kind: [topic(kind).key(cell_name, a) for a in arms] for kind in ("handle_target", "command", "state")}
    joint_names = [list(a.joint_names) for a in cell.arms]
    q_src = [np.array([f["commands"][i]["q"] for f in frames]) for i in range(len(arms))]
    run_meta = dict(meta["run"]) | {
        "trajectory": f"teleop_{minutes:g}min",
        "input": f"bench/long_log.py: teleop played back and forth for {minutes:g} min",
        "frames": str(n_steps),
        "source": "generated",
    }
    t0 = time.perf_counter()
    state_seq = 0
    next_state_ns = 0
    q_prev = [q[0] for q in q_src]
    with LogWriter(out, meta["cell"], run_meta, meta["urdf"]) as w:
        for k in range(n_steps):
            lap, j = divmod(k, n_src - 1)
            src = j if lap % 2 == 0 else n_src - 1 - j  # back and forth, each turn frame once
            f = frames[src]
            stamp = k * NS // int(RATE_HZ)
            header = {"seq": k, "stamp_ns": stamp}
            # joint states due before this step: q between the last command and this one
            while next_state_ns < stamp:
                frac = 1.0 - (stamp - next_state_ns) / (NS / RATE_HZ)
                for i, a in enumerate(arms):
                    q = q_prev[i] + frac * (q_src[i][src] - q_prev[i])
                    state = {
                        "header": {"seq": state_seq, "stamp_ns": next_state_ns},
                        "arm": a,
                        "names": joint_names[i],
                        "q": q.tolist(),
                        "dq": ((q_src[i][src] - q_prev[i]) * RATE_HZ).tolist(),
                    }
                    data = to_json(state)
                    if state_seq == 0:
                        _check(JointState, data)
                    w.write_json(keys["state"][i], data, next_state_ns)
                state_seq += 1
                next_state_ns = state_seq * NS // int(STATE_RATE_HZ)
            w.write_json(payload_key, to_json(f["payload"] | {"header": header}), stamp)
            for i in range(len(arms)):
                w.write_json(keys["handle_target"][i], to_json(f["handles"][i] | {"header": header, "step": k}), stamp)
                q = q_src[i][src]
                dq = (q - q_prev[i]) * RATE_HZ
                command = f["commands"][i] | {"header": header, "step": k, "q": q.tolist(), "dq": dq.tolist()}
                w.write_json(keys["command"][i], to_json(command), stamp)
                q_prev[i] = q
            w.write_json(diag_key, to_json(f["diag"] | {"header": header, "step": k}), stamp)
            if k and k % (progress_every_min * 60 * int(RATE_HZ)) == 0:
                log(f"long log: {k / RATE_HZ / 60:.0f} of {minutes:g} min ({time.perf_counter() - t0:.0f} s)")
        messages = sum(w.counts.values())
    return {
        "path": str(out),
        "minutes": minutes,
        "steps": n_steps,
        "messages": messages,
        "bytes": out.stat().st_size,
        "write_s": time.perf_counter() - t0,
    }


def _check(model, data: bytes) -> None:
    if model.model_validate_json(data).model_dump_json().encode() != data:
        raise AssertionError(f"{model.__name__}: generated JSON is not the model's")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.long_log", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--minutes", type=float, default=60.0)
    ap.add_argument("--cell", default="ur5_trio")
    ap.add_argument("--force", action="store_true")
    args = ap.parse_args(argv)
    if not (np.isfinite(args.minutes) and 0.1 <= args.minutes <= 24 * 60):
        ap.error(f"--minutes must be in [0.1, 1440], got {args.minutes}")
    if args.out.exists() and not args.force:
        ap.error(f"--out {args.out} exists; give --force to replace it")
    s = write_long_log(args.out, args.minutes, args.cell)
    print(
        f"long log: {s['path']}: {s['minutes']:g} min, {s['steps']} steps, {s['messages']} messages, "
        f"{s['bytes'] / 1e6:.0f} MB in {s['write_s']:.0f} s"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
