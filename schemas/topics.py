"""The topic registry: every zenoh key (and MCAP channel), the one model it carries, and who writes and reads it.

Keys are templates under ``teleop/{cell}/``; ``{arm}`` is filled per arm. The writers and readers are roles, one
per kind of bus participant; they are also the bus's access-control table (services/runtime/access.py generates
zenoh's rules from them), so a role listed here may put exactly what it writes and receive exactly what it reads.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from pydantic import BaseModel

from . import messages as m
from .bounds import max_json_bytes

NAMESPACE = "teleop"


@dataclass(frozen=True)
class Topic:
    name: str
    template: str  # relative to teleop/{cell}/
    model: type[BaseModel]
    writers: tuple[str, ...]
    readers: tuple[str, ...]

    def key(self, cell: str, arm: str | None = None) -> str:
        rel = self.template.format(arm=arm) if "{arm}" in self.template else self.template
        if "{arm}" in self.template and arm is None:
            raise ValueError(f"topic {self.name!r} needs an arm")
        return f"{NAMESPACE}/{cell}/{rel}"

    @property
    def max_bytes(self) -> int:
        """The largest payload a consumer reads on this topic (see bounds.max_json_bytes); bigger ones are refused
        before decoding."""
        return max_json_bytes(self.model)

    def wildcard(self, cell: str) -> str:
        return f"{NAMESPACE}/{cell}/" + self.template.replace("{arm}", "*")


# The input bridge reads what its WebXR page shows (states, targets, both diagnostics); the launcher reads the
# planner's status to see its start walk end, the last target and states to resume a service it restarts, and
# the bridge's diagnostics and the commands to see the pipeline take the simulated headset's last packet;
# a live replay and the health check read the planner's status to wait until the arms follow;
# the operator role is any tool that switches the planner's scenario.
# The recorder and the live Foxglove view (teleop-foxglove) read every topic.
TOPICS: dict[str, Topic] = {
    t.name: t
    for t in [
        Topic(
            "controller",
            "input/controller",
            m.ControllerState,
            ("input_bridge",),
            (
                "recorder",
                "foxglove_view",
            ),
        ),
        Topic(
            "payload_target",
            "payload/target",
            m.PayloadTarget,
            ("input_bridge", "replay"),
            ("planner", "recorder", "foxglove_view", "simulator", "input_bridge", "launcher"),
        ),
        Topic(
            "handle_target",
            "arm/{arm}/handle_target",
            m.HandleTarget,
            ("planner",),
            (
                "recorder",
                "foxglove_view",
            ),
        ),
        Topic(
            "command",
            "arm/{arm}/command",
            m.JointCommand,
            ("planner",),
            ("simulator", "recorder", "foxglove_view", "launcher"),
        ),
        Topic(
            "state",
            "arm/{arm}/state",
            m.JointState,
            ("simulator",),
            ("planner", "recorder", "foxglove_view", "input_bridge", "launcher"),
        ),
        Topic(
            "planner_diagnostics",
            "planner/diagnostics",
            m.PlannerDiagnostics,
            ("planner",),
            ("recorder", "foxglove_view", "input_bridge"),
        ),
        Topic(
            "planner_status",
            "planner/status",
            m.PlannerStatus,
            ("planner",),
            ("recorder", "foxglove_view", "launcher", "replay", "health_check"),
        ),
        Topic(
            "bridge_diagnostics",
            "input/diagnostics",
            m.BridgeDiagnostics,
            ("input_bridge",),
            ("recorder", "foxglove_view", "input_bridge", "launcher"),
        ),
        Topic(
            "simulator_diagnostics",
            "simulator/diagnostics",
            m.SimulatorDiagnostics,
            ("simulator",),
            (
                "recorder",
                "foxglove_view",
            ),
        ),
        Topic(
            "planner_control",
            "planner/control",
            m.PlannerControl,
            ("operator",),
            ("planner", "recorder", "foxglove_view"),
        ),
    ]
}


@dataclass(frozen=True)
class Liveliness:
    """A zenoh liveliness token per role: ``holders`` each declare the token under their own role's name while
    they are up; ``watchers`` see everyone's."""

    name: str
    template: str  # relative to teleop/{cell}/, {role} filled with the holder's role
    holders: tuple[str, ...]
    watchers: tuple[str, ...]

    def key(self, cell: str, role: str) -> str:
        return f"{NAMESPACE}/{cell}/" + self.template.format(role=role)

    def wildcard(self, cell: str) -> str:
        return self.key(cell, "*")


# The services' health tokens: the launcher and the container health check wait for them, a live replay waits for
# its listeners', the planner watches the simulator's (a restarted one: its commands go on from the measured
# state). (The bus router of an authenticated bus declares one too, health/router, inside itself.)
HEALTH = Liveliness(
    "health",
    "health/{role}",
    holders=("recorder", "simulator", "planner", "input_bridge", "foxglove_view"),
    watchers=("launcher", "health_check", "replay", "planner"),
)


def roles() -> tuple[str, ...]:
    """Every role the registry names, sorted: the bus's credentials are made one per role."""
    names = {r for t in TOPICS.values() for r in (*t.writers, *t.readers)} | {*HEALTH.holders, *HEALTH.watchers}
    return tuple(sorted(names))


def topic(name: str) -> Topic:
    try:
        return TOPICS[name]
    except KeyError:
        raise KeyError(f"unknown topic {name!r}; known: {', '.join(sorted(TOPICS))}") from None


def resolve(key: str) -> tuple[Topic, str, str | None]:
    """Map a concrete key back to (topic, cell, arm)."""
    prefix = NAMESPACE + "/"
    if not key.startswith(prefix):
        raise KeyError(f"key {key!r} is not under {prefix!r}")
    cell, _, rel = key[len(prefix) :].partition("/")
    for t in TOPICS.values():
        pattern = "^" + re.escape(t.template).replace(r"\{arm\}", "(?P<arm>[^/]+)") + "$"
        match = re.match(pattern, rel)
        if match:
            return t, cell, match.groupdict().get("arm")
    raise KeyError(f"key {key!r} matches no registered topic")
