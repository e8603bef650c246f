"""The bridge's UDP port, with source pinning so a flood of garbage cannot starve a headset's stream.

One socket on one port shares one kernel queue: a flood fills it and the headset's datagrams are dropped by the
kernel before the bridge ever sees them, however fast it rejects garbage. So once a source has sent a packet the
bridge *accepted*, the bridge opens a second socket on the same port (SO_REUSEPORT) connected to that source.
Linux delivers a datagram to the connected socket whose 4-tuple matches before any unconnected one, so that
source gets a queue of its own, and it is read first. A source that never sent a valid packet is never pinned;
pins are few (``max_pinned``) and expire after ``pin_idle_s`` of silence (a restarted app gets a new port).
Where SO_REUSEPORT is missing, pinning is off and everything shares the one queue.
"""

from __future__ import annotations

import logging
import select
import socket
import time
from collections.abc import Iterator

log = logging.getLogger("input_bridge")

Address = tuple[str, int]

# A deep kernel buffer rides out a burst while Python drains it; the kernel caps it at net.core.rmem_max.
SOCKET_RCVBUF = 4 * 1024 * 1024
# Datagrams read from one socket per turn: bounds how long a pinned stream waits behind the shared queue.
BATCH = 64


def _new_socket(reuse_port: bool) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    if reuse_port:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEPORT, 1)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SOCKET_RCVBUF)
    sock.setblocking(False)
    return sock


class ControllerSocket:
    def __init__(
        self,
        host: str,
        port: int,
        recv_size: int,
        pin_sources: bool = True,
        max_pinned: int = 4,
        pin_idle_s: float = 2.0,
    ):
        self.pinning = pin_sources and hasattr(socket, "SO_REUSEPORT")
        self.max_pinned = max_pinned
        self.pin_idle_s = pin_idle_s
        if self.pinning:
            # SO_REUSEPORT would let a second bridge on the same port silently take half the packets: claim the
            # port without it first, so a port in use fails here as it would without pinning.
            with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
                probe.bind((host, port))
                port = probe.getsockname()[1]
        self._shared = _new_socket(self.pinning)
        try:
            self._shared.bind((host, port))
        except OSError:
            self._shared.close()
            raise
        self._buf = bytearray(recv_size)
        self._view = memoryview(self._buf)
        self._pinned: dict[Address, socket.socket] = {}
        self._last_seen: dict[Address, float] = {}
        self._next_sweep = time.monotonic() + pin_idle_s

    @property
    def address(self) -> Address:
        return self._shared.getsockname()

    @property
    def pinned_sources(self) -> list[Address]:
        return list(self._pinned)

    def pin(self, source: Address) -> None:
        """Give ``source`` its own queue (call after accepting a packet from it); cheap when already pinned."""
        if not self.pinning:
            return
        if source in self._pinned:
            self._last_seen[source] = time.monotonic()
            return
        if len(self._pinned) >= self.max_pinned:
            self._unpin(min(self._last_seen, key=self._last_seen.__getitem__))
        sock = _new_socket(True)
        try:
            sock.bind(self.address)
            sock.connect(source)
        except OSError as exc:
            sock.close()
            log.warning("could not pin source %s:%d (%s); it shares the common queue", *source, exc)
            return
        self._pinned[source] = sock
        self._last_seen[source] = time.monotonic()
        log.info("pinned source %s:%d to its own queue", *source)

    def _unpin(self, source: Address) -> None:
        self._pinned.pop(source).close()
        del self._last_seen[source]
        log.info("unpinned idle source %s:%d", *source)

    def _sweep(self, now: float) -> None:
        """Unpins the sources silent for ``pin_idle_s``. A pin with datagrams still queued is kept: its source
        spoke, the bridge was late to read it (a stall, a flood's backlog), and closing the socket would drop what
        it holds."""
        idle = [s for s, t in self._last_seen.items() if now - t > self.pin_idle_s]
        if not idle:
            return
        try:
            waiting, _, _ = select.select([self._pinned[s] for s in idle], [], [], 0.0)
        except (OSError, ValueError):
            waiting = []
        for source in idle:
            if self._pinned[source] not in waiting:
                self._unpin(source)

    def receive(self, timeout: float) -> Iterator[tuple[memoryview, Address]]:
        """Waits up to ``timeout`` s, then yields one bounded batch of (datagram, source), pinned sources first.
        Each datagram view is valid only until the next one is yielded."""
        now = time.monotonic()
        if now >= self._next_sweep:
            self._sweep(now)
            self._next_sweep = now + self.pin_idle_s
        sockets = [*self._pinned.values(), self._shared]
        try:
            readable, _, _ = select.select(sockets, [], [], timeout)
        except (OSError, ValueError):
            return
        ready = set(readable)
        for source, sock in list(self._pinned.items()):
            if sock in ready:
                for _ in range(BATCH):
                    try:
                        n = sock.recv_into(self._buf)
                    except OSError:  # BlockingIOError when drained; a closed pin is simply skipped
                        break
                    yield self._view[:n], source
        if self._shared in ready:
            for _ in range(BATCH):
                try:
                    n, source = self._shared.recvfrom_into(self._buf)
                except OSError:
                    break
                yield self._view[:n], source

    def send(self, data: bytes, source: Address) -> None:
        """A reply to ``source`` (a session hello's), from the port it sent to; never raises."""
        sock = self._pinned.get(source)
        try:
            if sock is not None:
                sock.send(data)
            else:
                self._shared.sendto(data, source)
        except OSError as exc:
            log.debug("reply to %s:%d not sent: %s", *source, exc)

    def close(self) -> None:
        for sock in self._pinned.values():
            sock.close()
        self._pinned.clear()
        self._last_seen.clear()
        self._shared.close()
