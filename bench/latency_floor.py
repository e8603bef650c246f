"""The latency bench's floor: the packet -> command path with no work at its stages, measured in the same run.

Three hops, the pipeline's own, with processes that only forward what they get: UDP from this process to a relay
logged in as the input bridge, which puts each datagram on the bus; a relay logged in as the planner, whose
subscriber puts each sample on again; and this process's subscriber (the bench's observer, logged in as a
recorder). Paced at the headset's 144 Hz like the pipeline's phase, while the pipeline runs. The floor is its p50
plus the planner's own step time at 144 Hz in the same run (its diagnostics' ``frame_time_us``, paced as it is
there): what the pipeline could not go below with its hops and its IK step alone.
"""

from __future__ import annotations

import os
import socket
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from services.runtime.bus import BusConfig, open_session
from services.runtime.lifecycle import freeze_heap

FLOOR_CELL = "latency_floor"  # a cell of its own: no service of the pipeline subscribes to its keys
FLOOR_TARGET = f"teleop/{FLOOR_CELL}/payload/target"  # what the input bridge's login may put
FLOOR_COMMAND = f"teleop/{FLOOR_CELL}/arm/floor/command"  # what the planner's login may put
FLOOR_PAYLOAD_BYTES = 300
WARM_UP = 30


def _say_ready(ready: Path, text: str) -> None:
    """Write ``ready`` whole at once (a rename): the bench waits for it to exist and then reads it, and a file it
    found before its text was in it once gave it an empty port."""
    tmp = ready.with_name(ready.name + ".tmp")
    tmp.write_text(text)
    os.replace(tmp, ready)


def _wait_matching(pub, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not pub.matching_status.matching:  # zenoh drops what is put before a subscriber is known
        if time.monotonic() > deadline:
            raise TimeoutError("nobody subscribed to the relay's key")
        time.sleep(0.02)


def udp_relay(bus: BusConfig, ready: Path, seconds: float) -> None:
    """The first relay (a process of its own): each datagram on its UDP port, put as it came."""
    with open_session(bus) as session, socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        pub = session.declare_publisher(FLOOR_TARGET)
        sock.bind(("127.0.0.1", 0))
        sock.settimeout(0.1)
        _wait_matching(pub, 30)
        freeze_heap()  # as the services do (lifecycle.freeze_heap): no full collection amid the floor
        _say_ready(ready, str(sock.getsockname()[1]))
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            try:
                data = sock.recv(2048)
            except TimeoutError:
                continue
            pub.put(data)
            if data == b"stop":  # passed on, so the next relay stops too
                break
        pub.undeclare()


def zenoh_relay(bus: BusConfig, ready: Path, seconds: float) -> None:
    """The second relay (a process of its own): each sample of the first relay's key, put on the next key."""
    with open_session(bus) as session:
        pub = session.declare_publisher(FLOOR_COMMAND)
        done = threading.Event()

        def forward(sample) -> None:
            data = sample.payload.to_bytes()
            if data == b"stop":
                done.set()
            pub.put(data)

        sub = session.declare_subscriber(FLOOR_TARGET, forward)
        _wait_matching(pub, 30)
        freeze_heap()
        _say_ready(ready, "ready")
        done.wait(seconds)
        sub.undeclare()
        pub.undeclare()


def measure_floor(
    observer,
    start_relay: Callable[[str, Path], object],
    run_dir: Path,
    count: int,
    rate_hz: float = 144.0,
) -> tuple[np.ndarray, int]:
    """(one-way latencies [ns] over the three hops, datagrams lost) of ``count`` datagrams at ``rate_hz``.
    ``start_relay(kind, ready_file)`` starts one relay process ("udp" or "zenoh") and returns it (a Popen)."""
    latencies: list[int] = []

    def on_sample(sample) -> None:
        t = time.time_ns()
        data = sample.payload.to_bytes()
        if data != b"stop":
            stamp, seq, _ = data.split(b",", 2)
            if int(seq) >= 0:  # negative: warm-up
                latencies.append(t - int(stamp))

    sub = observer.declare_subscriber(FLOOR_COMMAND, on_sample)
    procs = []
    try:
        for kind in ("zenoh", "udp"):  # each relay says it is ready once its own key has a subscriber
            ready = run_dir / f"floor_{kind}.ready"
            procs.append(start_relay(kind, ready))
            deadline = time.monotonic() + 60
            while not ready.exists():
                if time.monotonic() > deadline or procs[-1].poll() is not None:  # type: ignore[attr-defined]
                    raise RuntimeError(f"the floor's {kind} relay did not come up; see {run_dir}")
                time.sleep(0.02)
        port = int((run_dir / "floor_udp.ready").read_text())
        pad = b"x" * FLOOR_PAYLOAD_BYTES
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            start = time.perf_counter()
            for k, seq in enumerate(range(-WARM_UP, count)):
                sock.sendto(f"{time.time_ns()},{seq},".encode() + pad[: FLOOR_PAYLOAD_BYTES - 30], ("127.0.0.1", port))
                delay = start + (k + 1) / rate_hz - time.perf_counter()
                if delay > 0:
                    time.sleep(delay)  # sleeping between packets, as the headset's sender does
            time.sleep(0.3)
            sock.sendto(b"stop", ("127.0.0.1", port))
        for p in procs:
            p.wait(timeout=30)  # type: ignore[attr-defined]
    finally:
        for p in procs:
            if p.poll() is None:  # type: ignore[attr-defined]
                p.kill()  # type: ignore[attr-defined]
                p.wait()  # type: ignore[attr-defined]
        sub.undeclare()
    lat = np.array(latencies, dtype=float)
    return lat, int(count - len(lat))


def floor_figures(chains: list[tuple[np.ndarray, int]], step_us: list[np.ndarray]) -> dict:
    """The floor over rounds: the three hops' p50 and p99 [ms], the paced step's p50 [ms], and their sum."""
    lat = np.concatenate([ns for ns, _ in chains]) / 1e6 if chains else np.array([])
    steps = np.concatenate(step_us) / 1e3 if step_us else np.array([])
    hops = None if len(lat) == 0 else float(np.percentile(lat, 50))
    step = None if len(steps) == 0 else float(np.percentile(steps, 50))
    return {
        "three_hops": {
            "p50": hops,
            "p99": None if len(lat) == 0 else float(np.percentile(lat, 99)),
            "samples": len(lat),
            "lost": int(sum(lost for _, lost in chains)),
            "payload_bytes": FLOOR_PAYLOAD_BYTES,
        },
        "paced_step": {"p50": step, "samples": len(steps)},
        "p50": None if hops is None or step is None else hops + step,
    }
