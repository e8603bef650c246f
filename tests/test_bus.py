"""The shared bus over real zenoh sessions (peer mode, loopback, explicit endpoints); no mocks."""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import zenoh
from support import free_port, until

from schemas.geometry import Pose
from schemas.messages import JointState, PayloadTarget
from schemas.topics import topic
from services.runtime.bus import (
    BusConfig,
    HealthWatch,
    LatestSubscriber,
    TypedPublisher,
    TypedSubscriber,
    add_bus_arguments,
    alive_services,
    bus_config_from_args,
    declare_health,
    open_session,
)
from services.runtime.lifecycle import Lifecycle

REPO = Path(__file__).resolve().parent.parent
CELL = "testcell"


def target(pub: TypedPublisher, x: float = 0.0) -> PayloadTarget:
    return PayloadTarget(header=pub.next_header(), pose=Pose.from_xyz_quat((x, 0.0, 0.3), (0, 0, 0, 1)), source="test")


@pytest.fixture
def pair():
    """Two peers on loopback: ``a`` listens on a free port, ``b`` connects to it."""
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    with (
        open_session(BusConfig(listen=(endpoint,), rendezvous=None)) as a,
        open_session(BusConfig(listen=(), connect=(endpoint,), rendezvous=None)) as b,
    ):
        yield a, b


def warm_up(pub: TypedPublisher, received: list, timeout: float = 10.0) -> None:
    """Publish until the subscriber sees something: peers link and declarations propagate asynchronously."""
    assert until(lambda: (pub.put(target(pub)) or True) and bool(received), timeout, poll=0.05), (
        "no message crossed between the sessions"
    )


def handed_over(latest: LatestSubscriber) -> int | None:
    """The seq of the sample a ``wake=True`` subscriber's thread has handed over and take() not taken yet. The
    thread needs the GIL for that, after zenoh has called the other subscribers: seeing the last message on a
    plain subscriber does not say this one has it yet."""
    slot = latest._slot
    return None if slot is None else json.loads(slot.payload.to_bytes())["header"]["seq"]


def test_round_trip_between_two_sessions(pair):
    a, b = pair
    got: list[PayloadTarget] = []
    with (
        TypedSubscriber(b, "payload_target", CELL, got.append) as sub,
        TypedPublisher(a, "payload_target", CELL) as pub,
    ):
        assert sub.key == pub.key == f"teleop/{CELL}/payload/target"
        warm_up(pub, got)
        start = len(got)
        sent = [target(pub, x=0.001 * i) for i in range(50)]
        for msg in sent:
            pub.put(msg)
        assert until(lambda: len(got) >= start + len(sent))
        # the warm-up may still have a message in flight: compare the tail
        assert got[-len(sent) :] == sent
        seqs = [m.header.seq for m in got]
        assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
        assert sub.stats.decode_errors == 0


def test_samples_carry_json_encoding(pair):
    a, b = pair
    samples: list[zenoh.Sample] = []
    with (
        b.declare_subscriber(topic("payload_target").key(CELL), samples.append),
        TypedPublisher(a, "payload_target", CELL) as pub,
    ):
        warm_up(pub, samples)
        assert samples[-1].encoding == zenoh.Encoding.APPLICATION_JSON
        PayloadTarget.model_validate_json(samples[-1].payload.to_bytes())


def test_malformed_payloads_are_counted_and_dropped(pair):
    a, b = pair
    got: list[PayloadTarget] = []
    key = topic("payload_target").key(CELL)
    with (
        TypedSubscriber(b, "payload_target", CELL, got.append) as sub,
        TypedPublisher(a, "payload_target", CELL) as pub,
    ):
        warm_up(pub, got)
        before = len(got)
        a.put(key, b"\x00\xffnot json")
        a.put(key, b'{"header": {"seq": -1, "stamp_ns": 0}, "pose": {}}')  # JSON, but not a PayloadTarget
        a.put(key, b'{"header": {"seq": 1, "stamp_ns": 0}, "pose": {"position": {"x": "NaN"}}}')
        good = target(pub, x=0.1)
        pub.put(good)
        assert until(lambda: len(got) > before and got[-1] == good)
        assert until(lambda: sub.stats.decode_errors == 3)
        assert all(isinstance(m, PayloadTarget) for m in got)
        assert "payload/target" in sub.stats.last_error


def test_callback_exceptions_do_not_escape(pair):
    a, b = pair
    calls = []

    def explode(msg):
        calls.append(msg)
        raise RuntimeError("consumer bug")

    with TypedSubscriber(b, "payload_target", CELL, explode) as sub, TypedPublisher(a, "payload_target", CELL) as pub:
        warm_up(pub, calls)
        pub.put(target(pub))
        assert until(lambda: sub.stats.callback_errors >= 2)


