"""The real bridge's web side against a stranger: path variations and traversal on the page's files, with the
bridge's memory read from /proc; hostile hellos, code guessing, and connections and hellos held open, from real
WebSocket clients and TCP sockets (on other loopback addresses, 127.0.0.2-4, to be other hosts).

Before: 200 GETs with ``./`` repeated in the path grew the bridge from 118 to 452 MB; a hello of 4000 nested ``[``
raised RecursionError (close 1011); codes could be tried at ~290/s with 200 clients, without a lockout."""

from __future__ import annotations

import asyncio
import json
import re
import socket
import time
from concurrent.futures import ThreadPoolExecutor

import pytest
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

from bench.bridge_process import BridgeProcess
from schemas.messages import Header, JointState
from schemas.topics import TOPICS
from services.input_bridge.pairing import derive_key
from services.input_bridge.session import session_key, ws_hello_proof
from services.input_bridge.site import STATIC_DIR, canonical_path

REQUESTS = 1000
MEMORY_BOUND_MB = 10.0


@pytest.fixture(scope="module")
def bridge(tmp_path_factory):
    with BridgeProcess(tmp_path_factory.mktemp("bridge_web")) as b:
        yield b


def page_files(bridge: BridgeProcess) -> dict[str, bytes]:
    """Every file the page may ask for, by its canonical path, with the bytes served for it."""
    paths = ["/", "/api/cell.json"]
    paths += [f"/static/{p.relative_to(STATIC_DIR).as_posix()}" for p in sorted(STATIC_DIR.rglob("*")) if p.is_file()]
    status, body = bridge.get("/api/cell.json")
    assert status == 200
    for robot in json.loads(body)["robots"]:
        paths.append(robot["urdf"])
        status, urdf = bridge.get(robot["urdf"])
        assert status == 200
        paths += sorted({f"/packages/{m}" for m in re.findall(r"package://([^\"'<>\s]+)", urdf.decode())})
    files = {}
    for path in dict.fromkeys(paths):
        status, body = bridge.get(path)
        assert status == 200, path
        files[path] = body
    return files


def variation(path: str, i: int) -> str:
    """The i-th way of writing ``path`` otherwise: dot segments, doubled slashes, escapes, traversal, queries."""
    head, _, name = path.rpartition("/")
    k = 1 + i % 7
    forms = [
        f"{head}/{'./' * k}{name}",
        f"{head}/{'/' * k}{name}",
        f"{head}/x/../{name}",
        f"{head}/%2e/{name}",
        f"{head}/%2E%2E/{head.rsplit('/', 1)[-1]}/{name}",
        f"{head}/{name}?v={i}",
        f"{head}/{name}/",
        f"{head}/.{name}",
        f"{head}%2F{name}",
        f"{head}/{name.upper()}",
        f"{head}/{name}%00.js",
        f"{head}/{name}?{'a' * (200 * k)}",
        f"{'/..' * k}/etc/passwd",
        f"/static/{'..%2F' * k}service.py",
    ]
    return forms[i % len(forms)]


def test_path_variations_keep_the_bridge_memory_bounded(bridge):
    files = page_files(bridge)
    before = bridge.rss_mb()  # each file served once: what the cache legitimately holds is in

    def fetch(i: int) -> tuple[str, str, int, bytes]:
        path = list(files)[i % len(files)]
        asked = variation(path, i)
        status, body = bridge.get(asked)
        return path, asked, status, body

    with ThreadPoolExecutor(8) as pool:
        results = list(pool.map(fetch, range(REQUESTS)))
    after = bridge.rss_mb()
    served = [(p, a) for p, a, status, _ in results if status == 200]
    print(
        f"bridge RSS {before:.1f} MB after serving the page's {len(files)} files once, {after:.1f} MB after "
        f"{REQUESTS} requests with path variations ({len(served)} served, the rest refused)"
    )
    assert after - before < MEMORY_BOUND_MB, (before, after)
    for path, asked, status, body in results:
        # served only when the variation is the same canonical path (a query string, a harmless escape)
        assert status == (200 if canonical_path(asked) == path else 404), (asked, status)
        if status == 200:
            assert body == files[path], asked
    assert any("?" in a for _, a in served) and len(served) < REQUESTS / 4


