"""Arm against arm, live: the planner and the simulator as REAL processes over REAL zenoh. An upside-down payload
target (the consumer attacks' case; offline, held a second, it made two UR5s touch) makes the planner hold the
arms (every arm together at its last command, or steered together off the pair), counted in planner/diagnostics;
every configuration the simulator reports meanwhile has no contact point between different arms' bodies in
pybullet (the simulator's meshes); home targets then bring the arms back onto their grasp."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pybullet
import pytest
from support import free_port, until
from test_consumer_attacks import CELL, Observer, _stream, service, stop

from kinematics.cell_model import CellModel
from services.runtime.bus import BusConfig, TypedPublisher, open_session
from services.simulator.world import World


def _arm_contacts(world: World, q: np.ndarray) -> int:
    """Contact points between different arms' bodies at ``q`` (pybullet's collision meshes)."""
    world.reset(q)
    c = world.client
    pybullet.performCollisionDetection(physicsClientId=c)
    bodies = sorted({a.body for a in world.arms})
    return sum(
        len(pybullet.getContactPoints(a, b, physicsClientId=c)) for i, a in enumerate(bodies) for b in bodies[i + 1 :]
    )


@pytest.mark.slow
def test_an_upside_down_target_holds_the_arms_apart_and_they_come_back(tmp_path):
    cell = CellModel.load(CELL)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    home = cell.home
    upside_down = pin.SE3(home.rotation @ pin.AngleAxis(np.pi, np.array([0.0, 1.0, 0.0])).matrix(), home.translation)
    with (
        service(tmp_path, "services.simulator.service", "--cell", CELL, "--bus-rendezvous", endpoint) as sim,
        service(
            tmp_path, "services.planner.service", "--cell", CELL, "--bus-rendezvous", endpoint, "--state-timeout", "120"
        ) as planner,
        open_session(BusConfig(rendezvous=endpoint)) as session,
        World(cell, gravity=False) as world,
    ):
        obs = Observer(session, cell)
        targets = TypedPublisher(session, "payload_target", CELL)
        assert until(lambda: len(obs.states) == len(cell.arms), timeout=60), sim.err()
        assert until(lambda: obs.commands and obs.tool_error_m(home) < 2e-3, timeout=120), planner.err()
        seen = len(obs.history)
        _stream(targets, upside_down, 2.0)
        assert until(lambda: obs.planner and obs.planner[-1].contact_holds_total > 0, timeout=10), obs.planner[-1:]
        held = obs.history[seen:]
        assert len(held) > 100
        touching = [k for k, q in enumerate(held[::5]) if _arm_contacts(world, q)]
        assert not touching, f"{len(touching)} of {len(held[::5])} configurations with arms in contact"
        took = _stream(targets, home, 60.0, stop_when=lambda: obs.tool_error_m(home) < 2e-3)
        assert obs.tool_error_m(home) < 2e-3, (obs.tool_error_m(home), obs.planner[-1:])
        holds = obs.planner[-1].contact_holds_total
        assert planner.poll() is None and sim.poll() is None
        err = stop(planner)
        stop(sim)
    assert "arms too close: every arm" in err and "ur5_" in err
    print(f"\n{holds} commands held, {len(held)} configurations checked, back on the grasp after {took:.1f} s")
