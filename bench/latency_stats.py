"""The latency bench's arithmetic, apart from its processes: one phase's samples and counts, the same pooled over
rounds, and what the bus's logins cost (each bus's median over the open bus's).

Everything here is plain numpy on what the run collected, so it is tested without a pipeline.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from services.input_bridge.grab import grip_holds
from services.launch.config import BusAuth

NO_AUTH = "none"  # the open peer bus the others are compared with
# The buses the bench runs the pipeline on (services/launch/bus.py), in the order the rounds alternate them, and
# how many rounds: a single round on this shared machine moved by up to 50 %.
BUS_AUTHS: tuple[BusAuth, ...] = ("none", "usrpwd", "mtls")
ROUNDS = 2
COUNTED = (
    "sent",
    "sent_grabbed",
    "targets_published",
    "targets_superseded",
    "targets_recorded",
    "targets_commanded",
    "controllers_recorded",
)


def stats_ms(ns) -> dict:
    if len(ns) == 0:
        return {"p50": None, "p99": None, "mean": None}
    ms = np.asarray(ns, dtype=float) / 1e6
    return {"p50": float(np.percentile(ms, 50)), "p99": float(np.percentile(ms, 99)), "mean": float(ms.mean())}


def grabbed_mask(grips: list[float]) -> np.ndarray:
    """Which packets the bridge's clutch (its hysteresis, BridgeConfig defaults) holds the payload on."""
    held, out = False, []
    for g in grips:
        held = grip_holds(g, held)
        out.append(held)
    return np.array(out, dtype=bool)


@dataclass
class PhaseSamples:
    """One phase at one packet rate: the raw latencies [ns] and what was lost, skipped and counted."""

    to_command: np.ndarray
    to_recorder: np.ndarray
    command_lost: int
    skipped_by_planner: int
    recorder_lost: int
    counts: dict = field(default_factory=dict)
    superseded_by_bridge: int = 0


def phase_samples(
    packets: list[tuple[int, int, float]],
    targets_seen: dict[int, int],
    recorded: dict[int, tuple[int, int]],
    command_rx: dict[int, int],
    superseded: int = 0,
    controllers_recorded: set[int] | None = None,
    accepted: int | None = None,
) -> PhaseSamples:
    """``packets``: (seq, sender_time_ns, grip) as sent. ``targets_seen``: payload target seq -> origin_stamp_ns for
    every target anyone saw (this process's subscriber, the recorder, the commands). ``recorded``: target seq ->
    (origin_stamp_ns, log_time_ns) from the recorder's log. ``command_rx``: target seq -> receive time of the step's
    last arm command here. All three may hold other phases' targets: a phase owns the targets whose origin is
    one of its packets. ``superseded``: grabbed samples whose target the bridge replaced by a newer one of the
    same turn (latest wins; its diagnostics count them), so never published and not lost.
    ``controllers_recorded``: the sender stamps of the controller states in the recorder's log, every accepted
    sample's (``accepted``, from the bridge's diagnostics): each one missing is lost between bridge and recorder."""
    sent_ns = {ns for _, ns, _ in packets}
    grabbed = grabbed_mask([g for *_, g in packets])
    mine = sorted(s for s, origin in targets_seen.items() if origin in sent_ns)
    # the bridge numbers its targets without gaps: everything between this phase's first and last was published
    published = list(range(mine[0], mine[-1] + 1)) if mine else []
    rec = [s for s in published if s in recorded]
    commanded = [s for s in published if s in command_rx]
    last_commanded = commanded[-1] if commanded else None
    skipped = sum(1 for s in published if s not in command_rx and last_commanded is not None and s < last_commanded)
    never_followed = sum(1 for s in published if last_commanded is None or s > last_commanded)
    no_target = max(0, int(grabbed.sum()) - len(published) - superseded)
    controllers = None if controllers_recorded is None else sum(1 for ns in sent_ns if ns in controllers_recorded)
    controllers_lost = 0 if controllers is None or accepted is None else max(0, accepted - controllers)
    counts = {
        "sent": len(packets),
        "sent_grabbed": int(grabbed.sum()),
        "targets_published": len(published),
        "targets_superseded": superseded,
        "targets_recorded": len(rec),
        "targets_commanded": len(commanded),
    }
    if controllers is not None:
        counts["controllers_recorded"] = controllers
    return PhaseSamples(
        to_command=np.array([command_rx[s] - targets_seen[s] for s in commanded], dtype=float),
        to_recorder=np.array([recorded[s][1] - recorded[s][0] for s in rec], dtype=float),
        command_lost=no_target + never_followed,
        skipped_by_planner=skipped,
        recorder_lost=len(published) - len(rec) + controllers_lost,
        counts=counts,
        superseded_by_bridge=superseded,
    )


