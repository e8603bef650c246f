"""The attacks of issue 8 on what the consumers receive, made against REAL service processes over REAL zenoh
sessions by a separate session, as a process on this machine could: each one fails, and the arms move no further
than their bounds.

- a JointCommand moving a shoulder 1.5 rad in one message, one past the joint limits, one of 10 MB: the
  simulator refuses them, says so in simulator/diagnostics and its log, and the arm does not move;
- JointStates with NaN, 1e400 or a joint past its limit while the planner starts (it used to die of a
  ZeroDivisionError) and after: refused, the planner starts from the first usable state, no jump;
- payload targets below the workspace box, 1e6 m away, upside down: the planner clamps, and once home comes
  again every arm is back on its grasp; every command stays within the joint limits and the velocity bound.

Waits are generous and end as soon as their condition holds; nothing here depends on timing.
"""

from __future__ import annotations

import itertools
import json
import os
import signal
import subprocess
import sys
import time
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from support import free_port, until

from analysis.contact_recovery import upside_down
from kinematics.cell_model import CellModel
from schemas.geometry import Pose
from schemas.messages import (
    HandleTarget,
    JointCommand,
    JointState,
    PayloadTarget,
    PlannerDiagnostics,
    SimulatorDiagnostics,
)
from schemas.topics import topic
from services.runtime.bus import BusConfig, HealthWatch, TypedPublisher, TypedSubscriber, open_session

REPO = Path(__file__).resolve().parent.parent
CELL = "ur5_trio"
GUARD_MAX_DT_S = 0.05  # the planner's default guard_max_dt_s


@pytest.fixture(scope="module")
def cell() -> CellModel:
    return CellModel.load(CELL)


@contextmanager
def service(tmp: Path, module: str, *args: str):
    """A service as its own process; its stderr goes to a file (read with .err()), SIGINT at the end."""
    err_path = tmp / f"{module.rsplit('.', 2)[-2]}.err"
    with open(err_path, "w") as err:
        proc = subprocess.Popen(
            [sys.executable, "-m", module, *args, "--duration", "300"],
            cwd=REPO,
            env={**os.environ, "PYTHONPATH": str(REPO)},
            stdout=subprocess.DEVNULL,
            stderr=err,
        )
    proc.err = err_path.read_text  # type: ignore[attr-defined]
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def stop(proc) -> str:
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=30)
    assert proc.returncode == 0, proc.err()
    return proc.err()


class Observer:
    def __init__(self, session, cell: CellModel):
        self.cell = cell
        self.states: dict[str, JointState] = {}
        self.history: list[np.ndarray] = []  # every complete measured configuration seen
        self.commands: list[JointCommand] = []
        self.handles: list[HandleTarget] = []
        self.planner: list[PlannerDiagnostics] = []
        self.simulator: list[SimulatorDiagnostics] = []
        self.subs = [
            TypedSubscriber(session, "state", CELL, self._state, arm="*"),
            TypedSubscriber(session, "command", CELL, self.commands.append, arm="*"),
            TypedSubscriber(session, "handle_target", CELL, self.handles.append, arm="*"),
            TypedSubscriber(session, "planner_diagnostics", CELL, self.planner.append),
            TypedSubscriber(session, "simulator_diagnostics", CELL, self.simulator.append),
        ]

    def _state(self, m: JointState) -> None:
        self.states[m.arm] = m
        if len(self.states) == len(self.cell.arms):
            self.history.append(self.measured())

    def measured(self) -> np.ndarray:
        q = self.cell.rest_q.copy()
        for a in self.cell.arms:
            s = self.states[a.name]
            q[a.q_idx] = [s.q[s.names.index(n)] for n in a.joint_names]
        return q

    def tool_error_m(self, payload: pin.SE3) -> float:
        fk = self.cell.tool_poses(self.measured())
        return max(
            float(np.linalg.norm(f.translation - t.translation)) for f, t in zip(fk, self.cell.handle_targets(payload))
        )

    def decode_errors(self) -> int:
        return sum(s.stats.decode_errors for s in self.subs)


