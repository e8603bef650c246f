"""The named choices that cross layers (messages, cell files, service configs, command lines), each spelled once.

Every command line's ``choices=`` and every check derives its tuple from the ``Literal`` here, so adding a scenario
is one line in ``Scenario`` (and what the planner does in it). Importing this costs nothing: no pydantic, no numpy.
"""

from __future__ import annotations

from typing import Literal, get_args

# Paper, Sec. IV-B: A constrains every end effector's full pose; B frees the rotation about each handle bar (within
# a bound); C is B plus the local manipulability step; D (beyond the paper) steers the free angle up log m with
# bounded rate and acceleration (services/planner/core/planner.py, free_angle.py).
Scenario = Literal["A", "B", "C", "D"]
# What produced a run's commands: a planner scenario, or pink as the peer IK (on a fixed cell with its
# ManipulabilityTask, D's peer, analysis/pink_peer.py; on an omni cell with OmniwheelTasks, analysis/omni_peer.py);
# logs carry it, the live planner only takes a Scenario.
RunScenario = Literal[Scenario, "pink"]
# The regulariser's target: the cell's rest pose, the frame's initial guess, or the rest pose moved by accepted
# manipulability steps (planner.py says which is which).
Regularization = Literal["rest", "previous", "anchor"]
# Where each frame's Newton solve starts: the initial guess, or that plus the last frame's joint motion.
WarmStart = Literal["previous", "extrapolate"]
# What the planner's velocity guard does with a too-fast step: scale it down, or stop the planner.
GuardMode = Literal["limit", "raise"]
# A headset controller.
Hand = Literal["left", "right"]
# Which way the manipulability step moved an arm this frame (planner diagnostics).
ManipStep = Literal["none", "plus", "minus"]
# What the live planner is doing (its status): walking the arms from their measured state to its solution (after
# its start, or after the arms' driver restarted), or following the payload targets once they are there.
PlannerPhase = Literal["walking", "following"]
# Why the planner walks: its own start, or the driver (simulator) that came back after a restart.
WalkCause = Literal["start", "driver_restart"]

SCENARIOS: tuple[str, ...] = get_args(Scenario)
RUN_SCENARIOS: tuple[str, ...] = (*SCENARIOS, "pink")
REGULARIZATIONS: tuple[str, ...] = get_args(Regularization)
WARM_STARTS: tuple[str, ...] = get_args(WarmStart)
GUARD_MODES: tuple[str, ...] = get_args(GuardMode)
HANDS: tuple[str, ...] = get_args(Hand)