def test_latest_subscriber_keeps_only_the_newest(pair):
    a, b = pair
    seen: list[PayloadTarget] = []
    with (
        LatestSubscriber(b, "payload_target", CELL) as latest,
        TypedSubscriber(b, "payload_target", CELL, seen.append),
        TypedPublisher(a, "payload_target", CELL) as pub,
    ):
        warm_up(pub, seen)
        for _ in range(100):
            pub.put(target(pub))
        last_seq = pub._seq - 1
        assert until(lambda: seen[-1].header.seq == last_seq and handed_over(latest) == last_seq)
        msg = latest.take()
        assert msg is not None and msg.header.seq == last_seq
        assert latest.take() is None  # the 99 before it were overwritten, not queued
        assert latest.latest == msg
        a.put(topic("payload_target").key(CELL), b"garbage")
        assert until(lambda: latest.take() is None and latest.stats.decode_errors == 1)


@pytest.mark.parametrize("wake", [True, False])
def test_latest_subscriber_keeps_the_newest_in_zenoh_with_or_without_its_thread(pair, wake):
    a, b = pair
    seen: list[PayloadTarget] = []
    with (
        LatestSubscriber(b, "payload_target", CELL, wake=wake) as latest,
        TypedSubscriber(b, "payload_target", CELL, seen.append),
        TypedPublisher(a, "payload_target", CELL) as pub,
    ):
        warm_up(pub, seen)
        warm_last = pub._seq - 1
        assert until(lambda: latest.take() is not None and latest.latest.header.seq == warm_last)  # warm-up's taken
        before = latest.stats.received
        for _ in range(50):
            pub.put(target(pub))
        last_seq = pub._seq - 1
        assert until(lambda: seen[-1].header.seq == last_seq and (not wake or handed_over(latest) == last_seq))
        msg = latest.take()
        assert msg is not None and msg.header.seq == last_seq and latest.take() is None
        assert (
            latest.stats.received == before + 1
        )  # the 49 before it never reached Python: nothing was decoded for them
        if not wake:
            with pytest.raises(RuntimeError, match="wake=True"):
                latest.wait(0.01)
    if wake:
        assert latest._pump is not None and not latest._pump.is_alive()  # undeclaring closed the ring


def test_latest_subscriber_on_its_own_thread_gets_the_newest_after_a_slow_message(pair):
    # the planner's way: the subscriber's thread does the work itself; while it is busy the ring keeps the newest
    a, b = pair
    seen: list[PayloadTarget] = []
    got: list[PayloadTarget] = []
    busy, release = threading.Event(), threading.Event()

    def slow(msg: PayloadTarget) -> None:
        got.append(msg)
        if msg.header.seq == 1000:  # marks the message to block on
            busy.set()
            release.wait(10)
        if msg.header.seq == 1001:
            raise RuntimeError("a failing message is counted, and the next one still comes")

    with (
        LatestSubscriber(b, "payload_target", CELL, on_message=slow) as latest,
        TypedSubscriber(b, "payload_target", CELL, seen.append),
        TypedPublisher(a, "payload_target", CELL) as pub,
    ):
        warm_up(pub, seen)
        assert until(lambda: bool(got))
        pub._seq = 1000
        pub.put(target(pub))
        assert busy.wait(10)  # the thread is held inside the callback
        for _ in range(30):
            pub.put(target(pub))
        last_seq = pub._seq - 1
        assert until(lambda: seen[-1].header.seq == last_seq)
        n = len(got)
        release.set()
        assert until(lambda: bool(got[n:]) and got[-1].header.seq == last_seq)
        assert [m.header.seq for m in got[n:]] == [last_seq]  # the 29 before it were replaced, never decoded
        assert latest.take() is None and latest.latest is not None and latest.latest.header.seq == last_seq
        pub._seq = 1001
        pub.put(target(pub))
        assert until(lambda: latest.stats.callback_errors == 1)
        pub.put(target(pub))
        assert until(lambda: got[-1].header.seq == 1002)
    with pytest.raises(ValueError, match="wake=True"):
        LatestSubscriber(b, "payload_target", CELL, wake=False, on_message=slow)