def command(pub: TypedPublisher, arm, q) -> JointCommand:
    return JointCommand(
        header=pub.next_header(),
        arm=arm.name,
        names=list(arm.joint_names),
        q=list(q),
        dq=[0.0] * arm.nq,
        scenario="A",
        step=1,
    )


def test_the_simulator_refuses_a_jump_a_command_past_the_limits_and_an_oversized_one(tmp_path, cell):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    arm = cell.arms[0]
    with (
        service(tmp_path, "services.simulator.service", "--cell", CELL, "--bus-rendezvous", endpoint) as sim,
        open_session(BusConfig(rendezvous=endpoint)) as session,
    ):
        obs = Observer(session, cell)
        pub = TypedPublisher(session, "command", CELL, arm.name)
        with HealthWatch(session, CELL) as health:
            assert health.wait_for(lambda alive: "simulator" in alive, timeout=60), sim.err()
        assert until(lambda: len(obs.states) == len(cell.arms))
        q0 = obs.measured()
        jump = q0[arm.q_idx].copy()
        jump[1] += 1.5  # shoulder_lift, -1.57 -> -0.07: within its limits, 1.5 rad in one message
        beyond = q0[arm.q_idx].copy()
        beyond[0] = arm.upper[0] + 0.01
        huge = json.dumps({"header": {"seq": 0, "stamp_ns": 0}, "arm": arm.name, "names": ["x"] * 10**6}).encode()

        attacks = itertools.cycle([
            lambda: pub.put(command(pub, arm, jump)),
            lambda: pub.put(command(pub, arm, beyond)),
            lambda: session.put(topic("command").key(CELL, arm.name), huge),
        ])  # fmt: skip

        def attack() -> bool:
            # one a poll: the simulator takes the newest command per arm each tick (latest wins), so of three put
            # back to back it would look at the last only
            next(attacks)()
            refused = obs.simulator[-1].refused if obs.simulator else {}
            return {"too_fast", "outside_limits", "oversized"} <= refused.keys()

        assert until(attack, timeout=30, poll=0.3), obs.simulator[-1:] or sim.err()
        moved = [np.abs(q - q0).max() for q in obs.history[-50:]]
        n_seen = len(obs.history)
        assert until(lambda: len(obs.history) >= n_seen + 100)  # another 0.4 s of states
        moved += [np.abs(q - q0).max() for q in obs.history[n_seen:]]
        diag = obs.simulator[-1]
        print(f"\nrefused {diag.refused}, largest joint motion meanwhile {max(moved):.2e} rad; {diag.last_refusal}")
        assert max(moved) < 1e-3  # held where it was: the motor's steady-state error, nothing more
        assert diag.applied == 0

        # not deaf: a command within the bounds is followed
        small = q0[arm.q_idx].copy()
        small[1] += 0.05
        assert until(
            lambda: (pub.put(command(pub, arm, small)) or True) and abs(obs.measured()[arm.q_idx][1] - small[1]) < 1e-3,
            poll=0.05,
        )
        err = stop(sim)
    assert "refused a command" in err and "too_fast" in err and "outside_limits" in err


def _state_json(arm, q: list[str]) -> bytes:
    names = json.dumps(list(arm.joint_names))
    return (
        f'{{"header": {{"seq": 0, "stamp_ns": 0}}, "arm": "{arm.name}", "names": {names}, '
        f'"q": [{", ".join(q)}], "dq": [{", ".join(["0"] * arm.nq)}]}}'
    ).encode()


