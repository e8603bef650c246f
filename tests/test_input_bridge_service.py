"""The real bridge (UDP socket, zenoh session, in a thread) against bad input, a garbage flood and a grab,
observed through a real zenoh subscriber. Counts messages; asserts no timings."""

from __future__ import annotations

import math
import socket
import subprocess
import sys
import textwrap
import threading
import time

import numpy as np
import pytest
from support import free_port, until

from schemas.cell import WorkspaceBox
from schemas.geometry import Pose
from schemas.messages import BridgeDiagnostics, ControllerState, PayloadTarget
from services.input_bridge.config import BridgeConfig
from services.input_bridge.protocol import ControllerPacket, encode_packet
from services.input_bridge.service import InputBridge
from services.input_bridge.session import encode_request
from services.input_bridge.transform import Transform
from services.runtime.bus import BusConfig, HealthWatch, TypedSubscriber, open_session
from services.runtime.lifecycle import Lifecycle

CELL = "bridgetest"
HOME = Pose.from_xyz_quat((0.0, 0.0, 0.3), (0, 0, 0, 1))
BOX = WorkspaceBox(min=(-0.3, -0.3, 0.1), max=(0.3, 0.3, 0.5))
# the XR point that maps onto home with the default operator placement (x_cell = -z, y_cell = -x, z_cell = y)
XR_AT_HOME = (0.0, 0.3, 0.0)


class Observer:
    """A separate zenoh session subscribed to everything the bridge publishes."""

    def __init__(self, session):
        self.controller: list[ControllerState] = []
        self.targets: list[PayloadTarget] = []
        self.diagnostics: list[BridgeDiagnostics] = []
        self.subs = [
            TypedSubscriber(session, "controller", CELL, self.controller.append),
            TypedSubscriber(session, "payload_target", CELL, self.targets.append),
            TypedSubscriber(session, "bridge_diagnostics", CELL, self.diagnostics.append),
        ]

    def latest_diagnostics(self) -> BridgeDiagnostics | None:
        return self.diagnostics[-1] if self.diagnostics else None

    def wait_diagnostics(self, predicate, timeout: float = 10.0) -> BridgeDiagnostics:
        assert until(lambda: self.diagnostics and predicate(self.diagnostics[-1]), timeout), self.latest_diagnostics()
        return self.diagnostics[-1]


