"""The bridge's web side: HTTPS (and plain HTTP for ``adb reverse`` on localhost) serving the WebXR page, and
the page's WebSocket at ``/ws``.

One asyncio loop in a thread of its own, so the UDP loop is untouched. On the WebSocket:

- the server's first message is text ``{"type": "challenge", "pairing": true, "salt": HEX, "nonce": HEX}``: this
  run's salt and a fresh nonce;
- the client answers ``{"type": "hello", "proof": HEX}``, the proof being ``HMAC-SHA256(session key, label ||
  nonce)`` (session.py); with pairing on a wrong or missing proof closes the connection (4003) and is counted, a
  hello that is not one (binary, not JSON, too long or nested too deep) closes it with 1008/1009 (web_pairing.py);
- after that, each binary message is one controller packet (docs/udp_protocol.md, no auth tag needed: the
  connection is paired), handed to ``on_packet`` exactly as a datagram would be, so the same core, filters and
  counters apply; each connection is a source of its own, released when it closes;
- the server sends text ``{"type": T, "msg": {...}}`` for the bus messages the page shows (T = ``state``,
  ``planner``, ``target``, ``bridge``), latest-wins per (type, key): a slow headset gets the newest joint
  states, never a backlog.

What a client without the code can make the server hold is bounded (``WebLimits``) and counted (``counts``,
``held()``): TCP connections, in all and per address, counted from the accept on, so TLS handshakes too; hellos
pending, in all and per address; pairing attempts, through one limiter for everyone (limits.AttemptLimiter); and
the page cache (site.py).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import ssl
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from websockets.asyncio.server import ServerConnection, serve
from websockets.datastructures import Headers
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response

from .config import WebLimits
from .limits import AttemptLimiter, TokenBucket
from .pairing import Pairing
from .session import NONCE_SIZE
from .site import Site
from .web_pairing import (
    CLOSE_POLICY,
    CLOSE_REFUSED,
    CLOSE_TRY_LATER,
    HelloError,
    PairingGate,
    bounded_json,
    parse_hello,
)

log = logging.getLogger("input_bridge")

MAX_TEXT_MESSAGE = 4096
# websockets' opening handshake timeout (TLS included): how long a silent connection may hold a slot.
OPEN_TIMEOUT_S = 10.0
COUNTERS = (
    "http_requests",
    "http_not_found",
    "ws_connections",
    "ws_paired",
    "ws_refused_code",
    "ws_no_proof",
    "hello_malformed",
    "hello_oversized",
    "hello_timeout",
    "hello_closed",
    "hello_busy",
    "pairing_gave_up",
    "connections_refused",
    "ws_packets",
    "ws_sent",
)


@dataclass(eq=False)  # a set member by identity
class _Client:
    ws: ServerConnection
    pending: dict[tuple[str, str], str] = field(default_factory=dict)
    wake: asyncio.Event = field(default_factory=asyncio.Event)


class _ConnectionGate:
    """TCP connections, from the accept (before any TLS handshake) to the close, in all and per address.

    websockets makes one ServerConnection per accepted socket; the factory here refuses one over the total by
    raising (asyncio then drops the socket), and one over its address's share once the address is known. A
    connection whose TLS handshake never completes is never told it closed: it counts until the handshake's
    timeout has passed."""

    def __init__(self, limits: WebLimits, counts: dict[str, int]):
        self.limits = limits
        self.counts = counts
        self.opening: dict[ServerConnection, float] = {}  # accepted, not yet connected (TLS handshake)
        self.by_ip: dict[str, int] = {}
        self.open = 0

    @property
    def total(self) -> int:
        return len(self.opening) + self.open

    def factory(self, protocol, server, **kwargs) -> ServerConnection:
        now = time.monotonic()
        if self.total >= self.limits.max_connections:
            for conn, t in list(self.opening.items()):  # handshakes that timed out without a word
                if now - t > OPEN_TIMEOUT_S + 1.0:
                    del self.opening[conn]
        if self.total >= self.limits.max_connections:
            self.counts["connections_refused"] += 1
            raise ConnectionRefusedError(f"{self.total} connections open, at most {self.limits.max_connections}")
        conn = _CountedConnection(protocol, server, **kwargs)
        conn.gate = self
        self.opening[conn] = now
        return conn

    def connected(self, conn: _CountedConnection, ip: str) -> bool:
        self.opening.pop(conn, None)
        if self.by_ip.get(ip, 0) >= self.limits.max_connections_per_ip:
            self.counts["connections_refused"] += 1
            return False
        self.by_ip[ip] = self.by_ip.get(ip, 0) + 1
        self.open += 1
        return True

    def closed(self, conn: _CountedConnection, ip: str | None) -> None:
        self.opening.pop(conn, None)
        if ip is None:
            return
        self.open -= 1
        n = self.by_ip.get(ip, 0) - 1
        if n > 0:
            self.by_ip[ip] = n
        else:
            self.by_ip.pop(ip, None)


class _CountedConnection(ServerConnection):
    gate: _ConnectionGate
    counted_ip: str | None = None

    def connection_made(self, transport) -> None:
        super().connection_made(transport)
        peer = transport.get_extra_info("peername")
        ip = str(peer[0]) if peer else "?"
        if self.gate.connected(self, ip):
            self.counted_ip = ip
        else:
            transport.abort()

    def connection_lost(self, exc) -> None:
        self.gate.closed(self, self.counted_ip)
        self.counted_ip = None
        super().connection_lost(exc)


class WebServer:
    """``start()`` binds the listeners (raises if a port is taken) and returns once they accept; ``stop()``."""

    def __init__(
        self,
        site: Site,
        on_packet: Callable[[bytes, tuple], object],
        pairing: Pairing | None,
        welcome: Callable[[], dict],
        https: tuple[str, int, ssl.SSLContext] | None,
        http: tuple[str, int] | None,
        on_close: Callable[[tuple], None] = lambda peer: None,
        limits: WebLimits | None = None,
        on_open: Callable[[tuple], None] = lambda peer: None,
    ):
        self.site = site
        self.on_packet = on_packet
        self.on_close = on_close
        self.on_open = on_open
        self.pairing = pairing
        self.welcome = welcome
        self._https = https
        self._http = http
        self.limits = limits or WebLimits()
        self.counts = dict.fromkeys(COUNTERS, 0)
        self.addresses: dict[str, tuple[str, int]] = {}
        self._loop: asyncio.AbstractEventLoop | None = None
        self._clients: set[_Client] = set()
        self._thread: threading.Thread | None = None
        self._ready = threading.Event()
        self._error: BaseException | None = None
        self._stop: asyncio.Event | None = None
        self._connections = _ConnectionGate(self.limits, self.counts)
        self._refusal_log = TokenBucket(1.0, 5)
        lim = self.limits
        self.limiter = AttemptLimiter(lim.pairing_burst, lim.pairing_interval_s, lim.pairing_max_interval_s)
        self._gate = PairingGate(
            self.limiter, lim.max_pending_hellos, lim.max_pending_hellos_per_ip, lim.pairing_wait_s
        )

    def held(self) -> dict[str, int]:
        """What clients hold in the server now, each bounded: connections, pending hellos, paired pages, cache."""
        files, size = self.site.cached
        return {
            "connections": self._connections.total,
            "pending_hellos": self._gate.pending_total,
            "pairing_queue": self._gate.queued,
            "paired_clients": len(self._clients),
            "page_cache_files": files,
            "page_cache_bytes": size,
        }

    def counters(self) -> dict[str, int]:
        return {
            **self.counts,
            "http_refused_paths": self.site.refused,
            "pairing_failures": self.limiter.failures,
            "pairing_waited": self._gate.waited,
        }

    def start(self, timeout: float = 10.0) -> None:
        self._thread = threading.Thread(target=self._run, name="bridge-web", daemon=True)
        self._thread.start()
        if not self._ready.wait(timeout):
            raise RuntimeError("web server did not start in time")
        if self._error is not None:
            raise self._error

    def stop(self, timeout: float = 5.0) -> None:
        if self._loop is not None and self._stop is not None and self._thread and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._stop.set)
            self._thread.join(timeout)

    @property
    def has_clients(self) -> bool:
        return bool(self._clients)

    def publish(self, kind: str, key: str, text: str) -> None:
        """Queue a bus message for every paired page; safe from any thread (zenoh's callbacks)."""
        loop = self._loop
        if loop is not None and self._clients:
            loop.call_soon_threadsafe(self._fan_out, kind, key, text)

    def _fan_out(self, kind: str, key: str, text: str) -> None:
        for client in self._clients:
            client.pending[(kind, key)] = text
            client.wake.set()

    def _run(self) -> None:
        try:
            asyncio.run(self._main())
        except BaseException as exc:
            if self._ready.is_set():
                log.exception("web server stopped")
            else:  # start() raises it
                self._error = exc
                self._ready.set()

    async def _main(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._stop = asyncio.Event()
        opts: dict[str, Any] = dict(
            process_request=self._process_request,
            max_size=MAX_TEXT_MESSAGE,
            compression=None,
            server_header="multiarm-teleop",
            ping_interval=5,
            ping_timeout=10,
            open_timeout=OPEN_TIMEOUT_S,
            create_connection=self._connections.factory,
        )
        servers = []
        try:
            if self._https is not None:
                host, port, ctx = self._https
                servers.append(("https", await serve(self._handler, host, port, ssl=ctx, **opts)))
            if self._http is not None:
                host, port = self._http
                servers.append(("http", await serve(self._handler, host, port, **opts)))
            for scheme, server in servers:
                self.addresses[scheme] = server.sockets[0].getsockname()[:2]
        except BaseException as exc:
            for _, server in servers:
                server.close()
            self._error = exc
            self._ready.set()
            return
        self._ready.set()
        await self._stop.wait()
        self._gate.close()
        for _, server in servers:
            server.close()
        for _, server in servers:
            await server.wait_closed()

    def _process_request(self, connection: ServerConnection, request: Request) -> Response | None:
        path = request.path
        if path.split("?", 1)[0] == "/ws":
            return None  # the WebSocket handshake goes on
        self.counts["http_requests"] += 1
        resource = self.site.get(path)
        if resource is None:
            self.counts["http_not_found"] += 1
            return connection.respond(404, "not found\n")
        headers = Headers(
            [
                ("Content-Type", resource.content_type),
                ("Content-Length", str(len(resource.body))),
                ("Cache-Control", "max-age=3600" if resource.cacheable else "no-cache"),
                ("X-Content-Type-Options", "nosniff"),
                ("Connection", "close"),
            ]
        )
        return Response(200, "OK", headers, resource.body)

    async def _handler(self, ws: ServerConnection) -> None:
        self.counts["ws_connections"] += 1
        peer = _peer(ws)
        if not self._gate.enter(peer[0]):
            self.counts["hello_busy"] += 1
            await _close(ws, CLOSE_TRY_LATER, "too many clients pairing: try again later")
            return
        try:
            paired = await self._pair(ws, peer)
        finally:
            self._gate.leave(peer[0])
        if not paired:
            return
        client = _Client(ws)
        self._clients.add(client)
        writer = asyncio.create_task(self._writer(client))
        try:
            self.on_open(peer)  # a paired page: the bridge relays the bus to it from now on
            await ws.send(json.dumps({"type": "welcome", **self.welcome()}))
            async for message in ws:
                if isinstance(message, bytes):
                    self.counts["ws_packets"] += 1
                    self.on_packet(message, peer)
                else:
                    await self._on_text(ws, message)
        except ConnectionClosed:
            pass
        finally:
            self._clients.discard(client)
            writer.cancel()
            self.on_close(peer)

    async def _pair(self, ws: ServerConnection, peer: tuple) -> bool:
        """The challenge, the hello, the limiter and the proof; closes the connection unless it paired."""
        nonce = os.urandom(NONCE_SIZE)
        pairing = self.pairing
        challenge = {"type": "challenge", "pairing": pairing is not None, "nonce": nonce.hex()}
        if pairing is not None:
            challenge["salt"] = pairing.salt.hex()
        try:
            await ws.send(json.dumps(challenge))
            hello = parse_hello(await asyncio.wait_for(ws.recv(), self.limits.hello_timeout_s))
            if pairing is not None:
                if not isinstance(hello.get("proof"), str):
                    raise HelloError(CLOSE_REFUSED, "pairing code refused", "ws_no_proof")
                if not await self._gate.admit(peer[0]):
                    raise HelloError(CLOSE_TRY_LATER, "pairing attempts limited: try again later", "pairing_gave_up")
                if not pairing.accepts_proof(hello["proof"], nonce):
                    self.limiter.failed()
                    raise HelloError(CLOSE_REFUSED, "pairing code refused", "ws_refused_code")
                self.limiter.succeeded()
        except TimeoutError:
            self.counts["hello_timeout"] += 1
            await _close(ws, CLOSE_POLICY, "no hello in time")
            return False
        except ConnectionClosed:  # gone, or sent more than the WebSocket's message limit (closed 1009)
            self.counts["hello_closed"] += 1
            return False
        except HelloError as exc:
            self.counts[exc.counter] += 1
            if self._refusal_log.take():  # all are counted; the log sums them up once a report period
                log.warning("refused a web client from %s:%s: %s", *peer, exc.reason)
            await _close(ws, exc.code, exc.reason)
            return False
        self.counts["ws_paired"] += 1
        return True

    async def _on_text(self, ws: ServerConnection, text: str) -> None:
        try:
            msg = bounded_json(text, MAX_TEXT_MESSAGE)
        except HelloError:
            return
        if isinstance(msg, dict) and msg.get("type") == "ping":
            t = msg.get("t")
            t = t if isinstance(t, int | float) and not isinstance(t, bool) else None
            await ws.send(json.dumps({"type": "pong", "t": t, "server_ns": time.time_ns()}))

    async def _writer(self, client: _Client) -> None:
        try:
            while True:
                await client.wake.wait()
                client.wake.clear()
                batch, client.pending = client.pending, {}
                for (kind, _), text in batch.items():
                    # the bus JSON goes through as it came: no decode and re-encode per message per page
                    await client.ws.send(f'{{"type":"{kind}","msg":{text}}}')
                    self.counts["ws_sent"] += 1
        except ConnectionClosed:
            pass


def _peer(ws: ServerConnection) -> tuple[str, int]:
    try:
        host, port = ws.remote_address[:2]
        return str(host), int(port)
    except (TypeError, ValueError):
        return "?", 0


async def _close(ws: ServerConnection, code: int, reason: str) -> None:
    with contextlib.suppress(ConnectionClosed):
        await ws.close(code, reason)