def test_the_planner_refuses_nan_and_out_of_limit_states_at_start_and_after(tmp_path, cell):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    args = ("--cell", CELL, "--scenario", "B", "--bus-rendezvous", endpoint, "--state-timeout", "120")
    with (
        service(tmp_path, "services.planner.service", *args) as planner,
        open_session(BusConfig(rendezvous=endpoint)) as session,
    ):
        obs = Observer(session, cell)
        pubs = {a.name: TypedPublisher(session, "state", CELL, a.name) for a in cell.arms}
        with HealthWatch(session, CELL) as health:
            assert health.wait_for(lambda alive: "planner" in alive, timeout=60), planner.err()

        def bad_states(k: int) -> None:
            # the planner takes the newest state only (latest wins), so each kind is the last of its burst in turn
            for a in cell.arms:
                rest = [repr(v) for v in a.rest_q]
                key = topic("state").key(CELL, a.name)
                past = a.rest_q.copy()
                past[2] = a.upper[2] + 0.5
                pub = pubs[a.name]
                for kind in [(k + i) % 3 for i in range(1, 4)]:
                    if kind == 0:
                        session.put(key, _state_json(a, ["NaN", *rest[1:]]))
                    elif kind == 1:
                        session.put(key, _state_json(a, [*rest[:-1], "1e400"]))
                    else:
                        names = list(a.joint_names)
                        pub.put(
                            JointState(header=pub.next_header(), arm=a.name, names=names, q=list(past), dq=[0.0] * a.nq)
                        )

        for k in range(100):  # 2 s of nothing but bad states while the planner waits to start
            bad_states(k)
            time.sleep(0.02)
        assert planner.poll() is None, planner.err()
        assert not obs.commands  # it has not started from any of them

        def good_states() -> bool:
            for a in cell.arms:
                pub = pubs[a.name]
                pub.put(
                    JointState(
                        header=pub.next_header(),
                        arm=a.name,
                        names=list(a.joint_names),
                        q=list(a.rest_q),
                        dq=[0.0] * a.nq,
                    )
                )
            return True

        assert until(lambda: good_states() and len({c.arm for c in obs.commands}) == len(cell.arms), timeout=120)
        for a in cell.arms:
            first = min((c for c in obs.commands if c.arm == a.name), key=lambda c: c.header.seq)
            assert first.header.seq == 0
            assert np.all(np.abs(np.subtract(first.q, a.rest_q)) <= a.velocity * GUARD_MAX_DT_S + 1e-9)
        for k in range(50):  # and after the start
            bad_states(k)
            time.sleep(0.02)
        assert planner.poll() is None
        # and it still follows targets
        targets = TypedPublisher(session, "payload_target", CELL)
        moved = pin.SE3(cell.home.rotation, cell.home.translation + np.array([0.01, 0.0, 0.0]))
        assert until(lambda: (_stream(targets, moved, 0.1) or True) and any(c.step > 0 for c in obs.commands))
        err = stop(planner)
    assert "refused a joint state" in err and "outside its limits" in err
    assert "dropped a JointState" in err  # NaN and 1e400: refused by the schema, before the planner saw them
    assert "Traceback" not in err


def _pose(p: pin.SE3) -> Pose:
    return Pose.from_xyz_quat(p.translation, pin.Quaternion(p.rotation).coeffs())


def _stream(pub: TypedPublisher, pose: pin.SE3, seconds: float, stop_when=None, rate: float = 144.0) -> float:
    """Payload targets at ``rate`` for ``seconds`` (or until ``stop_when()``); the time it took."""
    msg_pose = _pose(pose)
    t0 = time.perf_counter()
    for k in itertools.count():
        if time.perf_counter() - t0 >= seconds or (stop_when is not None and k % 14 == 0 and stop_when()):
            break
        pub.put(PayloadTarget(header=pub.next_header(), pose=msg_pose, source="attacker"))
        time.sleep(max(0.0, t0 + (k + 1) / rate - time.perf_counter()))
    return time.perf_counter() - t0