def test_latest_subscriber_hands_its_own_thread_the_newest_after_a_wait(pair):
    # the planner's step-rate bound: on_message waits, then asks for what came meanwhile (newest), and the ring
    # does not hand that one over again afterwards
    a, b = pair
    seen: list[PayloadTarget] = []
    stepped: list[int] = []
    waiting, release = threading.Event(), threading.Event()
    holder: dict = {}

    def wait_then_newest(msg: PayloadTarget) -> None:
        if msg.header.seq == 1000:
            waiting.set()
            release.wait(10)
            msg = holder["sub"].newest(msg)
        stepped.append(msg.header.seq)

    with (
        LatestSubscriber(b, "payload_target", CELL, on_message=wait_then_newest) as latest,
        TypedSubscriber(b, "payload_target", CELL, seen.append),
        TypedPublisher(a, "payload_target", CELL) as pub,
    ):
        holder["sub"] = latest
        warm_up(pub, seen)
        assert until(lambda: bool(stepped))
        n = len(stepped)
        pub._seq = 1000
        pub.put(target(pub))
        assert waiting.wait(10)
        for _ in range(20):
            pub.put(target(pub))
        last_seq = pub._seq - 1
        assert until(lambda: seen[-1].header.seq == last_seq)
        release.set()
        # warm-up targets still in flight may be stepped after n was taken (seen under load): they number < 1000
        assert until(lambda: last_seq in stepped)
        # the newest the ring had at the release: the last one, or (the other subscriber saw it first, the ring
        # got it microseconds later) the one before it, and then the last one once it arrived; never 1000 itself
        # (replaced by the newest) and never one handed over twice
        after = [s for s in stepped[n:] if s >= 1000]
        assert after in ([last_seq], [last_seq - 1, last_seq]), after
        assert latest.latest is not None and latest.latest.header.seq == last_seq
        time.sleep(0.2)
        assert [s for s in stepped[n:] if s >= 1000] == after  # not handed over a second time
        assert latest.newest(target(pub, x=0.3)).pose.position.x == 0.3  # nothing newer: the message itself


def test_latest_subscriber_takes_one_key_only(pair):
    with pytest.raises(ValueError, match="per arm"):
        LatestSubscriber(pair[1], "state", CELL, arm="*")


def test_per_arm_wildcard_subscription(pair):
    a, b = pair
    got: list[JointState] = []
    with TypedSubscriber(b, "state", CELL, got.append, arm="*") as sub:
        assert sub.key == f"teleop/{CELL}/arm/*/state"
        pubs = {arm: TypedPublisher(a, "state", CELL, arm=arm) for arm in ("left", "right")}

        def put_all():
            for arm, pub in pubs.items():
                pub.put(JointState(header=pub.next_header(), arm=arm, names=["j"], q=[0.0], dq=[0.0]))
            return {m.arm for m in got} == set(pubs)

        assert until(put_all, poll=0.05)


def test_publisher_refuses_the_wrong_model(pair):
    a, _ = pair
    with TypedPublisher(a, "controller", CELL) as pub, pytest.raises(TypeError, match="ControllerState"):
        pub.put(PayloadTarget(header=pub.next_header(), pose=Pose()))


def test_liveliness_token_is_visible_to_the_other_session(pair):
    a, b = pair
    with HealthWatch(b, CELL) as watch:
        token = declare_health(a, CELL, "input_bridge")
        assert watch.wait_for(lambda alive: "input_bridge" in alive, timeout=10)
        assert "input_bridge" in alive_services(b, CELL)
        token.undeclare()
        assert watch.wait_for(lambda alive: "input_bridge" not in alive, timeout=10)


def test_rendezvous_peers_reach_each_other_without_router_or_multicast():
    """Embedded default: the first peer takes the rendezvous endpoint, the others join it; two joiners talk."""
    cfg = BusConfig(rendezvous=f"tcp/127.0.0.1:{free_port()}")
    assert cfg.listen == ("tcp/127.0.0.1:0",) and not cfg.multicast_scouting
    with open_session(cfg) as seed, open_session(cfg) as b, open_session(cfg) as c:
        got: list[PayloadTarget] = []
        with TypedSubscriber(c, "payload_target", CELL, got.append), TypedPublisher(b, "payload_target", CELL) as pub:
            warm_up(pub, got)
        assert len(seed.info.peers_zid()) >= 1


def test_bus_config_modes_and_arguments():
    client = BusConfig(mode="client", connect=("tcp/10.0.0.2:7447",))
    assert client.listen == () and client.rendezvous is None
    with pytest.raises(ValueError, match="connect"):
        BusConfig(mode="client")
    with pytest.raises(ValueError, match="listen"):
        BusConfig(mode="client", connect=("tcp/10.0.0.2:7447",), listen=("tcp/127.0.0.1:0",))
    assert BusConfig.router_client("tcp/10.0.0.2:7447") == client
    zcfg = BusConfig(listen=("tcp/127.0.0.1:1234",)).zenoh_config()
    assert "tcp/127.0.0.1:1234" in zcfg.get_json("listen/endpoints")
    assert zcfg.get_json("scouting/multicast/enabled") == "false"

    parser = argparse.ArgumentParser()
    add_bus_arguments(parser)
    args = parser.parse_args(["--bus-mode", "client", "--bus-connect", "tcp/10.0.0.2:7447"])
    assert bus_config_from_args(args) == client
    args = parser.parse_args(["--bus-listen", "tcp/127.0.0.1:5000", "--bus-rendezvous", "none"])
    assert bus_config_from_args(args) == BusConfig(listen=("tcp/127.0.0.1:5000",), rendezvous=None)