@pytest.fixture
def running_bridge():
    """The bridge serving in a thread; yields (udp address, observer, bridge)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = BridgeConfig(
        cell=CELL,
        home=HOME,
        workspace=BOX,
        udp_port=0,
        diagnostics_period_s=0.1,
        bus=BusConfig(listen=(endpoint,), rendezvous=None),
    )
    state: dict = {}
    ready = threading.Event()

    def run():
        try:
            with Lifecycle() as life, InputBridge(config) as bridge:
                state.update(life=life, bridge=bridge)
                ready.set()
                bridge.serve(life)
        except BaseException as exc:  # surfaced by the assertion below
            state["error"] = exc
            ready.set()

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    assert ready.wait(20) and "error" not in state, state.get("error")
    with open_session(BusConfig(listen=(), connect=(endpoint,), rendezvous=None)) as session:
        observer = Observer(session)
        with HealthWatch(session, CELL) as health:
            assert health.wait_for(lambda alive: "input_bridge" in alive, timeout=10)
        # diagnostics arriving means our subscriptions reached the bridge: nothing after this is lost to setup
        observer.wait_diagnostics(lambda d: True)
        yield state["bridge"].address, observer, state["bridge"]
        state["life"].stop("test over")
        thread.join(10)
        assert not thread.is_alive() and "error" not in state, state.get("error")
        # the final report at exit
        assert until(lambda: observer.diagnostics[-1].header.seq == state["bridge"].last_diagnostics.header.seq)


class Headset:
    """Sends packets the way a headset would: numbered and stamped per hand."""

    def __init__(self, address, hand: str = "right"):
        self.address = address
        self.hand = hand
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.seq = 0
        self.sent: list[bytes] = []

    def packet(
        self, position=XR_AT_HOME, orientation=(0.0, 0.0, 0.0, 1.0), grip=0.0, tracked=True, seq=None, time_ns=None
    ) -> bytes:
        if seq is None:
            seq, self.seq = self.seq, self.seq + 1
        return encode_packet(
            ControllerPacket(
                seq=seq,
                sender_time_ns=time_ns or time.time_ns(),
                position=position,
                orientation=orientation,
                grip=grip,
                trigger=0.0,
                tracked=tracked,
                hand=self.hand,
            )
        )

    def send(self, data: bytes | None = None, **fields) -> bytes:
        data = data if data is not None else self.packet(**fields)
        self.sock.sendto(data, self.address)
        self.sent.append(data)
        return data

    def close(self):
        self.sock.close()


def test_bad_packets_are_dropped_and_counted_by_reason(running_bridge):
    address, observer, _ = running_bridge
    h = Headset(address)
    base = observer.latest_diagnostics()
    assert base.accepted == 0 and set(base.dropped) >= {
        "truncated",
        "oversized",
        "bad_magic",
        "bad_version",
        "non_finite",
        "bad_quaternion",
        "out_of_range",
        "replayed",
        "reordered",
        "stale",
    }
    good = h.send()  # accepted (seq 0)
    h.send(good[:30])  # truncated
    h.send(good[:3])  # truncated
    h.send(good + b"\x00" * 9)  # oversized
    h.send(b"\x00" * 4000)  # oversized
    h.send(b"JUNK" + good[4:])  # bad_magic
    h.send(good[:4] + bytes([7]) + good[5:])  # bad_version
    h.send(position=(math.nan, 0.0, 0.0))  # non_finite
    h.send(orientation=(0.0, math.inf, 0.0, 1.0))  # non_finite
    h.send(grip=math.nan)  # non_finite
    h.send(orientation=(0.0, 0.0, 0.0, 0.0))  # bad_quaternion
    h.send(grip=1.7)  # out_of_range
    h.send(good)  # replayed
    now = time.time_ns()
    h.send(seq=20, time_ns=now)  # accepted
    h.send(seq=18, time_ns=now - 5_000_000)  # reordered
    h.send(seq=20, time_ns=now)  # replayed
    h.send(seq=21, time_ns=now - 500_000_000)  # stale
    h.send(seq=22, time_ns=now + 7_000_000)  # accepted
    h.send(seq=23, time_ns=time.time_ns() + 10_000_000_000)  # future: 10 s ahead of the bridge's clock
    Headset(address).send(seq=30)  # other_source: this hand follows the first socket
    h.send(encode_request(bytes(16), bytes(32)))  # bad_hello: a session request, but this bridge has no pairing
    expected = {
        "truncated": 2,
        "oversized": 2,
        "bad_magic": 1,
        "bad_version": 1,
        "non_finite": 3,
        "bad_quaternion": 1,
        "out_of_range": 1,
        "replayed": 2,
        "reordered": 1,
        "stale": 1,
        "future": 1,
        "other_source": 1,
        "bad_hello": 1,
        "hello_limited": 0,
        "bad_flags": 0,
        "unauthenticated": 0,
        "bad_tag": 0,
        "internal": 0,
    }
    diag = observer.wait_diagnostics(lambda d: d.accepted == 3 and sum(d.dropped.values()) == sum(expected.values()))
    assert diag.dropped == expected
    assert until(lambda: len(observer.controller) == 3)
    assert [c.sender_seq for c in observer.controller] == [0, 20, 22]
    assert [c.header.seq for c in observer.controller] == [0, 1, 2]  # +1 per published message
    assert observer.targets == []  # never grabbed
    h.close()


# Malformed datagrams as fast as one process can send them: random bytes, NaN, a wrong version, a zero quaternion.
FLOODER = textwrap.dedent("""
    import math, os, random, socket, struct, sys
    body = struct.Struct("<4sBBHIQ3f4fff")
    address = (sys.argv[1], int(sys.argv[2]))
    rng = random.Random(3)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    print("flooding", flush=True)
    n = 0
    while True:
        kind = n % 5
        if kind == 0:
            data = os.urandom(rng.randrange(0, 200))
        elif kind == 1:
            data = body.pack(b"XRTC", 1, 1, 0, n, 0, math.nan, 0, 0, 0, 0, 0, 1, 0, 0)
        elif kind == 2:
            data = body.pack(b"XRTC", 9, 1, 0, n, 0, 0, 0, 0, 0, 0, 0, 1, 0, 0)
        elif kind == 3:
            data = body.pack(b"XRTC", 1, 1, 0, n, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0)
        else:
            data = os.urandom(56)
        try:
            sock.sendto(data, address)
        except OSError:  # ENOBUFS when the kernel is the bottleneck: keep flooding
            pass
        n += 1
