"""The bridge's UDP port: a pinned source keeps its own kernel queue while another source floods the port."""

from __future__ import annotations

import socket
import time

import pytest

from services.input_bridge.udp import ControllerSocket

pytestmark = pytest.mark.skipif(not hasattr(socket, "SO_REUSEPORT"), reason="pinning needs SO_REUSEPORT")


FLOOD_DATAGRAMS = 20_000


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

        # overflow the shared queue without reading it, then the pinned source speaks. Loopback never blocks the
        # sender (a full queue drops at the receiver): enough datagrams to fill the 4 MB buffer twice over.
        flood.setblocking(False)
        sent = 0
        for _ in range(FLOOD_DATAGRAMS):
            try:
                flood.sendto(b"x" * 1000, port.address)
                sent += 1
            except BlockingIOError:
                break
        for i in range(50):
            good.sendto(b"good %d" % i, port.address)
        got = drain(port)
        good_ones = [d for d, src in got if src == source]
        assert good_ones[:50] == [b"good %d" % i for i in range(50)]  # all there, in order, read first
        flooded = sum(src == flood.getsockname() for _, src in got)
        assert 0 < flooded < sent  # the flood is still read, after them, and it did overflow its queue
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


def test_a_pin_whose_datagrams_wait_unread_outlives_its_idle_time():
    # seen in CI: a flood that took longer than pin_idle_s to send left the pin "idle", and the sweep at the next
    # read closed its socket with the pinned source's 50 datagrams in it
    port = ControllerSocket("127.0.0.1", 0, recv_size=2048, pin_idle_s=0.05)
    good = sender()
    try:
        good.sendto(b"hello", port.address)
        ((_, source),) = drain(port)
        port.pin(source)
        for i in range(5):
            good.sendto(b"late %d" % i, port.address)
        time.sleep(0.1)  # the bridge stalls past the pin's idle time
        # one read: its sweep finds the pin idle with datagrams queued (a second read could sweep it again, empty,
        # if a slow core took the idle time between the two)
        got = [(bytes(d), src) for d, src in port.receive(1.0)]
        assert [d for d, src in got if src == source] == [b"late %d" % i for i in range(5)]
        assert port.pinned_sources == [source]
        time.sleep(0.1)  # now silent, and nothing queued: it goes
        list(port.receive(0.0))
        assert port.pinned_sources == []
    finally:
        good.close()
        port.close()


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