def test_traversal_and_unreferenced_files_are_refused(bridge):
    for path in [
        "/static/../service.py",
        "/static/%2e%2e/service.py",
        "/static/..%2Fservice.py",
        "/static/%252e%252e/service.py",
        "/static/js/..\\..\\service.py",
        "/robots/../../../etc/passwd",
        "/packages/example-robot-data/robots/ur_description/meshes/ur10/visual/base.dae",  # not this cell's
        "/packages/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf",
        "/packages/example-robot-data/../../../../../etc/passwd",
        "//etc/passwd",
        "/" + "a/" * 600,
    ]:
        assert bridge.get(path)[0] == 404, path


# --- the WebSocket's handshake ------------------------------------------------------------------------------------
CODE = "ABCD-EFGH"
KEY = derive_key(CODE)


def proof(challenge: dict) -> str:
    return ws_hello_proof(session_key(KEY, bytes.fromhex(challenge["salt"])), bytes.fromhex(challenge["nonce"])).hex()


async def attempt(url: str, hello=None, local: str = "127.0.0.1") -> tuple[int | None, str | None]:
    """One client: the challenge, then ``hello`` (a str or bytes message, a function of the challenge, or the right
    proof when None); returns (close code, type of the first message after the challenge)."""
    async with connect(url, open_timeout=30, local_addr=(local, 0)) as ws:
        try:
            challenge = json.loads(await asyncio.wait_for(ws.recv(), 30))
        except ConnectionClosed:  # told to try later before any challenge
            return ws.close_code, None
        if callable(hello) or hello is None:
            hello = json.dumps({"type": "hello", "proof": (hello or proof)(challenge)})
        await ws.send(hello)
        try:
            first = json.loads(await asyncio.wait_for(ws.recv(), 60))["type"]
        except (ConnectionClosed, TimeoutError):
            first = None
        if first == "welcome":
            await ws.close()
    return ws.close_code, first


HOSTILE_HELLOS = [
    ("[" * 4000, 1009),  # before: RecursionError in json.loads, closed with 1011
    ('{"type": "hello", "proof": ' + "[" * 100 + "]" * 100 + "}", 1008),
    ('{"type": "hello", "x": "' + "a" * 600 + '"}', 1009),
    ("x" * 6000, 1009),  # over the WebSocket's own message limit
    (b"\x00" * 56, 1008),  # a packet before pairing
    ("not json", 1008),
    ('["hello"]', 1008),
    ('{"type": "hi"}', 1008),
    ('{"type": "hello"}', 4003),
    ('{"type": "hello", "proof": "zz"}', 4003),
    ('{"type": "hello", "proof": ' + '"' + "0" * 64 + '"}', 4003),
]


def test_hostile_hellos_are_refused_with_a_proper_code_and_pairing_goes_on(bridge):
    for hello, want in HOSTILE_HELLOS:
        code, first = asyncio.run(attempt(bridge.ws_url, hello))
        assert (code, first) == (want, None), (hello[:40], code)
    assert asyncio.run(attempt(bridge.ws_url)) == (1000, "welcome")
    counts = bridge.diagnostics(lambda d: d.counts["ws_paired"] >= 1).counts
    assert counts["hello_malformed"] == 5 and counts["hello_oversized"] == 2 and counts["hello_closed"] == 1, counts
    assert counts["ws_no_proof"] == 1 and counts["ws_refused_code"] == 2, counts
    assert "Traceback" not in bridge.log() and "handler failed" not in bridge.log()


def test_guessing_codes_is_slow_and_never_locks_the_right_code_out(tmp_path):
    burst, interval, max_interval = 3, 0.2, 0.8
    args = ("--pairing-burst", str(burst), "--pairing-interval", str(interval), str(max_interval))
    with BridgeProcess(tmp_path, *args, code=CODE) as bridge:
        outcome = asyncio.run(_attack(bridge.ws_url, attack_s=4.0))
        print(
            f"guessing with 8 clients for {outcome['elapsed']:.1f} s: {outcome[4003]} codes tried "
            f"({outcome[4003] / outcome['elapsed']:.1f}/s), {outcome[1013]} told to try later; the right code paired "
            f"{outcome['paired_after']:.2f} s into the attack"
        )
        # an upper bound only: a slower machine tries fewer
        assert outcome[4003] <= burst + outcome["elapsed"] / interval + 1, outcome
        assert outcome["paired"] == (1000, "welcome")
        assert outcome[1013] > 0  # more guessers from one address than may wait to pair
        assert asyncio.run(attempt(bridge.ws_url)) == (1000, "welcome")  # and after the attack
        counts = bridge.diagnostics(lambda d: d.counts["ws_paired"] == 2).counts
        assert counts["pairing_failures"] == counts["ws_refused_code"] == outcome[4003]
        assert counts["pairing_waited"] > 0