def test_lifecycle_duration_and_stop():
    with Lifecycle(duration_s=0.05) as life:
        assert life.running
        while life.wait(1.0):
            pass
    assert life.stop_reason == "duration"

    stopped = {}

    def worker():
        with Lifecycle() as inner:  # off the main thread: no signal handlers, stop() only
            stopped["life"] = inner
            inner.wait()

    t = threading.Thread(target=worker)
    t.start()
    assert until(lambda: "life" in stopped)
    stopped["life"].stop("test")
    t.join(5)
    assert not t.is_alive() and stopped["life"].stop_reason == "test"


def test_a_second_signal_forces_and_each_is_announced_once():
    """The launcher's stop: the first SIGINT stops, a second one (or one after any stop) forces, later ones are
    only logged. Real signals to this process, on the main thread where the handlers are installed."""
    heard = []
    before = signal.getsignal(signal.SIGINT)
    with Lifecycle(on_signal=lambda name, first: heard.append((name, first))) as life:
        os.kill(os.getpid(), signal.SIGINT)
        assert until(lambda: not life.running, timeout=5)
        assert life.stop_reason == "SIGINT" and not life.forced.is_set()
        os.kill(os.getpid(), signal.SIGTERM)
        assert until(life.forced.is_set, timeout=5)
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)
    assert heard == [("SIGINT", True), ("SIGTERM", False)] and life.stop_reason == "SIGINT"
    assert signal.getsignal(signal.SIGINT) is before


# The child's publisher blocks rather than drops when congested (zenoh's default drops): "none lost" is this
# test's claim, and a loaded machine's stalled receiver (its callbacks' thread waiting for the GIL) may back the
# link up for a while.
CHILD = textwrap.dedent("""
    import sys
    import zenoh
    from schemas.geometry import Pose
    from schemas.messages import PayloadTarget
    from services.runtime.bus import BusConfig, TypedPublisher, declare_health, open_session
    from services.runtime.lifecycle import Lifecycle

    cfg = BusConfig(listen=(), connect=(sys.argv[1],), rendezvous=None)
    with Lifecycle() as life, open_session(cfg) as session:
        token = declare_health(session, "testcell", "child")
        with TypedPublisher(
            session, "payload_target", "testcell", congestion_control=zenoh.CongestionControl.BLOCK
        ) as pub:
            print("ready", flush=True)
            while life.wait(0.005):
                pub.put(PayloadTarget(header=pub.next_header(), pose=Pose(), source="child"))
    print("stopped by", life.stop_reason, flush=True)
""")


def test_round_trip_across_two_processes():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusConfig(listen=(endpoint,), rendezvous=None)) as session:
        got: list[tuple[PayloadTarget, int]] = []
        sub = TypedSubscriber(session, "payload_target", CELL, lambda m: got.append((m, time.time_ns())))
        watch = HealthWatch(session, CELL)
        child = subprocess.Popen(
            [sys.executable, "-c", CHILD, endpoint],
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )
        try:
            assert watch.wait_for(lambda alive: "child" in alive, timeout=20), (
                child.stderr.read() if child.poll() else ""
            )
            assert until(lambda: len(got) >= 100, timeout=20)
            child.send_signal(signal.SIGTERM)
            out, err = child.communicate(timeout=10)
        finally:
            if child.poll() is None:
                child.kill()
        assert child.returncode == 0, err
        assert "stopped by SIGTERM" in out
        assert watch.wait_for(lambda alive: "child" not in alive, timeout=10)
        seqs = [m.header.seq for m, _ in got]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # in order, none lost
        assert all(m.source == "child" for m, _ in got)
        assert sub.stats.decode_errors == 0
        latencies_us = sorted((rx - m.header.stamp_ns) / 1e3 for m, rx in got)
        print(
            f"one hop, {len(got)} msgs: p50 {latencies_us[len(got) // 2]:.0f} us, "
            f"p90 {latencies_us[int(len(got) * 0.9)]:.0f} us"
        )
        sub.undeclare()
        watch.undeclare()


def test_a_watcher_joins_the_rendezvous_without_holding_it():
    peer = BusConfig(rendezvous="tcp/127.0.0.1:7999", connect=("tcp/127.0.0.1:7001",))
    w = peer.watcher()
    assert w.rendezvous is None and w.connect == ("tcp/127.0.0.1:7001", "tcp/127.0.0.1:7999")
    client = BusConfig.router_client("tcp/10.0.0.2:7447")
    assert client.watcher() == client
