"""The bridge's UDP port: a pinned source keeps its own kernel queue while another source floods the port."""

from __future__ import annotations

import socket
import time

import pytest

from services.input_bridge.udp import ControllerSocket

pytestmark = pytest.mark.skipif(not hasattr(socket, "SO_REUSEPORT"), reason="pinning needs SO_REUSEPORT")


def sender() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind(("127.0.0.1", 0))
    return s


def drain(port: ControllerSocket, timeout: float = 30.0) -> list[tuple[bytes, tuple]]:
    """Everything queued: what the port gives until it has nothing more, waiting up to ``timeout`` for the first
    datagram only (the senders here have sent before: the kernel holds it all already, however busy the machine
    is; a deadline over the whole read could pass before the first read on a loaded one)."""
    got: list[tuple[bytes, tuple]] = []
    deadline = time.monotonic() + timeout
    while True:
        batch = [(bytes(d), src) for d, src in port.receive(0.02)]
        got += batch
        if (not batch and got) or time.monotonic() > deadline:
            return got


def test_pinned_source_survives_a_full_shared_queue():
    port = ControllerSocket("127.0.0.1", 0, recv_size=2048)
    good, flood = sender(), sender()
    try:
        good.sendto(b"hello", port.address)
        ((data, source),) = drain(port)
        assert data == b"hello" and source == good.getsockname()
        port.pin(source)
        assert port.pinned_sources == [source]

        # overflow the shared queue without reading it, then the pinned source speaks
        flood.setblocking(False)
        for _ in range(100_000):
            try:
                flood.sendto(b"x" * 1000, port.address)
            except BlockingIOError:
                break
        for i in range(50):
            good.sendto(b"good %d" % i, port.address)
        got = drain(port)
        good_ones = [d for d, src in got if src == source]
        assert good_ones[:50] == [b"good %d" % i for i in range(50)]  # all there, in order, read first
        assert any(src == flood.getsockname() for _, src in got)  # the flood is still read, after them
    finally:
        good.close()
        flood.close()
        port.close()


def test_a_second_bridge_on_the_same_port_is_refused():
    first = ControllerSocket("127.0.0.1", 0, recv_size=2048)
    try:
        with pytest.raises(OSError):
            ControllerSocket("127.0.0.1", first.address[1], recv_size=2048)
    finally:
        first.close()


def test_idle_pins_expire_and_the_oldest_is_evicted():
    port = ControllerSocket("127.0.0.1", 0, recv_size=2048, max_pinned=2, pin_idle_s=0.05)
    try:
        port.pin(("127.0.0.1", 40001))
        port.pin(("127.0.0.1", 40002))
        port.pin(("127.0.0.1", 40003))
        assert port.pinned_sources == [("127.0.0.1", 40002), ("127.0.0.1", 40003)]
        time.sleep(0.1)
        list(port.receive(0.0))
        assert port.pinned_sources == []
    finally:
        port.close()
