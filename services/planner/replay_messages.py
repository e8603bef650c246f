"""One offline replay frame's messages as JSON bytes, built without pydantic models.

Their values come from the planner in this process, not from outside, and building ~24 validated models a frame
(every Pose is three) cost a replay more than the planner step itself. Here each message is a plain dict in its
model's field order, serialised by pydantic-core's own ``to_json`` (the same number formatting as
``model_dump_json``), so a log reads byte for byte as one of validated messages. What validation would have
caught is checked here instead: every number finite (the models refuse NaN and inf). ``check_frame`` validates a
frame's messages against their models and compares the re-dump, which the replay does on its first frame and the
tests on every frame of a run, so a model that gains a field fails at once rather than writing stale messages.
"""

from __future__ import annotations

import math
from typing import Any

import pinocchio as pin
from pydantic import BaseModel
from pydantic_core import to_json

from schemas.messages import HandleTarget, JointCommand, PayloadTarget, PlannerDiagnostics

from .pose_conversions import MANIP_STEP


class NotFinite(ValueError):
    """A frame whose planner output holds NaN or inf; the message says which."""


def pose(values: list[float]) -> dict[str, Any]:
    x, y, z, qx, qy, qz, qw = values
    return {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def se3_values(m: pin.SE3) -> list[float]:
    """As pose_conversions.pose_of: the translation, and the quaternion of the rotation (x, y, z, w)."""
    return m.translation.tolist() + pin.Quaternion(m.rotation).coeffs().tolist()


def header(seq: int, stamp_ns: int) -> dict[str, int]:
    return {"seq": seq, "stamp_ns": stamp_ns}


def payload_target(h: dict, values: list[float], source: str, check: bool = True) -> bytes:
    """``check=False``: the caller has checked the values finite (a block at a time)."""
    if check:
        _finite(values, "payload target")
    return to_json({"header": h, "pose": pose(values), "source": source, "origin_stamp_ns": None})


def handle_target(h: dict, arm: str, values: list[float], step: int, check: bool = True) -> bytes:
    if check:
        _finite(values, f"handle target of {arm}")
    return to_json({"header": h, "arm": arm, "pose": pose(values), "step": step})


def joint_command(h: dict, arm: str, names: list[str], q: list[float], dq: list[float], scenario: str, step: int):
    """q and dq must be finite (the replay checks the whole command at once)."""
    return to_json(
        {
            "header": h,
            "arm": arm,
            "names": names,
            "q": q,
            "dq": dq,
            "scenario": scenario,
            "step": step,
            "target_seq": None,
            "origin_stamp_ns": None,
        }
    )


def diagnostics_of(
    h: dict,
    arms: list[str],
    manipulability: list[float],
    pos_err: list[float],
    rot_err: list[float],
    free_angle: list[float],
    iterations: list[int],
    choice: list[int],
    solve_time_s: float,
    frame_time_s: float,
    scenario: str,
    step: int,
    lag: float | None,
    check: bool = True,
) -> bytes:
    """As the live planner's (pose_conversions.arm_diagnostics), without the velocity guard's figures: a step's
    per-arm values (StepOutput's arrays as lists; ``choice`` the sign of its manip_choice). ``check=False``: the
    caller has checked every number finite, the times' microseconds too."""
    solve_us = float(solve_time_s * 1e6)
    frame_us = float(frame_time_s * 1e6)
    rows = []
    for arm, m, pos, rot, free, its, kind in zip(
        arms, manipulability, pos_err, rot_err, free_angle, iterations, choice
    ):
        if check:
            _finite([m, pos, rot, free], f"diagnostics of {arm}")
        rows.append(
            {
                "arm": arm,
                "manipulability": m,
                "pos_err_m": pos,
                "rot_err_rad": rot,
                "free_angle_rad": free,
                "iterations": int(its),
                "solve_time_us": solve_us,
                "manip_step": MANIP_STEP[kind],
            }
        )
    if check:
        _finite([frame_us, solve_us] + ([] if lag is None else [lag]), "diagnostics")
    return to_json(
        {
            "header": h,
            "step": step,
            "scenario": scenario,
            "frame_time_us": frame_us,
            "arms": rows,
            "guard_scale": 1.0,
            "guard_limited_total": 0,
            "contact_holds_total": 0,  # the live planner's arm-against-arm holds: offline nothing is held
            "self_contact_holds_total": 0,  # and its holds for an arm's own links
            "targets_clamped": 0,
            "targets_refused": 0,
            "reseeds": 0,
            "limiter_lag_rad": None if lag is None else float(lag),
        }
    )


MODELS: dict[str, type[BaseModel]] = {
    "payload_target": PayloadTarget,
    "handle_target": HandleTarget,
    "command": JointCommand,
    "planner_diagnostics": PlannerDiagnostics,
}


def check_message(topic_name: str, data: bytes) -> None:
    """``data`` is a valid message of the topic's model, and exactly what ``model_dump_json`` writes of it."""
    model = MODELS[topic_name]
    again = model.model_validate_json(data).model_dump_json().encode()
    if again != data:
        raise AssertionError(f"{topic_name}: replay's JSON {data[:200]!r} is not the model's {again[:200]!r}")


def _finite(values: list[float], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise NotFinite(f"{what} is not finite: {values}")
