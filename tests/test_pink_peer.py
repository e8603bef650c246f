"""The pink peer: our compiled ManipulabilityTask is pink's task (same Jacobian), and the free-angle barrier holds."""

import numpy as np
import pink
import pinocchio as pin
from pink.tasks import ManipulabilityTask

from analysis.pink_peer import FRAME_S, SOLVER, CompiledManipulabilityTask, PinkPeer
from kinematics.tool_frames import ToolFrames
from services.planner.core.planner import Planner


def _tools(cell):
    starts = np.array([a.q_idx[0] for a in cell.arms])
    stops = np.array([a.q_idx[-1] + 1 for a in cell.arms])
    return ToolFrames(cell.model, [a.tool_frame for a in cell.arms], starts, stops)


def test_compiled_manipulability_task_has_pinks_jacobian(cell, rng, random_q):
    tools = _tools(cell)
    for _ in range(5):
        q = random_q(cell, rng)
        configuration = pink.Configuration(cell.model, cell.model.createData(), q)
        for i, arm in enumerate(cell.arms):
            name = cell.model.frames[arm.tool_frame].name
            theirs = ManipulabilityTask(name, cell.model, cost=1.0)
            ours = CompiledManipulabilityTask(name, cell.model, tools, i, cost=1.0)
            J_theirs = theirs.compute_jacobian(configuration)
            J_ours = ours.compute_jacobian(configuration)
            assert J_ours.shape == J_theirs.shape == (1, cell.model.nv)
            scale = max(1.0, float(np.max(np.abs(J_theirs))))
            np.testing.assert_allclose(J_ours, J_theirs, rtol=0.0, atol=1e-10 * scale)
            # the task's error (m) is pink's own, so the QP the two build is the same
            np.testing.assert_allclose(
                ours.compute_error(configuration), theirs.compute_error(configuration), rtol=1e-12
            )


def _worst_free_angle(cell, barrier: bool) -> float:
    """Asked for m with a large rate and cost while the targets turn back and forth about the payload's z axis,
    from where scenario A settles at home (the peer's start): the largest |phi| over 300 frames."""
    peer = PinkPeer(cell, Planner(cell, "A").start(), "manipulability", compiled=True)
    for task in peer.m_tasks:
        task.manipulability_rate = 1.0
        task.cost = 10.0
    worst = 0.0
    for k in range(300):
        payload = cell.home * pin.SE3(pin.exp3(np.array([0.0, 0.0, 0.3 * np.sin(k * FRAME_S * 2.0)])), np.zeros(3))
        targets = cell.handle_targets(payload)
        for task, bar, target in zip(peer.tasks, peer.bounds, targets):
            task.set_target(target)
            bar.set_target(target)
        v = pink.solve_ik(
            peer.configuration,
            [*peer.tasks, *peer.extra, peer.posture],
            FRAME_S,
            solver=SOLVER,
            limits=peer.limits,
            barriers=peer.bounds if barrier else None,
        )
        peer.configuration.integrate_inplace(v, FRAME_S)
        peer.low_acc.set_last_integration(v, FRAME_S)
        worst = max(worst, max(abs(b.phi(peer.configuration)) for b in peer.bounds))
    return worst


def test_the_barrier_keeps_the_grasp_within_the_free_angle_bound(cell):
    """The frame tasks leave the bar's angle free and the ManipulabilityTask turns it wherever m grows: without the
    barrier the grasp goes past the bound B, C and D respect (58-90 degrees here), with it it stays inside."""
    bound = np.deg2rad(cell.config.ik.free_angle_bound_deg)
    assert _worst_free_angle(cell, barrier=False) > bound + np.deg2rad(5.0)
    assert _worst_free_angle(cell, barrier=True) <= bound + 1e-3