def _assert_commands_within_bounds(cell: CellModel, commands: list[JointCommand]) -> float:
    """Every command within the joint limits, every step within v_max * dt (dt from the stamps, capped as the
    guard caps it); the largest step over its bound."""
    worst = 0.0
    for a in cell.arms:
        mine = sorted((c for c in commands if c.arm == a.name), key=lambda c: c.header.seq)
        for c in mine:
            assert np.all(np.asarray(c.q) >= a.lower) and np.all(np.asarray(c.q) <= a.upper)
        for prev, cur in itertools.pairwise(mine):
            dt = (cur.header.stamp_ns - prev.header.stamp_ns) * 1e-9
            if cur.header.seq == prev.header.seq + 1:
                dt = min(dt, GUARD_MAX_DT_S)
            bound = a.velocity * dt
            step = np.abs(np.subtract(cur.q, prev.q))
            assert np.all(step <= bound * (1 + 1e-9) + 1e-12), (a.name, cur.step, step, bound)
            worst = max(worst, float(np.max(step / np.maximum(bound, 1e-12))))
    return worst


@contextmanager
def live_cell(tmp_path: Path, cell: CellModel):
    """A simulator and a planner on a bus of their own, the arms on their grasp at home: (sim, planner, obs,
    targets), ``targets`` a payload-target publisher."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with (
        service(tmp_path, "services.simulator.service", "--cell", CELL, "--bus-rendezvous", endpoint) as sim,
        service(
            tmp_path, "services.planner.service", "--cell", CELL, "--bus-rendezvous", endpoint, "--state-timeout", "120"
        ) as planner,
        open_session(BusConfig(rendezvous=endpoint)) as session,
    ):
        obs = Observer(session, cell)
        targets = TypedPublisher(session, "payload_target", CELL)
        assert until(lambda: len(obs.states) == len(cell.arms), timeout=60), sim.err()
        assert until(lambda: obs.commands and obs.tool_error_m(cell.home) < 2e-3, timeout=120), planner.err()
        yield sim, planner, obs, targets


@pytest.mark.slow
def test_targets_below_the_box_far_away_or_upside_down_leave_the_arms_bounded_and_back_on_their_grasp(tmp_path, cell):
    home = cell.home
    box = cell.config.workspace
    with live_cell(tmp_path, cell) as (sim, planner, obs, targets):
        # below the box: the planner follows the payload clamped onto the box's floor, not below it
        low = pin.SE3(home.rotation, np.array([home.translation[0], home.translation[1], 0.02]))
        clamped = pin.SE3(home.rotation, np.array([home.translation[0], home.translation[1], box.min[2]]))
        n_handles = len(obs.handles)
        _stream(targets, low, 1.0)
        assert until(lambda: obs.tool_error_m(clamped) < 2e-3, timeout=30), obs.tool_error_m(clamped)
        want = {a.name: h.translation for a, h in zip(cell.arms, cell.handle_targets(clamped))}
        for h in obs.handles[n_handles:]:
            assert h.pose.position.z >= want[h.arm][2] - 1e-9  # no handle target below the clamped payload's
        assert all(np.allclose(h.pose.position.as_list(), want[h.arm], atol=1e-9) for h in obs.handles[-3:])
        assert until(lambda: obs.planner and obs.planner[-1].targets_clamped > 0)

        # out of reach (1e6 m, clamped to the box's corner), then upside down; then home until back on the grasp
        took = {}
        for name, bad in [
            ("far", pin.SE3(home.rotation, np.array([1e6, 1e6, 1e6]))),
            ("upside down", upside_down(cell)),
        ]:
            _stream(targets, bad, 1.0)
            took[name] = _stream(targets, home, 60.0, stop_when=lambda: obs.tool_error_m(home) < 2e-3)
            assert obs.tool_error_m(home) < 2e-3, (name, obs.tool_error_m(home), obs.simulator[-1:])
        worst = _assert_commands_within_bounds(cell, obs.commands)
        diag = obs.planner[-1]
        print(
            f"\nback on the grasp after {', '.join(f'{k} {v:.1f} s' for k, v in took.items())} of home targets; "
            f"{diag.targets_clamped} targets clamped, {diag.reseeds} reseeds; largest step / bound {worst:.3f}"
        )
        assert obs.decode_errors() == 0  # every diagnostics message finite and decodable
        assert planner.poll() is None and sim.poll() is None
        stop(planner)
        stop(sim)