async def _attack(url: str, attack_s: float) -> dict:
    """8 clients from 127.0.0.2 sending wrong proofs back to back; the right one from 127.0.0.1 once it is on."""
    out = {4003: 0, 1013: 0, "other": 0}
    stop = asyncio.Event()

    async def guesser():
        while not stop.is_set():
            try:
                code, _ = await attempt(url, lambda c: "0" * 64, local="127.0.0.2")
            except (OSError, ConnectionClosed, TimeoutError):
                code = "other"
            out[code if code in out else "other"] += 1
            if code != 4003:
                await asyncio.sleep(0.05)

    t0 = time.monotonic()
    guessers = [asyncio.create_task(guesser()) for _ in range(8)]
    await asyncio.sleep(1.0)  # the burst is spent: the limiter holds every attempt back
    out["paired"] = await attempt(url)
    out["paired_after"] = time.monotonic() - t0
    await asyncio.sleep(max(0.0, attack_s - (time.monotonic() - t0)))
    stop.set()
    await asyncio.gather(*guessers)
    out["elapsed"] = time.monotonic() - t0
    return out


def test_what_strangers_hold_is_bounded_and_counted(tmp_path):
    with BridgeProcess(tmp_path, code=CODE) as bridge:
        # raw TCP connections that never say a word: 32 per address are held, the rest are dropped at once
        socks = []
        for _ in range(40):
            s = socket.create_connection(("127.0.0.1", bridge.http_port), timeout=5, source_address=("127.0.0.3", 0))
            socks.append(s)
        diag = bridge.diagnostics(lambda d: d.counts["connections_refused"] >= 8)
        assert diag.held["connections"] <= 32, diag.held
        # WebSockets that take the challenge and never answer: 4 per address may wait, the others try later
        held = asyncio.run(_silent_websockets(bridge, 6))
        assert held["closed"] == [1013, 1013] and held["pending_hellos"] == 4, held
        for s in socks:
            s.close()
        diag = bridge.diagnostics(lambda d: d.held["connections"] == 0 and d.held["pending_hellos"] == 0)
        assert diag.counts["hello_busy"] == 2 and diag.held["pairing_queue"] == 0


async def _silent_websockets(bridge: BridgeProcess, n: int) -> dict:
    conns = [await connect(bridge.ws_url, open_timeout=30, local_addr=("127.0.0.4", 0)) for _ in range(n)]
    closed = []
    for ws in conns:
        try:
            await asyncio.wait_for(ws.recv(), 10)  # the challenge, unless this one is told to try later
        except ConnectionClosed:
            closed.append(ws.close_code)
    diag = await asyncio.to_thread(bridge.diagnostics, lambda d: d.held["pending_hellos"] >= 4)
    for ws in conns:
        await ws.close()
    return {"closed": closed, "pending_hellos": diag.held["pending_hellos"]}


@pytest.mark.slow
def test_the_bridge_limits_bench_writes_its_figures(tmp_path):
    from bench.bridge_limits import main

    out = tmp_path / "bench.json"
    out.write_text('{"other": 1}')
    assert main(["--out", str(out), "--requests", "50", "--guessers", "6", "--seconds", "4"]) == 0
    figures = json.loads(out.read_text())
    assert figures["other"] == 1  # only its own key
    mem, pairing = figures["bridge_limits"]["memory"], figures["bridge_limits"]["pairing"]
    assert mem["statuses"] == {"404": 50} and mem["rss_after_mb"] > 0
    assert pairing["right_code"]["paired"] and pairing["codes_tried"] >= 1


