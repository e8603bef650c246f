"""The simulator: the pybullet world on its own (commands followed, FK against Pinocchio), then the service over
real zenoh sessions (states at the requested rate, commands followed, published states' FK against pybullet)
and as a process (clean stop on SIGINT). Rates are counted over a real-time window with loose bounds."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from support import free_port, until

from kinematics.cell_model import CellModel
from schemas.messages import Header, JointCommand, JointState
from services.runtime.bus import BusConfig, HealthWatch, TypedPublisher, TypedSubscriber, open_session
from services.runtime.lifecycle import Lifecycle
from services.simulator.config import SimulatorConfig
from services.simulator.service import CommandInbox, Simulator
from services.simulator.world import World, WorldError

REPO = Path(__file__).resolve().parent.parent
CELLS = ("ur5_trio", "yumi_pair", "ur5_ring8")  # ur5_ring8: the world copes with 8 arms


@pytest.fixture(scope="module", params=CELLS)
def cell(request) -> CellModel:
    return CellModel.load(request.param)


def offset_q(cell: CellModel, amplitude: float = 0.4) -> np.ndarray:
    """A configuration away from rest on every joint, alternating signs, inside the limits."""
    signs = np.where(np.arange(cell.nq) % 2 == 0, 1.0, -1.0)
    return np.clip(cell.rest_q + amplitude * signs, cell.lower + 0.1, cell.upper - 0.1)


# --- the world ---------------------------------------------------------------------------------------------
def test_world_follows_a_joint_command_within_a_second(cell):
    goal = offset_q(cell)
    with World(cell) as world:
        start_err = np.abs(world.q() - goal).max()
        for a in cell.arms:
            world.command(a.name, goal[a.q_idx])
        errors = []
        for _ in range(10):
            world.step(100)
            errors.append(np.abs(world.q() - goal).max())
        assert world.time == pytest.approx(1.0)
    print(f"\n{cell.config.name}: max joint error {start_err:.3f} rad -> every 0.1 s {np.round(errors, 6).tolist()}")
    assert start_err > 0.3
    assert errors[-1] < 1e-3  # gravity on: what is left is the position motor's steady-state error
    assert errors[-1] < 0.01 * start_err


def test_world_without_visual_shapes_moves_exactly_as_with_them(cell, monkeypatch):
    """Without a window the world leaves the visual meshes out (most of its build time): the same commands give
    bit for bit the same motion as a world that loaded them."""
    import pybullet

    def trace() -> np.ndarray:
        with World(cell) as world:
            out = []
            for k in range(200):
                goal = cell.rest_q + 0.3 * np.sin(k / 40.0)
                for a in cell.arms:
                    world.command(a.name, goal[a.q_idx])
                world.step(5)
                out.append(world.q())
            return np.array(out)

    lean = trace()
    load = pybullet.loadURDF
    monkeypatch.setattr(pybullet, "loadURDF", lambda *a, **k: load(*a, **{**k, "flags": 0}))  # visuals loaded
    full = trace()
    assert np.abs(lean[-1] - lean[0]).max() > 0.05  # it moved
    assert np.array_equal(lean, full)


def test_world_starts_where_asked_and_holds_against_gravity(cell):
    goal = offset_q(cell, 0.2)
    with World(cell, q0=goal) as world:
        world.step(500)
        assert np.abs(world.q() - goal).max() < 1e-3
        _, dq = world.joint_state(cell.arms[0].name)
        assert np.abs(dq).max() < 1e-2


def test_world_tool_poses_match_pinocchio(cell, rng):
    with World(cell, gravity=False) as world:
        for _ in range(5):
            q = rng.uniform(np.maximum(cell.lower, -np.pi), np.minimum(cell.upper, np.pi))
            world.reset(q)
            for a, ours in zip(cell.arms, cell.tool_poses(q)):
                theirs = world.tool_pose(a.name)
                assert np.linalg.norm(theirs.translation - ours.translation) < 1e-9
                assert np.linalg.norm(pin.log3(theirs.rotation.T @ ours.rotation)) < 1e-9


def test_world_payload_sphere_follows_its_target(cell):
    with World(cell) as world:
        assert world.payload_pose().isApprox(cell.home, 1e-9)
        world.set_payload([0.1, -0.05, 0.35], [0.0, 0.0, np.sin(0.25), np.cos(0.25)])
        assert np.allclose(world.payload_pose().translation, [0.1, -0.05, 0.35])


def test_world_rejects_commands_it_cannot_take(cell):
    with World(cell) as world:
        arm = cell.arms[0]
        with pytest.raises(WorldError, match="no arm"):
            world.command("nope", arm.rest_q)
        with pytest.raises(WorldError, match="joints"):
            world.command(arm.name, arm.rest_q[:-1])
        with pytest.raises(WorldError, match="finite"):
            world.command(arm.name, np.full(arm.nq, np.nan))


def test_inbox_reorders_by_joint_name_and_counts_refusals(cell):
    inbox = CommandInbox(cell)
    arm = cell.arms[-1]
    names = list(arm.joint_names)
    q = arm.rest_q + 0.01 * np.arange(arm.nq)  # near rest: within the per-command bound

    def cmd(**kw):
        fields = dict(
            header=Header(seq=0, stamp_ns=0),
            arm=arm.name,
            names=names[::-1],
            q=q[::-1].tolist(),
            dq=[0.0] * arm.nq,
            scenario="A",
            step=0,
        )
        return JointCommand(**(fields | kw))

    assert inbox.put(cmd())
    assert inbox.get(arm.name).tolist() == q.tolist()
    assert not inbox.put(cmd(arm="nope"))
    assert not inbox.put(cmd(names=names[:-1] + ["elsewhere"]))
    assert not inbox.put(cmd(q=q[:-1].tolist()))
    beyond = q.copy()
    beyond[0] = arm.upper[0] + 0.01
    assert not inbox.put(cmd(names=names, q=beyond.tolist()))
    jump = q.copy()
    jump[1] += 1.5  # the attack: a shoulder 1.5 rad in one message
    assert not inbox.put(cmd(names=names, q=np.clip(jump, arm.lower, arm.upper).tolist()))
    assert inbox.rejected == {"unknown_arm": 1, "joint_names": 1, "length": 1, "outside_limits": 1, "too_fast": 1}
    assert "too_fast" in inbox.last_refusal and arm.name in inbox.last_refusal
    assert inbox.get(arm.name).tolist() == q.tolist()  # the arm holds the last applied command


def test_the_newest_command_may_span_the_superseded_ones_but_no_more_than_the_time_allows(cell):
    """Latest wins: after a stall the loop takes the newest command only. Each command in between moved at most
    the per-command bound, so the jump may be as many bounds as the sequence numbers say, capped by the time
    since the last applied command (a command per max_step_s, plus one for jitter)."""
    inbox = CommandInbox(cell)
    arm = cell.arms[0]
    bound = arm.velocity * inbox.max_step_s
    direction = np.where(arm.rest_q < (arm.lower + arm.upper) / 2, 1.0, -1.0)  # towards the middle: room to move
    # not turning about the first joint: on the ring that takes ur5_0's wrist_1 through ur5_1's wrist_3 on the way
    # (capsules 51 mm deep; 319 mm apart before, 38 after), which the contact check refuses
    direction[0] = 0.0

    def cmd(seq: int, q: np.ndarray) -> JointCommand:
        names = list(arm.joint_names)
        return JointCommand(
            header=Header(seq=seq, stamp_ns=0), arm=arm.name, names=names, q=q.tolist(), dq=[0.0] * arm.nq,
            scenario="A", step=seq,
        )  # fmt: skip

    assert inbox.put(cmd(10, arm.rest_q + 0.9 * bound * direction), now=100.0)
    start = inbox.get(arm.name)
    five_on = start + 4.5 * bound * direction  # five commands on, each 0.9 of the bound
    assert not inbox.put(cmd(11, five_on), now=100.2)  # the next number: one command's bound only
    assert not inbox.put(cmd(15, five_on), now=100.0 + inbox.max_step_s)  # five numbers, but time for two
    assert inbox.rejected == {"too_fast": 2}
    assert inbox.put(cmd(15, five_on), now=100.2)  # five numbers, and time for them: the stalled loop catches up
    assert inbox.get(arm.name) == pytest.approx(five_on)
    assert inbox.spans(arm.name, 3, now=200.0) == 1.0  # numbers that went back: a restarted planner, one bound
    assert inbox.put(cmd(16, five_on), key_arm=cell.arms[1].name) is False  # the key of another arm
    assert inbox.rejected == {"too_fast": 2, "unknown_arm": 1}


# --- the service over zenoh --------------------------------------------------------------------------------
@pytest.fixture
def running_sim(request):
    """The simulator serving in a thread on its own loopback endpoint; yields (simulator, observer session)."""
    cell_name, state_rate = getattr(request, "param", ("ur5_trio", 250.0))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = SimulatorConfig(cell=cell_name, state_rate_hz=state_rate, bus=BusConfig(rendezvous=endpoint))
    state: dict = {}
    ready = threading.Event()

    def run():
        try:
            with Lifecycle() as life, Simulator(config) as sim:
                state.update(life=life, sim=sim)
                ready.set()
                sim.serve(life)
        except BaseException as exc:  # surfaced by the assertions below
            state["error"] = exc
            ready.set()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert ready.wait(30) and "error" not in state, state.get("error")
    try:
        with open_session(BusConfig(rendezvous=endpoint)) as session:
            with HealthWatch(session, state["sim"].name) as health:
                assert health.wait_for(lambda alive: "simulator" in alive, timeout=10)
            yield state["sim"], session
    finally:
        state["life"].stop("test over")
        thread.join(10)
    assert not thread.is_alive() and "error" not in state, state.get("error")


@pytest.mark.parametrize(
    "running_sim", [("ur5_trio", 250.0), ("yumi_pair", 144.0)], indirect=True, ids=["ur5_trio-250Hz", "yumi_pair-144Hz"]
)
def test_states_are_published_for_every_arm_at_the_requested_rate(running_sim):
    """One state per arm every rate/state_rate physics steps, in order. The rate is the simulator's,
    counted in its steps: on a busy machine the loop drops its real-time backlog (an overrun), so how many steps
    a second of wall time holds is the machine's figure (the browser bench's ``state_rate_hz``), not this test's."""
    sim, session = running_sim
    got: list[JointState] = []
    arms = {a.name for a in sim.cell.arms}
    with TypedSubscriber(session, "state", sim.name, got.append, arm="*"):
        assert until(lambda: {m.arm for m in got} == arms)
        steps0, states0 = sim.stats.steps, sim.stats.states_published
        assert until(lambda: sim.stats.steps >= steps0 + 375 * sim.config.rate_hz / sim.config.state_rate_hz, 120)
        steps1, states1 = sim.stats.steps, sim.stats.states_published
    state_every = sim.config.rate_hz / sim.config.state_rate_hz
    per_arm = (states1 - states0) / len(arms)
    print(
        f"\n{sim.name}: {per_arm:.0f} states per arm in {steps1 - steps0} steps (one every {state_every:g} asked); "
        f"tick busy us {sim.stats.busy_percentiles_us()}, overruns {sim.stats.overruns}"
    )
    # read while it runs: the two counts may be one loop iteration apart
    assert abs(per_arm - (steps1 - steps0) / state_every) <= 2
    for arm in arms:
        seqs = [m.header.seq for m in got if m.arm == arm]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs), arm