""")


def test_garbage_flood_does_not_starve_a_valid_stream(running_bridge):
    address, observer, bridge = running_bridge
    valid = Headset(address)
    replayer = Headset(address)
    rate_hz, n_valid = 144.0, 288
    stop = threading.Event()

    def replay():
        # a replay attacker re-sends packets it captured from the victim, about 1000 times a second, once the
        # victim's stream holds its own queue. Earlier, the victim's packets wait in the shared queue behind the
        # flood, or are dropped there by the kernel, so a copy can reach the bridge first and is then
        # indistinguishable from the original: a CI run saw the replayer win the stream that way.
        until(lambda: valid.sock.getsockname() in bridge.udp.pinned_sources or stop.is_set(), timeout=30)
        while not stop.is_set():
            if len(valid.sent) > 3:
                replayer.send(valid.sent[-4])
            time.sleep(0.001)

    flooder = subprocess.Popen([sys.executable, "-c", FLOODER, *map(str, address)], stdout=subprocess.PIPE, text=True)
    replay_thread = threading.Thread(target=replay, daemon=True)
    try:
        assert flooder.stdout.readline().strip() == "flooding"
        assert until(lambda: sum(observer.latest_diagnostics().dropped.values()) > 1000)
        replay_thread.start()
        start = time.perf_counter()
        pinned_sent: list[int] = []  # send times of the valid packets sent while their source had its own queue
        # grab at once so every valid packet yields a payload target
        for i in range(n_valid):
            t_ns = time.time_ns()
            if valid.sock.getsockname() in bridge.udp.pinned_sources:
                pinned_sent.append(t_ns)
            valid.send(grip=1.0, position=(0.0, 0.3 + 0.0002 * i, 0.0), time_ns=t_ns)
            delay = start + (i + 1) / rate_hz - time.perf_counter()
            if delay > 0:
                time.sleep(delay)
        pinned = bridge.udp.pinned_sources  # now: an idle pin expires soon after the stream ends
    finally:
        stop.set()
        flooder.kill()
        flooder.wait(5)
        replay_thread.join(5) if replay_thread.is_alive() else None
    # Before its source is pinned a valid packet waits in the shared queue behind the flood, where the kernel may
    # drop it (how many, the machine's load decides); once pinned, every one is accepted (a controller state) and
    # becomes a payload target, unless a newer one of the same turn superseded it (latest wins: counted)
    assert pinned_sent, "the valid source never got its own queue"
    assert until(lambda: set(pinned_sent) <= {c.sender_stamp_ns for c in observer.controller}, timeout=30), (
        len(pinned_sent),
        len(observer.controller),
    )
    diag = observer.wait_diagnostics(lambda d: d.accepted >= len(observer.controller))
    superseded = diag.counts["targets_superseded"]
    assert diag.accepted == len(observer.controller)
    assert until(lambda: len(observer.targets) + superseded == diag.accepted), (len(observer.targets), superseded)
    seqs = [t.header.seq for t in observer.targets]
    assert seqs == list(range(len(seqs)))
    dropped = sum(diag.dropped.values())
    print(
        f"flood: {dropped} dropped by the bridge while {len(observer.controller)}/{n_valid} valid samples arrived"
        f" ({len(observer.targets)} targets, {superseded} superseded);"
        f" by reason {diag.dropped}"
    )
    assert dropped > 10 * n_valid  # the flood really was one
    # the copies come from another address while the victim's stream is live: refused as such
    assert diag.dropped["other_source"] > 0 and diag.dropped["internal"] == 0
    # the valid sender got its own queue; the replayer, whose packets were never accepted, did not
    assert valid.sock.getsockname() in pinned and replayer.sock.getsockname() not in pinned
    valid.close()
    replayer.close()


def test_packets_from_the_future_or_another_source_cost_the_headset_nothing(running_bridge):
    # Before: one packet stamped 10 s ahead (from anywhere) made the real headset's next 850 packets stale, and a
    # sequence number far ahead from another address would have made them all "reordered".
    address, observer, _ = running_bridge
    headset, stranger = Headset(address), Headset(address)
    n = 60
    for i in range(n):
        headset.send()
        if i == 10:
            headset.send(seq=headset.seq + 1000, time_ns=time.time_ns() + 10_000_000_000)  # spoofed as the headset
            stranger.send(seq=headset.seq + 2**31 - 1, time_ns=time.time_ns() + 10_000_000_000)
            stranger.send(seq=headset.seq + 2**31 - 1)  # now, from another address: the hand is the headset's
        time.sleep(0.002)
    diag = observer.wait_diagnostics(lambda d: d.accepted + sum(d.dropped.values()) == n + 3)
    assert diag.accepted == n and diag.dropped["future"] == 2 and diag.dropped["other_source"] == 1, diag.dropped
    assert until(lambda: len(observer.controller) == n)
    assert [c.sender_seq for c in observer.controller] == list(range(n))
    headset.close()
    stranger.close()


def test_grab_move_release_in_the_cell_frame(running_bridge):
    address, observer, _ = running_bridge
    h = Headset(address)
    left = Headset(address, hand="left")
    yaw = math.radians(30)
    # in XR, +yaw about +y (up) turns the controller to the operator's left
    turned = (0.0, math.sin(yaw / 2), 0.0, math.cos(yaw / 2))
    sent = 0

    def send(headset: Headset, **fields) -> None:
        # one packet a turn: each waits for the last one's controller state (a burst may be one turn, whose
        # superseded targets are never published: test_one_turn_publishes_the_newest_target_only)
        nonlocal sent
        headset.send(**fields)
        sent += 1
        assert until(lambda: len(observer.controller) == sent)

    send(h, grip=0.0)  # released: no target
    send(h, grip=0.5)  # between the thresholds: still released
    send(h, grip=0.9)  # grab, at home
    send(h, grip=0.9, position=(0.0, 0.35, -0.1))  # 0.1 forward, 0.05 up
    send(h, grip=0.5, position=(0.0, 0.35, -0.1), orientation=turned)  # hysteresis: still held; turned left
    send(left, grip=1.0, position=(0.5, 0.0, 0.0))  # the other hand moves nothing
    send(h, grip=0.9, position=(0.0, 0.35, -0.1), tracked=False)  # tracking lost: held still
    send(h, grip=0.1, position=(0.0, 0.35, -0.1), orientation=turned)  # release
    send(h, grip=0.0, position=(0.2, 0.1, 0.3))  # moving away released: nothing follows
    assert until(lambda: len(observer.controller) == 9)
    assert until(lambda: len(observer.targets) == 4)
    diag = observer.wait_diagnostics(lambda d: d.accepted == 9)
    assert not diag.grabbed and sum(diag.dropped.values()) == 0 and diag.counts["targets_superseded"] == 0

    first, moved, turned_target, held = observer.targets
    assert all(t.source == "headset" for t in observer.targets)
    assert [t.header.seq for t in observer.targets] == [0, 1, 2, 3]
    assert first.pose.position.as_list() == pytest.approx([0.0, 0.0, 0.3], abs=1e-6)
    # forward in XR (-z) is +x in the cell, up (+y) is +z
    assert moved.pose.position.as_list() == pytest.approx([0.1, 0.0, 0.35], abs=1e-6)
    # the hand turned about itself (it holds the payload at its centre): same place, yawed left = +z rotation
    assert turned_target.pose.position.as_list() == pytest.approx([0.1, 0.0, 0.35], abs=1e-6)
    r = Transform.from_pose(turned_target.pose).rotation
    assert np.linalg.det(r) == pytest.approx(1.0)
    assert r @ [1.0, 0.0, 0.0] == pytest.approx([math.cos(yaw), math.sin(yaw), 0.0], abs=1e-6)
    assert turned_target.pose.orientation.as_list() == pytest.approx(
        [0, 0, math.sin(yaw / 2), math.cos(yaw / 2)], abs=1e-6
    )
    assert held.pose == turned_target.pose

    hands = [c.hand for c in observer.controller]
    assert hands.count("left") == 1
    right = [c for c in observer.controller if c.hand == "right"]
    assert right[3].pose.position.as_list() == pytest.approx([0.1, 0.0, 0.35], abs=1e-6)
    assert right[5].tracked is False
    h.close()
    left.close()


def test_one_turn_publishes_the_newest_target_only():
    """Latest wins: samples that arrive together are one turn; every one goes through the clutch and is published
    as a controller state, but only the newest payload target is, and the others are counted as superseded."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = BridgeConfig(
        cell=CELL, home=HOME, workspace=BOX, udp_port=0, bus=BusConfig(listen=(endpoint,), rendezvous=None)
    )
    with (
        InputBridge(config) as bridge,
        open_session(BusConfig(listen=(), connect=(endpoint,), rendezvous=None)) as session,
    ):
        observer = Observer(session)
        assert until(lambda: (bridge.publish_diagnostics() and False) or observer.diagnostics)  # subscriptions matched
        udp = bridge.udp
        assert udp is not None
        h = Headset(bridge.address)
        h.send(grip=0.9)  # grab at home
        h.send(grip=0.9, position=(0.0, 0.35, -0.1))
        h.send(grip=0.9, position=(0.0, 0.30, -0.05))  # the newest while held
        h.send(grip=0.1, position=(0.0, 0.30, -0.05))  # released in the same turn: no target of its own
        accepted = bridge.tick(udp, timeout=5.0)
        assert len(accepted) == 4 and [a.event for a in accepted] == ["grab", None, None, "release"]
        assert until(lambda: len(observer.controller) == 4 and len(observer.targets) == 1)
        (target,) = observer.targets
        assert target.header.seq == 0 and target.origin_stamp_ns == accepted[2].packet.sender_time_ns
        assert target.pose.position.as_list() == pytest.approx([0.05, 0.0, 0.3], abs=1e-6)
        assert [c.sender_seq for c in observer.controller] == [0, 1, 2, 3]
        assert bridge.counts()["targets_superseded"] == 2

        h.send(grip=0.9, position=(0.0, 0.30, -0.05))  # a turn of one sample: its own target
        assert len(bridge.tick(udp, timeout=5.0)) == 1
        assert until(lambda: len(observer.targets) == 2) and observer.targets[1].header.seq == 1
        assert bridge.counts()["targets_superseded"] == 2
        h.close()


def test_bridge_config_from_the_cell_file():
    from schemas.cell import CellFileError, load_cell_file

    try:
        cell = load_cell_file("ur5_trio")
    except CellFileError:
        pytest.skip("cells/ur5_trio.yaml is not there yet")
    config = BridgeConfig.for_cell(cell, udp_port=0)
    assert config.cell == "ur5_trio"
    assert config.home.position.as_list() == pytest.approx(list(cell.payload.home.xyz))
    assert config.workspace == cell.workspace
