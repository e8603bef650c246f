"""Where the packet -> command time goes, from stamps the messages carry already (no service measures anything for
the bench, so the recorded bytes are the live ones): per followed target,

- ``bridge``: the packet's send stamp -> the payload target's header stamp (the UDP hop, the bridge's wait for a
  core, its socket read, decode, HMAC, filters, clutch; the header is stamped just before the target is built
  and put);
- ``to_planner``: the target's header stamp -> the step's command stamp, less the step itself (the target's
  build and put, its hop, the planner's wake, decode and workspace check);
- ``planner_step``: the step's own ``frame_time_us`` (its diagnostics);
- ``to_command``: the command stamp -> the step's last arm command here (the limiter, the velocity guard, the
  three commands built and put, their hop);
- ``target_hop``: beside them, the target's header stamp -> its arrival at this process's subscriber: a put and
  a hop as the planner gets it, without the planner;
- ``first_command``: the command stamp -> the step's first arm command here (the limiter, the guard, one command
  built and put, its hop): ``to_command`` less it is what the other arms' commands add.

The medians of the stages do not add up to the median of their sum exactly; ``sum_of_p50`` says how close.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

STAGES = ("bridge", "to_planner", "planner_step", "to_command")
REFERENCE = ("target_hop", "first_command")


def stage_samples(
    seqs: Iterable[int],
    origin: dict[int, int],
    target_stamp: dict[int, int],
    command_stamp: dict[int, int],
    frame_us: dict[int, float],
    command_rx: dict[int, int],
    target_rx: dict[int, int],
    first_command_rx: dict[int, int] | None = None,
) -> dict[str, np.ndarray]:
    """Each stage's durations [ns] over the target ``seqs`` that have every stamp. ``origin``: target seq -> its
    packet's send stamp; ``target_stamp``: -> its header stamp; ``command_stamp``: -> the header stamp of the
    first command of its step; ``frame_us``: -> that step's frame time [us]; ``command_rx``: -> the receive time
    of the step's last arm command here; ``target_rx``: -> the target's receive time here;
    ``first_command_rx``: -> the receive time of the step's first arm command here."""
    out: dict[str, list[float]] = {k: [] for k in STAGES + REFERENCE}
    for s in seqs:
        if not all(s in d for d in (origin, target_stamp, command_stamp, frame_us, command_rx)):
            continue
        step_ns = frame_us[s] * 1e3
        out["bridge"].append(target_stamp[s] - origin[s])
        out["to_planner"].append(command_stamp[s] - target_stamp[s] - step_ns)
        out["planner_step"].append(step_ns)
        out["to_command"].append(command_rx[s] - command_stamp[s])
        if s in target_rx:
            out["target_hop"].append(target_rx[s] - target_stamp[s])
        if first_command_rx and s in first_command_rx:
            out["first_command"].append(first_command_rx[s] - command_stamp[s])
    return {k: np.array(v, dtype=float) for k, v in out.items()}


def stage_figures(rounds: list[dict[str, np.ndarray]]) -> dict:
    """The stages' p50 and p99 [ms] over rounds (their samples pooled), and the sum of the four p50s."""
    figures: dict = {"what": __doc__.split("\n\n")[0].replace("\n", " ") if __doc__ else ""}
    for k in STAGES + REFERENCE:
        ms = np.concatenate([r[k] for r in rounds if k in r] or [np.array([])]) / 1e6
        figures[k] = {
            "p50": float(np.percentile(ms, 50)) if len(ms) else None,
            "p99": float(np.percentile(ms, 99)) if len(ms) else None,
            "samples": len(ms),
        }
    p50s = [figures[k]["p50"] for k in STAGES]
    figures["sum_of_p50"] = None if None in p50s else float(sum(p50s))
    return figures
