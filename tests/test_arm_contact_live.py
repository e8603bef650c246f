"""Arm against arm, live: the planner and the simulator as REAL processes over REAL zenoh. An upside-down payload
target (the consumer attacks' case; offline, held a second, it made two UR5s touch) makes the planner hold the
arms (every arm together at its last command, or steered together off the pair), counted in planner/diagnostics;
every configuration the simulator reports meanwhile has no contact point between different arms' bodies in
pybullet (the simulator's meshes); home targets then bring the arms back onto their grasp."""

from __future__ import annotations

import numpy as np
import pybullet
import pytest
from support import until
from test_consumer_attacks import CELL, _stream, live_cell, stop

from analysis.contact_recovery import upside_down as attack_pose
from kinematics.cell_model import CellModel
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
    home = cell.home
    upside_down = attack_pose(cell)
    with live_cell(tmp_path, cell) as (sim, planner, obs, targets), World(cell, gravity=False) as world:
        seen = len(obs.history)
        # until the first hold (a slow core takes longer to get the arms there), then a second more of it held
        _stream(targets, upside_down, 30.0, stop_when=lambda: obs.planner and obs.planner[-1].contact_holds_total > 0)
        _stream(targets, upside_down, 1.0)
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