def test_published_states_follow_a_command_and_their_fk_matches_pybullet(running_sim):
    sim, session = running_sim
    cell = sim.cell
    goal = offset_q(cell, 0.3)
    latest: dict[str, JointState] = {}
    pubs = {a.name: TypedPublisher(session, "command", sim.name, a.name) for a in cell.arms}

    def measured() -> np.ndarray:
        q = np.full(cell.nq, np.nan)
        for a in cell.arms:
            s = latest.get(a.name)
            if s is not None:
                q[a.q_idx] = [s.q[s.names.index(n)] for n in a.joint_names]
        return q

    with TypedSubscriber(session, "state", sim.name, lambda m: latest.__setitem__(m.arm, m), arm="*"):
        assert until(lambda: len(latest) == len(cell.arms))
        assert np.abs(measured() - goal).max() > 0.2

        def send(q: np.ndarray):
            for a in cell.arms:
                pub = pubs[a.name]
                # joint names reversed: the simulator must map by name, not by position
                pub.put(
                    JointCommand(
                        header=pub.next_header(),
                        arm=a.name,
                        names=list(a.joint_names)[::-1],
                        q=q[a.q_idx][::-1].tolist(),
                        dq=[0.0] * a.nq,
                        scenario="A",
                        step=1,
                    )
                )
            return True

        # towards the goal in steps of half the per-command bound, as the planner's guard walks a start
        bound = np.concatenate([a.velocity for a in cell.arms]) * sim.config.max_command_step_s
        start = cell.rest_q
        n = int(np.ceil(np.max(np.abs(goal - start) / (0.5 * bound))))
        ramp = [start + (goal - start) * k / n for k in range(1, n + 1)]
        # the first resent until applied: the subscription reaches the simulator asynchronously
        assert until(lambda: send(ramp[0]) and sim.inbox.accepted >= len(cell.arms), timeout=10)
        for q in ramp[1:]:
            send(q)
            time.sleep(0.005)
        applied = lambda: all(  # noqa: E731
            sim.inbox.get(a.name) is not None and np.allclose(sim.inbox.get(a.name), goal[a.q_idx]) for a in cell.arms
        )
        assert until(applied, timeout=10), sim.inbox.rejected
        # settled (the motor's steady-state error is ~1e-6 rad), so the world now is the one the state was read from
        assert until(lambda: np.abs(measured() - goal).max() < 2e-5, timeout=10), np.abs(measured() - goal).max()
        q = measured()
        for a, ours in zip(cell.arms, cell.tool_poses(q)):
            theirs = sim.world.tool_pose(a.name)
            assert np.linalg.norm(theirs.translation - ours.translation) < 1e-5
            assert np.linalg.norm(pin.log3(theirs.rotation.T @ ours.rotation)) < 1e-4
        for a, want in zip(cell.arms, cell.tool_poses(goal)):
            assert np.linalg.norm(sim.world.tool_pose(a.name).translation - want.translation) < 2e-3
    assert sim.inbox.rejected == {}


def test_the_service_process_stops_cleanly_on_sigint():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.simulator.service",
            "--cell",
            "ur5_trio",
            "--state-rate",
            "200",
            "--bus-rendezvous",
            endpoint,
            "--duration",
            "60",
        ],
        cwd=REPO,
        env={**os.environ, "PYTHONPATH": str(REPO)},
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        with open_session(BusConfig(rendezvous=endpoint)) as session:
            got: list[JointState] = []
            with (
                HealthWatch(session, "ur5_trio") as health,
                TypedSubscriber(session, "state", "ur5_trio", got.append, arm="*"),
            ):
                assert health.wait_for(lambda alive: "simulator" in alive, timeout=30), proc.poll()
                assert until(lambda: len(got) > 30)
                proc.send_signal(signal.SIGINT)
                _, err = proc.communicate(timeout=20)
                assert health.wait_for(lambda alive: "simulator" not in alive, timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "stopped after" in err and "overruns" in err
