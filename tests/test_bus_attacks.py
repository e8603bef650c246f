"""The issue's attacks on a running pipeline's bus, replayed against the authenticated bus of ``make run``: each
fails, the arms do not move, the planner does not switch, and the recorder (which reads everything) never sees
the forged messages. A legitimate operator's switch afterwards shows the same path works for its login.

The pipeline is the launcher's (services.launch.Pipeline: router, recorder, simulator, planner, input bridge as
processes, the default ``usrpwd`` logins), waiting for a headset that never comes; the attackers are separate
processes, as the one in the issue was.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from support import free_port, until

from schemas.messages import JointCommand, JointState, PayloadTarget, PlannerControl
from services.launch import LaunchConfig, Pipeline, isolated_bridge_args
from services.runtime.bus import BusConfig, TypedSubscriber
from services.runtime.credentials import role_dir
from services.runtime.mcap_log import read_log

pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parent.parent
CELL = "ur5_trio"
FORGED_STEP = 777_777  # marks the attacker's joint command, should it ever reach anyone
SHOULDER_JUMP_RAD = 1.5
SETTLE_STATES = 75  # states taken after the walk, before the attacks: 0.1 s of the 3 arms' at 250 Hz
STILL_RAD = 0.01  # the arms, holding the start pose, move less than this (measured: < 1e-4 rad)

ATTACKER = textwrap.dedent(
    """
    import json, sys, time
    from schemas.geometry import Pose
    from schemas.messages import Header, JointCommand, PayloadTarget
    from services.runtime.bus import BusConfig, open_session

    endpoint, login, cell, arm, names, q, jump, step = sys.argv[1:9]
    names, q = json.loads(names), json.loads(q)
    if login == "none":  # as the issue's attacker: a peer session straight at the endpoint, no credentials
        bus = BusConfig(listen=(), connect=(endpoint,), rendezvous=None)
    else:
        bus = BusConfig(mode="client", connect=(endpoint,), credentials=login)
    q[1] += float(jump)  # the shoulder lift joint
    with open_session(bus) as s:
        for i in range(150):
            h = Header(seq=i, stamp_ns=time.time_ns())
            pose = Pose.from_xyz_quat((0.5, 0.0, 0.02), (0, 0, 0, 1))  # below the workspace box's z >= 0.1
            target = PayloadTarget(header=h, pose=pose, source="attacker")
            s.put(f"teleop/{cell}/payload/target", target.model_dump_json())
            cmd = JointCommand(header=h, arm=arm, names=names, q=q, dq=[0.0] * len(q), scenario="C", step=int(step))
            s.put(f"teleop/{cell}/arm/{arm}/command", cmd.model_dump_json())
            s.put(f"teleop/{cell}/planner/control", '{"scenario": "A"}')
            time.sleep(0.01)
        print(json.dumps({"routers": len(list(s.info.routers_zid())), "peers": len(list(s.info.peers_zid()))}))
    """
)


def attack(endpoint: str, login: str, state: JointState) -> dict:
    argv = [sys.executable, "-c", ATTACKER, endpoint, login, CELL, state.arm, json.dumps(state.names)]
    argv += [json.dumps(list(state.q)), str(SHOULDER_JUMP_RAD), str(FORGED_STEP)]
    r = subprocess.run(argv, cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_the_issues_attacks_fail_against_a_running_pipeline(tmp_path):
    cfg = LaunchConfig(
        cell=CELL,
        wait_for_headset=True,
        udp_port=free_port(socket.SOCK_DGRAM),
        bus=BusConfig(rendezvous=f"tcp/127.0.0.1:{free_port()}"),
        credentials=tmp_path / "credentials",
        bridge_args=tuple(isolated_bridge_args(tmp_path / "bridge")),
    )
    mcap = tmp_path / "run.mcap"
    states: list[JointState] = []
    with Pipeline(cfg, tmp_path, mcap=mcap, run_meta={"test": "attacks"}) as pipeline:
        assert pipeline.endpoint == cfg.bus.rendezvous and "router" in pipeline.children
        observer = pipeline.open_session("recorder")
        try:
            with TypedSubscriber(observer, "state", CELL, states.append, arm="*"):
                # the start walk is over: the pipeline is up once the planner said so (planner/status: following;
                # before that the launcher guessed from 0.3 s without commands, which a planner stalled on a busy
                # machine faked: "an arm moved 0.70 rad" of the D start's 3.08 rad walk during the attacks)
                walk = pipeline.start_walk
                assert walk is not None and walk.phase == "following" and walk.walk_rad > 0.1, walk
                planner_log = tmp_path / "planner.log"
                assert until(lambda: len(states) > SETTLE_STATES)
                before = {s.arm: np.array(s.q) for s in states[-10:]}
                first = len(states)

                anonymous = attack(pipeline.endpoint, "none", states[-1])
                assert anonymous == {"routers": 0, "peers": 0}  # refused: it never had a link to anyone
                as_simulator = attack(pipeline.endpoint, str(role_dir(cfg.credentials, "simulator")), states[-1])
                assert as_simulator["routers"] == 1  # logged in, and still its commands and targets are dropped

                # the operator's login switches the planner: once its log says so, the forged "A"s would have too
                r = subprocess.run(
                    [sys.executable, "-m", "services.operator.control", "--cell", CELL, "--scenario", "B"]
                    + ["--bus-mode", "client", "--bus-connect", pipeline.endpoint]
                    + ["--bus-credentials", str(role_dir(cfg.credentials, "operator"))],
                    cwd=REPO,
                    capture_output=True,
                    text=True,
                    timeout=120,
                )
                assert r.returncode == 0, r.stderr
                assert until(lambda: "scenario D -> B" in planner_log.read_text())  # D: the default
                assert until(lambda: len(states) > first + 60)
                after = states[first:]
        finally:
            observer.close()
        pipeline.check("died under attack")
    assert "-> A" not in planner_log.read_text()
    moved = max(float(np.abs(np.array(s.q) - before[s.arm]).max()) for s in after)
    assert moved < STILL_RAD, f"an arm moved {moved:.4f} rad"

    log = read_log(mcap)
    assert log.by_topic_as("payload_target", PayloadTarget) == []  # no headset, and no forged target got in
    assert not any(c.step == FORGED_STEP for c in log.by_topic_as("command", JointCommand))
    assert [c.scenario for c in log.by_topic_as("planner_control", PlannerControl)] == ["B"]
