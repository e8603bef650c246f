"""Do the contact stops let go? The consumer attacks' upside-down payload target (tests/test_arm_contact_live.py)
against the live planner's commands offline (services/planner/service.py without a bus: the planner core, limiter,
velocity guard, both contact checks). From the arms on their grasp at home: upside-down targets until the first
arm-against-arm hold and ``extra`` seconds more, then home targets until the commands reach the solution, at most
``--limit`` seconds. Frame times are the rate's, stretched by |N(0, 1)| x ``--jitter`` (a loaded planner steps
late, never early), one seed a run. A run that does not get back within the limit is stuck: a safety stop that
never lets go.

    python -m analysis.contact_recovery [--rates 144 60] [--seeds 3] [--extra 0.3 3.0 0.1] [--jitter 1.0]

One JSON line a run, then the summary per rate (runs, stuck, seconds back: median and largest, holds).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
from dataclasses import asdict, dataclass

import numpy as np
import pinocchio as pin
from tqdm import tqdm

from kinematics.cell_model import CellModel
from services.planner.service import PlannerService, PlannerServiceConfig


@dataclass(frozen=True)
class Recovery:
    rate_hz: float
    extra_s: float
    seed: int
    attack_s: float  # upside-down targets until the first hold
    back_s: float | None  # home targets until the commands reached the solution; None: stuck
    contact_holds: int
    self_contact_holds: int
    lag_rad: float  # largest joint from the solution at the end


def upside_down(cell: CellModel) -> pin.SE3:
    """The consumer attacks' payload target: the home grasp turned half a turn about y."""
    home = cell.home
    return pin.SE3(home.rotation @ pin.AngleAxis(np.pi, np.array([0.0, 1.0, 0.0])).matrix(), home.translation)


def run(
    cell: CellModel, rate_hz: float, extra_s: float, seed: int, jitter: float = 1.0, limit_s: float = 60.0
) -> Recovery:
    svc = PlannerService(PlannerServiceConfig(cell=cell.config.name), cell=cell)
    svc.settle(cell.rest_q, payload=cell.home, stamp_ns=0)
    rng = np.random.default_rng(seed)
    now_ns = 0

    def step(pose: pin.SE3) -> np.ndarray:
        nonlocal now_ns
        dt = (1.0 + jitter * abs(rng.standard_normal())) / rate_hz
        now_ns += round(dt * 1e9)
        svc.planner.step(pose, dt, svc._base_dt(now_ns))
        return svc.next_command(now_ns)[0]

    bad, home = upside_down(cell), cell.home
    while svc.behind and now_ns < limit_s * 1e9:  # the start walk from rest onto the grasp, as live
        step(home)
    frames = 0
    while svc.contact_holds == 0 and frames < rate_hz * limit_s:
        step(bad)
        frames += 1
    attack_s = frames / rate_hz
    for _ in range(round(rate_hz * extra_s)):
        step(bad)
    t0, back = now_ns, None
    q = np.asarray(svc.q_command)
    while now_ns - t0 < limit_s * 1e9:
        q = step(home)
        if not svc.behind:
            back = (now_ns - t0) * 1e-9
            break
    solution = svc.planner.q
    assert solution is not None
    return Recovery(
        rate_hz, round(extra_s, 3), seed, attack_s, back, svc.contact_holds, svc.self_contact_holds,
        float(np.max(np.abs(q - solution))),
    )  # fmt: skip


def summary(runs: list[Recovery]) -> dict:
    back = [r.back_s for r in runs if r.back_s is not None]
    holds = [r.contact_holds + r.self_contact_holds for r in runs]
    return {
        "runs": len(runs), "stuck": len(runs) - len(back),
        "back_s_median": float(np.median(back)) if back else None, "back_s_max": max(back) if back else None,
        "holds_median": float(np.median(holds)), "holds_max": max(holds),
    }  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--cell", default="ur5_trio")
    p.add_argument("--rates", nargs="+", type=float, default=[144.0, 60.0])
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--extra", nargs=3, type=float, default=[0.3, 3.0, 0.1], metavar=("FROM", "TO", "STEP"))
    p.add_argument("--jitter", type=float, default=1.0)
    p.add_argument("--limit", type=float, default=60.0, help="seconds of home targets before a run counts as stuck")
    args = p.parse_args(argv)
    if not (args.seeds > 0 and args.jitter >= 0 and args.limit > 0 and all(r > 0 for r in args.rates)):
        p.error("--seeds, --limit and --rates must be positive, --jitter not negative")
    logging.getLogger("planner").setLevel(logging.ERROR)  # a hold's warning a run would drown the lines
    cell = CellModel.load(args.cell)
    a, b, s = args.extra
    extras = np.arange(a, b + s / 2, s)
    cases = [(r, e, k) for r in args.rates for e in extras for k in range(args.seeds)]
    runs = []
    for rate, extra, seed in tqdm(cases, desc="runs", file=sys.stderr):
        r = run(cell, rate, float(extra), seed, args.jitter, args.limit)
        runs.append(r)
        print(json.dumps(asdict(r)), flush=True)
    for rate in args.rates:
        print(json.dumps({"rate_hz": rate, **summary([r for r in runs if r.rate_hz == rate])}))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