def phase_figures(
    packets: list[tuple[int, int, float]],
    targets_seen: dict[int, int],
    recorded: dict[int, tuple[int, int]],
    command_rx: dict[int, int],
) -> tuple[dict, dict, dict]:
    """One phase's (packet_to_command, packet_to_recorder, packets) figures (see :func:`phase_samples`)."""
    return figures([phase_samples(packets, targets_seen, recorded, command_rx)])


def figures(rounds: list[PhaseSamples]) -> tuple[dict, dict, dict]:
    """(packet_to_command, packet_to_recorder, packets) of one rate, its rounds' samples pooled and counts summed."""
    to_cmd = np.concatenate([r.to_command for r in rounds]) if rounds else np.array([])
    to_rec = np.concatenate([r.to_recorder for r in rounds]) if rounds else np.array([])
    counts: dict = {
        key: sum(r.counts.get(key, 0) for r in rounds) for key in COUNTED if any(key in r.counts for r in rounds)
    }
    if any("accepted" in r.counts for r in rounds):
        accepted = [r.counts.get("accepted") for r in rounds]
        counts["accepted"] = None if None in accepted else sum(accepted)
    if rounds and "rate_hz" in rounds[0].counts:
        counts["rate_hz"] = rounds[0].counts["rate_hz"]
        counts["achieved_hz"] = float(np.mean([r.counts["achieved_hz"] for r in rounds]))
    return (
        {
            **stats_ms(to_cmd),
            "samples": len(to_cmd),
            "lost": sum(r.command_lost for r in rounds),
            "skipped_by_planner": sum(r.skipped_by_planner for r in rounds),
            "superseded_by_bridge": sum(r.superseded_by_bridge for r in rounds),
        },
        {**stats_ms(to_rec), "samples": len(to_rec), "lost": sum(r.recorder_lost for r in rounds)},
        counts,
    )


def hop_figures(rounds: list[tuple[np.ndarray, int]], payload_bytes: int, rate_hz: float) -> dict:
    """The zenoh hop over rounds of (one-way latencies [ns], puts lost)."""
    lat = np.concatenate([ns for ns, _ in rounds]) if rounds else np.array([])
    return {
        **stats_ms(lat),
        "samples": len(lat),
        "lost": int(sum(lost for _, lost in rounds)),
        "payload_bytes": payload_bytes,
        "rate_hz": rate_hz,
    }


def auth_cost(by_bus: dict[str, dict]) -> dict[str, dict[str, float | None]]:
    """Each authenticated bus's p50 over the open bus's, per path and rate: 1.0 costs nothing, 1.2 is 20 % slower."""
    base = by_bus.get(NO_AUTH)
    if base is None:
        return {}

    def ratio(a, b):
        return None if a is None or b in (None, 0) else a / b

    out: dict[str, dict[str, float | None]] = {}
    for bus, fig in by_bus.items():
        if bus == NO_AUTH:
            continue
        r: dict[str, float | None] = {}
        for path in ("packet_to_command", "packet_to_recorder"):
            for label, s in fig[path].items():
                r[f"{path}_{label}"] = ratio(s["p50"], base[path].get(label, {}).get("p50"))
        r["zenoh_hop"] = ratio(fig["zenoh_hop"]["p50"], base["zenoh_hop"]["p50"])
        out[bus] = r
    return out