def test_connections_are_counted_from_the_accept_tls_handshakes_too(tmp_path):
    # a server of its own with a small total, HTTPS and HTTP: sockets that never start their TLS handshake hold a
    # slot as much as any; over the total, new ones are dropped at the accept
    from services.input_bridge.certs import ensure_certificate
    from services.input_bridge.config import WebLimits
    from services.input_bridge.site import Site
    from services.input_bridge.web_server import WebServer

    cert = ensure_certificate(tmp_path, (), None, None)
    limits = WebLimits(max_connections=8, max_connections_per_ip=100)
    web = WebServer(
        Site({}, {}, {}),
        lambda *a: None,
        None,
        dict,
        ("127.0.0.1", 0, cert.ssl_context()),
        ("127.0.0.1", 0),
        limits=limits,
    )
    web.start()
    socks = []
    try:
        https, http = web.addresses["https"], web.addresses["http"]
        for _ in range(6):
            socks.append(socket.create_connection(https, timeout=5))  # silent: the TLS handshake never starts
        assert _until(lambda: web.held()["connections"] == 6)
        for _ in range(6):
            socks.append(socket.create_connection(http, timeout=5))
        assert _until(lambda: web.held()["connections"] == 8 and web.counters()["connections_refused"] == 4)
        dropped = 0
        for s in socks[-4:]:
            try:
                dropped += s.recv(1) == b""
            except ConnectionResetError:
                dropped += 1
        assert dropped == 4
        for s in socks[:6]:
            s.close()
        # the silent ones give their slots back when their handshakes time out (10 s), not before: new ones are dropped
        status = b""
        deadline = time.monotonic() + 30
        while not status and time.monotonic() < deadline:
            with socket.create_connection(http, timeout=5) as s:
                try:
                    s.sendall(b"GET /api/cell.json HTTP/1.1\r\nHost: x\r\n\r\n")
                    status = s.recv(64)
                except ConnectionResetError:
                    time.sleep(1.0)
        assert status.startswith(b"HTTP/1.1 200"), status
    finally:
        for s in socks:
            s.close()
        web.stop()


def _until(predicate, timeout: float = 20.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.02)
    return predicate()


def test_without_pairing_the_page_pairs_with_a_bare_hello(tmp_path):
    with BridgeProcess(tmp_path, code=None) as bridge:
        assert asyncio.run(attempt(bridge.ws_url, '{"type": "hello", "client": "webxr-page"}')) == (1000, "welcome")
        assert asyncio.run(attempt(bridge.ws_url, "[" * 4000))[0] == 1009  # the hello is bounded all the same
        assert bridge.diagnostics(lambda d: d.counts["ws_paired"] == 1).counts["hello_oversized"] == 1


async def _page_sees_a_state(url: str, pub, state: str) -> dict:
    """A paired page: the relay's subscriber appears, a joint state put on the bus reaches the page."""
    async with connect(url, open_timeout=30) as ws:
        await ws.recv()  # the challenge
        await ws.send('{"type": "hello", "client": "webxr-page"}')
        assert json.loads(await asyncio.wait_for(ws.recv(), 30))["type"] == "welcome"
        deadline = time.monotonic() + 20
        while not pub.matching_status.matching and time.monotonic() < deadline:
            await asyncio.sleep(0.02)
        assert pub.matching_status.matching, "no relay subscriber while a page is paired"
        while time.monotonic() < deadline:
            pub.put(state)
            try:
                msg = json.loads(await asyncio.wait_for(ws.recv(), 0.5))
            except TimeoutError:
                continue
            if msg["type"] == "state":
                return msg
        raise AssertionError("the paired page got no joint state")


def test_the_bus_is_relayed_only_while_a_page_is_paired(tmp_path):
    """No page, no subscriber on the relayed keys: a joint state costs the bridge nothing (before: a Python
    callback, with its GIL hand-over, for each of the simulator's 750 a second). A paired page gets them; once it
    closes the subscriber is gone again."""
    state = JointState(header=Header(seq=0, stamp_ns=1), arm="ur5_0", names=["j"], q=[0.5], dq=[0.0])
    with BridgeProcess(tmp_path, code=None) as bridge:
        bridge.diagnostics()  # our session is on the bridge's bus
        session = bridge._session
        assert session is not None
        pub = session.declare_publisher(TOPICS["state"].key(bridge.cell, "ur5_0"))
        time.sleep(1.0)  # time for a subscriber's declaration to reach us, were there one
        assert not pub.matching_status.matching
        msg = asyncio.run(_page_sees_a_state(bridge.ws_url, pub, state.model_dump_json()))
        assert msg["msg"]["q"] == [0.5]
        assert _until(lambda: not pub.matching_status.matching), "the relay subscriber outlived the page"
        pub.undeclare()
