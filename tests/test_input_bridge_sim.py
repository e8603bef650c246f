"""The headset simulator: through the bridge core it reproduces the trajectory; and the two command lines,
each a real process, drive a payload along a trajectory over UDP and zenoh."""

from __future__ import annotations

import math
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from support import free_port

from kinematics.rotations import rpy_to_matrix
from kinematics.trajectory import Trajectory, save_trajectory
from schemas.cell import WorkspaceBox
from schemas.messages import BridgeDiagnostics, ControllerState, PayloadTarget
from services.input_bridge.config import BridgeConfig
from services.input_bridge.frames import OperatorPlacement
from services.input_bridge.grab import grip_holds
from services.input_bridge.headset_sim import OperatorScript, packet_for
from services.input_bridge.packets import BridgeCore
from services.input_bridge.protocol import encode_packet
from services.input_bridge.transform import Transform
from services.runtime.bus import BusConfig, HealthWatch, TypedSubscriber, open_session

REPO = Path(__file__).resolve().parent.parent
CELL = "simtest"
BOX = WorkspaceBox(min=(-0.5, -0.5, 0.0), max=(0.5, 0.5, 0.8))


def wavy(duration_s: float = 1.0, rate_hz: float = 144.0) -> Trajectory:
    """Moves in all three axes and turns about a tilted axis, starting at the identity like the bundled files."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    s = t / duration_s
    position = np.stack([0.15 * np.sin(np.pi * s), -0.1 * s, 0.05 * np.sin(2 * np.pi * s)], axis=1)
    angle = 0.6 * s
    axis = np.array([0.3, 0.2, 0.9]) / np.linalg.norm([0.3, 0.2, 0.9])
    quat = np.concatenate([np.sin(angle / 2)[:, None] * axis, np.cos(angle / 2)[:, None]], axis=1)
    return Trajectory("wavy", t, position, quat)


@pytest.mark.parametrize(
    "placement", [OperatorPlacement(), OperatorPlacement(offset_xyz=(1.2, -0.4, 0.0), yaw_deg=140.0)]
)
def test_simulated_operator_moves_the_payload_along_the_trajectory(placement):
    home_rot = rpy_to_matrix(0.0, 0.0, math.radians(25))  # a yawed home exercises T_home · T_rel
    home = Transform(home_rot, np.array([0.05, 0.0, 0.3]))
    config = BridgeConfig(cell=CELL, home=home.to_pose(), workspace=BOX, operator=placement)
    core = BridgeCore(config)
    script = OperatorScript(wavy(), home)
    worst_mm = worst_rad = 0.0
    targets = 0
    for k, t in enumerate(np.arange(0.0, script.duration_s, 1 / 144)):
        out = core.handle(encode_packet(packet_for(script.at(t), k, 10**18 + int(t * 1e9), placement)))
        assert out is not None
        if out.payload is None:
            continue
        targets += 1
        if script.move_start_s <= t <= script.move_end_s:
            want = script.payload_at(t - script.move_start_s)
            got = Transform.from_pose(out.payload)
            worst_mm = max(worst_mm, 1000 * np.linalg.norm(got.translation - want.translation))
            cos = (np.trace(want.rotation.T @ got.rotation) - 1) / 2
            worst_rad = max(worst_rad, math.acos(min(1.0, cos)))
    assert worst_mm < 0.01 and worst_rad < 1e-5  # float32 on the wire is the only error
    assert not core.grabbed  # released at the end
    assert targets > 144 * 0.9
    assert core.clutch.clamp.clamped == 0


@pytest.mark.slow
def test_command_lines_drive_the_payload_over_udp_and_zenoh(tmp_path):
    trajectory = wavy(duration_s=1.0)
    csv = save_trajectory(trajectory, tmp_path / "wavy.csv")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    udp_port = free_port(socket.SOCK_DGRAM)
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    env.pop("TELEOP_PAIRING_CODE", None)  # the bridge makes a fresh code, the sim reads it from the bridge's file
    home = ["--home", "0", "0", "0.3"]
    bridge = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.input_bridge.service",
            "--cell",
            CELL,
            *home,
            "--workspace-min",
            "-0.5",
            "-0.5",
            "0",
            "--workspace-max",
            "0.5",
            "0.5",
            "0.8",
            "--udp-port",
            str(udp_port),
            "--diagnostics-period",
            "0.2",
            "--operator-yaw-deg",
            "-60",
            "--bus-listen",
            endpoint,
            "--bus-rendezvous",
            "none",
            "--duration",
            "60",
            "--no-web",
            "--state-dir",
            str(tmp_path / "bridge"),
        ],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        with open_session(BusConfig(listen=(), connect=(endpoint,), rendezvous=None)) as session:
            targets: list[PayloadTarget] = []
            diagnostics: list[BridgeDiagnostics] = []
            controller: list[ControllerState] = []
            TypedSubscriber(session, "payload_target", CELL, targets.append)
            TypedSubscriber(session, "controller", CELL, controller.append)
            TypedSubscriber(session, "bridge_diagnostics", CELL, diagnostics.append)
            with HealthWatch(session, CELL) as health:
                assert health.wait_for(lambda alive: "input_bridge" in alive, timeout=30), _tail(bridge)
            assert _until(lambda: bool(diagnostics), 10), _tail(bridge)
            sim = subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "services.input_bridge.headset_sim",
                    "--to",
                    f"127.0.0.1:{udp_port}",
                    "--trajectory",
                    str(csv),
                    "--rate",
                    "144",
                    *home,
                    "--operator-yaw-deg",
                    "-60",
                    "--pairing-code-file",
                    str(tmp_path / "bridge" / "pairing_code"),
                ],
                cwd=REPO,
                env=env,
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert sim.returncode == 0, sim.stderr
            sent = int(sim.stderr.rsplit("sent ", 1)[1].split()[0])
            assert _until(lambda: diagnostics[-1].accepted >= sent and not diagnostics[-1].grabbed, 10)
            bridge.send_signal(signal.SIGTERM)
            out, err = bridge.communicate(timeout=20)
    finally:
        if bridge.poll() is None:
            bridge.kill()
    assert bridge.returncode == 0, err
    assert "grab" in err and "release" in err
    assert "pairing code: " in out
    assert sum(diagnostics[-1].dropped.values()) == 0
    # a payload target for every sample the payload was held on (the clutch replayed over the grips as the bridge
    # published them), however many frames a busy machine let the sim send, or one newer that reached the bridge
    # in the same turn in its place (latest wins: counted, never published; a loaded machine batches packets in
    # the socket, which superseded 3-5 of ~150 in 4 of 4 runs at load 11-12); the last one always goes out
    assert [c.sender_seq for c in controller] == list(range(sent))
    grabbed, held = False, []
    for c in controller:
        grabbed = grip_holds(c.grip, grabbed)
        if grabbed:
            held.append(c.sender_stamp_ns)
    published = [t.origin_stamp_ns for t in targets]
    assert held and set(published) <= set(held) and published == sorted(published) and published[-1] == held[-1]
    assert len(published) + diagnostics[-1].counts["targets_superseded"] == len(held)
    end_xyz, end_q = trajectory.in_cell_frame((0, 0, 0.3), (0, 0, 0, 1))
    assert targets[-1].pose.position.as_list() == pytest.approx(end_xyz[-1], abs=1e-5)
    assert np.abs(np.dot(targets[-1].pose.orientation.as_list(), end_q[-1])) == pytest.approx(1.0, abs=1e-9)


def _until(predicate, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            if predicate():
                return True
        except IndexError:
            pass
        time.sleep(0.02)
    return False


def _tail(proc: subprocess.Popen) -> str:
    if proc.poll() is None:
        return "bridge still running"
    return proc.stderr.read()[-2000:]
