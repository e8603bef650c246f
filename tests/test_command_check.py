"""The command contract (kinematics/command_check.py) every consumer of joint commands follows: names, finite,
within the joint limits, within the per-command velocity bound of the last applied command; the planner's
guarded commands always pass."""

from __future__ import annotations

import numpy as np
import pytest

from kinematics.command_check import REASONS, CommandCheck
from services.planner.velocity_guard import VelocityGuard

MS = 1_000_000


def test_a_command_within_every_bound_is_applied_in_the_cell_joint_order(cell):
    check = CommandCheck(cell, cell.rest_q)
    a = cell.arms[0]
    # the signs take yumi_a's left gripper away from its right one (at rest their capsules are 22.4 mm apart; the
    # other signs bring them to 8.8 mm, under the cell's arm_contact minimum: tests/test_arm_contact.py)
    q = a.rest_q + 0.5 * a.velocity * check.max_step_s * np.where(np.arange(a.nq) % 2, -1.0, 1.0)
    v = check(a.name, list(a.joint_names)[::-1], q[::-1].tolist())
    assert v.accepted and np.array_equal(v.q, q) and np.array_equal(check.last(a.name), q)
    assert check.accepted == 1 and not check.refused


def test_each_kind_of_bad_command_is_refused_and_the_arm_holds_the_last_applied(cell):
    check = CommandCheck(cell, cell.rest_q)
    a = cell.arms[-1]
    names, rest = list(a.joint_names), a.rest_q
    beyond = rest.copy()
    beyond[0] = a.upper[0] + 1e-3
    jump = rest.copy()
    jump[1] = np.clip(rest[1] + 1.5, a.lower[1], a.upper[1])  # the attack: 1.5 rad in one message
    cases = {
        "unknown_arm": ("nope", names, rest),
        "joint_names": (a.name, names[:-1] + ["x"], rest),
        "length": (a.name, names, rest[:-1]),
        "non_finite": (a.name, names, np.full(a.nq, np.nan)),
        "outside_limits": (a.name, names, beyond),
        "too_fast": (a.name, names, jump),
    }
    # two arms brought together: tests/test_arm_contact.py; an arm into its own links: tests/test_self_contact_check.py
    assert set(cases) == set(REASONS) - {"too_close", "self_contact"}
    for reason, (arm, n, q) in cases.items():
        v = check(arm, n, list(q))
        assert not v.accepted and v.reason == reason and v.q is None, (reason, v)
    assert dict(check.refused) == dict.fromkeys(cases, 1) and check.accepted == 0
    assert np.array_equal(check.last(a.name), rest)
    assert "1.5" in check(a.name, names, list(jump)).detail


def test_the_bound_counts_from_the_last_applied_command_not_from_the_refused_one(cell):
    check = CommandCheck(cell, cell.rest_q, max_step_s=0.05)
    a = cell.arms[0]
    step = 0.9 * a.velocity[0] * 0.05
    q = a.rest_q.copy()
    for _ in range(5):  # walking at the bound is fine
        q[0] += step
        assert check(a.name, list(a.joint_names), list(q)).accepted
    far = q.copy()
    far[0] += 3 * step
    assert check(a.name, list(a.joint_names), list(far)).reason == "too_fast"
    q[0] += step
    assert check(a.name, list(a.joint_names), list(q)).accepted


def test_the_planner_guards_commands_always_pass(cell, rng):
    """The velocity guard (factor 1, max_dt 0.05 s) and the contract (max_step 0.05 s) agree: a random walk of
    guarded commands with jittery stamps and pauses is never refused. Arm against arm and an arm against its own
    links are off: a random walk is free to take two arms into each other, or an arm into itself, and the velocity
    guard does not look at that (the planner's contact checks, after it, do: tests/test_arm_contact_live.py,
    tests/test_self_contact_check.py)."""
    check = CommandCheck(cell, cell.rest_q, arm_contact=False, self_contact=False)
    v_max = np.concatenate([a.velocity for a in cell.arms])
    guard = VelocityGuard(v_max, 1.0, "limit", 0.05)
    t, q = 0, cell.rest_q.copy()
    guard.reset(q, t)
    for _ in range(500):
        t += int(rng.integers(0, 120)) * MS
        want = np.clip(q + rng.normal(0, 0.3, q.shape), cell.lower, cell.upper)
        q = guard(want, t).q
        for a in cell.arms:
            v = check(a.name, list(a.joint_names), q[a.q_idx].tolist())
            assert v.accepted, v.detail
    assert guard.limited_steps > 0


def test_bad_settings_are_refused(cell):
    with pytest.raises(ValueError, match="max_step_s"):
        CommandCheck(cell, cell.rest_q, max_step_s=0)
    with pytest.raises(ValueError, match="shape"):
        CommandCheck(cell, cell.rest_q[:-1])
