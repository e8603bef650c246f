"""The input bridge service: headset controller packets (UDP, or the WebXR page's WebSocket) -> controller and
payload-target messages.

    python -m services.input_bridge.service --cell ur5_trio [--web-host 0.0.0.0]

Publishes, under teleop/<cell>/: ``input/controller`` for every accepted packet, ``payload/target`` (source
"headset") while the grab hand holds the payload, latest wins: each turn drains the UDP socket, puts every
datagram through the filters and the clutch, and publishes the newest target of the turn only (the ones it
superseded are counted in the diagnostics' ``targets_superseded``), and ``input/diagnostics`` about once a
second and at exit. Holds the liveliness token ``health/input_bridge``. Serves the WebXR page over
HTTPS (port 8443) and, on localhost, plain HTTP (8080), and relays joint states, planner diagnostics and payload
targets to it (subscribed to only while a page is paired). Pairing is on unless ``--no-pairing``: the page must
prove the code printed at start (an HMAC of the bridge's challenge), and UDP packets must carry an HMAC under this
run's session key, which a sender with the code gets by a session hello (docs/udp_protocol.md).
"""

from __future__ import annotations

import argparse
import logging
import math
import os
import socket
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import zenoh

from kinematics.rotations import matrix_to_quat, rpy_to_matrix
from schemas.cell import CellFileError, load_cell_file
from schemas.geometry import Pose
from schemas.messages import BridgeDiagnostics, ControllerState, PayloadTarget
from schemas.options import HANDS
from schemas.ranges import AngleDeg, CoordinateM
from schemas.topics import topic
from services.runtime.argtypes import ranged
from services.runtime.bus import TypedPublisher, add_bus_arguments, bus_config_from_args, declare_health, open_session
from services.runtime.lifecycle import Lifecycle, add_run_arguments, config_from_args, freeze_heap, setup_logging

from .certs import Certificate, CertificateError, ensure_certificate
from .config import DEFAULT_HTTP_PORT, DEFAULT_HTTPS_PORT, BridgeConfig, WebConfig
from .packets import Accepted, BridgeCore
from .pairing import ENV_VAR, Pairing, PairingCodeError
from .protocol import MAX_PACKET_SIZE
from .session import is_session_request
from .site import Site, bare_description, cell_description
from .udp import ControllerSocket

if TYPE_CHECKING:
    from .web_server import WebServer

log = logging.getLogger("input_bridge")

SERVICE_NAME = "input_bridge"
# Larger than any valid packet, so an oversized datagram is seen as oversized rather than cut to a valid size.
RECV_SIZE = max(2048, 2 * MAX_PACKET_SIZE)
# How long one wait for datagrams may last: bounds the reaction time to a stop request.
POLL_S = 0.1
# Datagrams one turn reads at most before it publishes (two of the socket's batches): a garbage flood holds back
# the newest target by a turn of that many rejects at most, while a stalled bridge still catches up on a 1 kHz
# stream's last ~0.1 s in one turn.
MAX_TICK_DATAGRAMS = 128
# The web side's counts that say a client was turned away; the log sums them up once a report period.
REFUSALS = (
    "ws_refused_code",
    "ws_no_proof",
    "hello_malformed",
    "hello_oversized",
    "hello_timeout",
    "hello_busy",
    "pairing_gave_up",
    "connections_refused",
    "http_refused_paths",
)
# Bus topics relayed to the page, by the name the page knows them under.
RELAYED = {
    "state": "state",
    "planner": "planner_diagnostics",
    "target": "payload_target",
    "bridge": "bridge_diagnostics",
}


class InputBridge:
    """The bridge's shell: the UDP port, the publishers and the liveliness token around a BridgeCore.

    ``with InputBridge(config) as bridge: bridge.serve(lifecycle)``. Pass ``session`` to share an open one. With
    ``pairing``, only packets that carry its HMAC (UDP) or arrive over a paired WebSocket are accepted.
    """

    def __init__(self, config: BridgeConfig, session: zenoh.Session | None = None, pairing: Pairing | None = None):
        self.config = config
        self.pairing = pairing
        self.core = BridgeCore(config, pairing)
        self.session = session
        self._own_session = session is None
        self.udp: ControllerSocket | None = None
        self.web: WebServer | None = None  # when config.web is set
        self.certificate: Certificate | None = None
        self._relays: list[zenoh.Subscriber] = []  # declared while a page is paired (_on_web_open)
        self._relay_lock = threading.Lock()
        # UDP loop and WebSocket handler share the core (filters, clutch, counters): one packet at a time
        self._core_lock = threading.Lock()
        self.last_diagnostics: BridgeDiagnostics | None = None
        self._reported: dict[str, int] = {}
        self._reported_clamped = 0
        self._reported_refusals: dict[str, int] = {}
        self.targets_superseded = 0  # accepted samples whose payload target a newer one of the same turn replaced

    def __enter__(self) -> InputBridge:
        cfg = self.config
        self.udp = ControllerSocket(cfg.udp_host, cfg.udp_port, RECV_SIZE, pin_sources=cfg.pin_sources)
        try:
            session = self.session = self.session if self.session is not None else open_session(cfg.bus)
            # block rather than drop on a congested link: the recorder must get every one, and a slowed bridge
            # only coalesces more targets (latest wins)
            block = zenoh.CongestionControl.BLOCK
            self.pub_controller: TypedPublisher[ControllerState] = TypedPublisher(
                session, "controller", cfg.cell, congestion_control=block
            )
            self.pub_target: TypedPublisher[PayloadTarget] = TypedPublisher(
                session, "payload_target", cfg.cell, congestion_control=block
            )
            self.pub_diagnostics: TypedPublisher[BridgeDiagnostics] = TypedPublisher(
                session, "bridge_diagnostics", cfg.cell
            )
            if self.pairing is not None and cfg.state_dir is not None:
                self.pairing.write(cfg.state_dir)
            if cfg.web is not None:
                self._start_web(cfg.web)
            self.token = declare_health(session, cfg.cell, SERVICE_NAME)
        except BaseException:
            self._close()
            raise
        log.info("listening on udp %s:%d, publishing under teleop/%s/", *self.address, cfg.cell)
        return self

    def _start_web(self, web: WebConfig) -> None:
        cfg = self.config
        try:
            description, urdfs, packages = cell_description(cfg, self.pairing is not None)
        except (FileNotFoundError, KeyError, ValueError) as exc:
            log.warning("the page will show no robots: %s", exc)
            description, urdfs, packages = bare_description(cfg, self.pairing is not None), {}, {}
        https = None
        if web.https_port is not None:
            certificate = ensure_certificate(cfg.state_dir or Path("."), web.tls_names, web.tls_cert, web.tls_key)
            self.certificate = certificate
            https = (web.host, web.https_port, certificate.ssl_context())
        http = (web.http_host, web.http_port) if web.http_port is not None else None
        from .web_server import WebServer  # websockets is needed for the page only, not for the UDP bridge

        self.web = server = WebServer(
            Site(description, urdfs, packages),
            self._on_web_packet,
            self.pairing,
            self._welcome,
            https,
            http,
            on_close=self._on_web_close,
            limits=web.limits,
            on_open=self._on_web_open,
        )
        server.start()

    def _on_web_open(self, source: tuple) -> None:
        """A page paired: the bus is relayed to it. Only while one is open: a subscriber with a Python callback
        costs this process a GIL hand-over per joint state (750 a second), which the UDP loop would wait on."""
        with self._relay_lock:
            web, session = self.web, self.session
            if self._relays or web is None or session is None:
                return
            for kind, name in RELAYED.items():
                key = topic(name).wildcard(self.config.cell)
                self._relays.append(session.declare_subscriber(key, self._relay(web, kind)))

    def _undeclare_relays(self) -> None:
        with self._relay_lock:
            for relay in self._relays:
                relay.undeclare()
            self._relays.clear()

    @staticmethod
    def _relay(web: WebServer, kind: str) -> Callable[[zenoh.Sample], None]:
        def forward(sample: zenoh.Sample) -> None:
            if sample.kind == zenoh.SampleKind.PUT and web.has_clients:  # no page open: not even a copy
                web.publish(kind, str(sample.key_expr), sample.payload.to_string())

        return forward

    def _welcome(self) -> dict:
        with self._core_lock:
            return {
                "payload": self.core.payload.model_dump(mode="json"),
                "grabbed": self.core.grabbed,
                "pairing": self.pairing is not None,
            }

    def _on_web_packet(self, data: bytes, source: tuple) -> Accepted | None:
        return self.on_datagram(data, paired=True, source=("ws", *source))

    def _on_web_close(self, source: tuple) -> None:
        with self._core_lock:
            self.core.release(("ws", *source))
        if self.web is not None and not self.web.has_clients:  # the last page went: nobody to relay to
            self._undeclare_relays()

    def __exit__(self, *exc) -> None:
        try:
            if self.session is not None and not self.session.is_closed():
                diag = self.publish_diagnostics()
                self.token.undeclare()
                log.info(
                    "stopped: accepted %d, dropped %d (%s), %d grabs, %d targets clamped",
                    diag.accepted,
                    sum(diag.dropped.values()),
                    ", ".join(f"{r} {n}" for r, n in diag.dropped.items() if n),
                    self.core.clutch.grabs,
                    self.core.clutch.clamp.clamped,
                )
        finally:
            self._close()

    def _close(self) -> None:
        if self.web is not None:
            self.web.stop()
        self._undeclare_relays()
        if self.udp is not None:
            self.udp.close()
        if self._own_session and self.session is not None:
            self.session.close()

    def _socket(self) -> ControllerSocket:
        if self.udp is None:
            raise RuntimeError("the input bridge runs inside its with block")
        return self.udp

    @property
    def address(self) -> tuple[str, int]:
        return self._socket().address

    def serve(self, life: Lifecycle) -> None:
        period = self.config.diagnostics_period_s
        next_diagnostics = time.monotonic() + period
        udp = self._socket()
        while life.running:
            self.tick(udp, min(max(next_diagnostics - time.monotonic(), 0.0), POLL_S))
            now = time.monotonic()
            if now >= next_diagnostics:
                self.publish_diagnostics()
                # no catch-up burst after a stall: the next report is a period from now
                next_diagnostics = max(next_diagnostics + period, now)

    def tick(self, udp: ControllerSocket, timeout: float) -> list[Accepted]:
        """One turn: wait up to ``timeout`` for datagrams, then drain the socket (up to ``MAX_TICK_DATAGRAMS``) and
        put every datagram through the core, so the filters and the clutch see every sample; then publish the
        newest payload target of the turn (latest wins: a target a newer one superseded within the turn is
        counted in ``targets_superseded``, never published) and every accepted sample's controller state (the
        raw record, for the recorder; nobody on the control path reads it). Returns what was accepted."""
        datagrams: list[tuple[bytes, tuple[str, int]]] = []
        wait = timeout
        while len(datagrams) < MAX_TICK_DATAGRAMS:  # outside the lock: the page's packets do not wait on select
            before = len(datagrams)
            datagrams.extend((bytes(data), source) for data, source in udp.receive(wait))
            if len(datagrams) == before:  # drained
                break
            wait = 0.0
        accepted: list[Accepted] = []
        with self._core_lock:
            for data, source in datagrams:
                if is_session_request(data):
                    reply = self.core.session_reply(data)
                    if reply is not None:
                        udp.send(reply, source)
                    continue
                out = self.core.handle(data, False, ("udp", *source))
                if out is not None:
                    udp.pin(source)
                    accepted.append(out)
            self._publish_turn(accepted)
        return accepted

    def on_datagram(self, data: bytes | memoryview, paired: bool = False, source: tuple = ("udp",)) -> Accepted | None:
        """One datagram or WebSocket message on its own: a turn of one (the page's WebSocket handler calls this per
        message as it arrives)."""
        with self._core_lock:
            out = self.core.handle(data, paired, source)
            if out is not None:
                self._publish_turn([out])
            return out

    def _publish_turn(self, accepted: list[Accepted]) -> None:
        targets = [(out.payload, out.packet.sender_time_ns) for out in accepted if out.payload is not None]
        if targets:  # first: the planner waits for it, the recorder for the rest
            self.targets_superseded += len(targets) - 1
            pose, origin_ns = targets[-1]
            self.pub_target.put(
                PayloadTarget(
                    header=self.pub_target.next_header(), pose=pose, source="headset", origin_stamp_ns=origin_ns
                )
            )
        for out in accepted:
            p = out.packet
            self.pub_controller.put(
                ControllerState(
                    header=self.pub_controller.next_header(),
                    pose=out.controller,
                    grip=p.grip,
                    trigger=p.trigger,
                    tracked=p.tracked,
                    hand=p.hand,
                    sender_seq=p.seq,
                    sender_stamp_ns=p.sender_time_ns,
                    buttons=p.buttons,
                )
            )
            if out.event:
                log.info("%s hand: %s at %s", p.hand, out.event, self.core.payload.position.as_list())

    def publish_diagnostics(self) -> BridgeDiagnostics:
        with self._core_lock:
            return self._publish_diagnostics()

    def _publish_diagnostics(self) -> BridgeDiagnostics:
        core = self.core
        diag = BridgeDiagnostics(
            header=self.pub_diagnostics.next_header(),
            accepted=core.accepted,
            dropped=dict(core.dropped),
            grabbed=core.grabbed,
            clamped=core.clutch.clamp.clamped,
            sender_restarts=core.sender_restarts,
            held=self.held(),
            counts=self.counts(),
        )
        self.pub_diagnostics.put(diag)
        new = {r: n - self._reported.get(r, 0) for r, n in core.dropped.items() if n > self._reported.get(r, 0)}
        if new:
            log.warning("dropped since last report: %s", ", ".join(f"{r} {n}" for r, n in sorted(new.items())))
        clamped = core.clutch.clamp.clamped
        if clamped > self._reported_clamped:
            log.warning(
                "%d payload targets clamped to the workspace since last report", clamped - self._reported_clamped
            )
        refused = {k: n - self._reported_refusals.get(k, 0) for k, n in diag.counts.items() if k in REFUSALS}
        if any(refused.values()):
            log.warning("refused since last report: %s", ", ".join(f"{k} {n}" for k, n in sorted(refused.items()) if n))
        self._reported_refusals = {k: n for k, n in diag.counts.items() if k in REFUSALS}
        self._reported = dict(core.dropped)
        self._reported_clamped = clamped
        self.last_diagnostics = diag
        return diag

    def held(self) -> dict[str, int]:
        """What clients make the bridge hold now; each is bounded (streams by the hands, pins by max_pinned, the
        web side by WebLimits and the page cache's size)."""
        held = {"streams": self.core.filter.streams, "pinned_sources": len(self.udp.pinned_sources) if self.udp else 0}
        if self.web is not None:
            held.update(self.web.held())
        return held

    def counts(self) -> dict[str, int]:
        counts = {
            "sessions_answered": self.core.sessions_answered,
            "stream_takeovers": self.core.filter.takeovers,
            "targets_superseded": self.targets_superseded,
        }
        if self.web is not None:
            counts.update(self.web.counters())
        return counts


def announce(bridge: InputBridge, out=sys.stdout) -> None:
    """What the operator needs at start: the pairing code, the page's addresses, the certificate fingerprint."""
    lines = []
    fragment = ""
    if bridge.pairing is not None:
        fragment = f"#pair={bridge.pairing.display}"
        lines.append(f"input bridge pairing code: {bridge.pairing.display}")
    else:
        lines.append("input bridge: pairing OFF (--no-pairing): any client on the network can move the payload")
    if bridge.web is not None:
        https = bridge.web.addresses.get("https")
        http = bridge.web.addresses.get("http")
        if https:
            host = socket.gethostname() if https[0] in ("0.0.0.0", "::") else https[0]
            lines.append(f"  headset page:      https://{host}:{https[1]}/{fragment}")
            cert = bridge.certificate
            if cert is not None:
                lines.append(f"  certificate SHA-256 {cert.fingerprint}" + (" (new)" if cert.created else ""))
        if http:
            lines.append(
                f"  over adb reverse:  http://localhost:{http[1]}/{fragment}  (adb reverse tcp:{http[1]} tcp:{http[1]})"
            )
    if bridge.pairing is not None:
        lines.append(
            f"  UDP senders: a session hello, then signed packets (docs/udp_protocol.md); "
            f"{bridge.config.state_dir / 'pairing_code' if bridge.config.state_dir else 'no code file'}"
        )
    print("\n".join(lines), file=out, flush=True)


def main(
    config: BridgeConfig, *, duration_s: float | None = None, pairing: Pairing | None = None
) -> BridgeDiagnostics | None:
    """Run the bridge until SIGINT/SIGTERM or ``duration_s``; returns the final diagnostics (None if the bus
    was gone before they could be published)."""
    with Lifecycle(duration_s) as life, InputBridge(config, pairing=pairing) as bridge:
        announce(bridge)
        freeze_heap()
        bridge.serve(life)
    return bridge.last_diagnostics


def _config_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> BridgeConfig:
    overrides: dict = {
        "udp_host": args.udp_host,
        "udp_port": args.udp_port,
        "grab_hand": args.grab_hand,
        "stale_window_ms": args.stale_window_ms,
        "max_lead_ms": args.max_lead_ms,
        "takeover_ms": args.takeover_ms,
        "diagnostics_period_s": args.diagnostics_period,
        "bus": bus_config_from_args(args),
        "operator": {"offset_xyz": tuple(args.operator_xyz), "yaw_deg": args.operator_yaw_deg},
        "state_dir": args.state_dir,
    }
    if not args.no_web:
        overrides["web"] = {
            "host": args.web_host,
            "https_port": None if args.https_port < 0 else args.https_port,
            "http_host": args.http_host,
            "http_port": None if args.http_port < 0 else args.http_port,
            "tls_cert": args.tls_cert,
            "tls_key": args.tls_key,
            "tls_names": tuple(args.tls_name),
            "limits": {
                "pairing_burst": args.pairing_burst,
                "pairing_interval_s": args.pairing_interval[0],
                "pairing_max_interval_s": args.pairing_interval[1],
            },
        }
    if args.home is not None:
        rotation = rpy_to_matrix(*(math.radians(v) for v in args.home_rpy_deg))
        overrides["home"] = Pose.from_xyz_quat(args.home, matrix_to_quat(rotation))
    if args.workspace_min is not None or args.workspace_max is not None:
        if args.workspace_min is None or args.workspace_max is None:
            parser.error("--workspace-min and --workspace-max go together")
        overrides["workspace"] = {"min": tuple(args.workspace_min), "max": tuple(args.workspace_max)}
    try:
        return BridgeConfig.for_cell(load_cell_file(args.cell), **overrides)
    except CellFileError as exc:
        if "home" in overrides and "workspace" in overrides:
            return BridgeConfig(cell=args.cell, **overrides)
        parser.error(f"{exc}\n(or give --home and --workspace-min/--workspace-max to run without a cell file)")


def _pairing_from_args(args: argparse.Namespace, parser: argparse.ArgumentParser) -> Pairing | None:
    if args.no_pairing:
        if args.pairing_code:
            parser.error("--no-pairing and --pairing-code contradict each other")
        return None
    code = args.pairing_code or os.environ.get(ENV_VAR)
    try:
        return Pairing.from_code(code) if code else Pairing.generate()
    except PairingCodeError as exc:
        parser.error(str(exc))


def _parse_args(argv=None) -> tuple[BridgeConfig, argparse.Namespace, Pairing | None]:
    parser = argparse.ArgumentParser(
        prog="python -m services.input_bridge.service",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--cell", required=True, help="cell name (cells/<name>.yaml) or path to a cell file")
    parser.add_argument("--udp-host", default="127.0.0.1", help="address to bind (0.0.0.0 for a headset on the LAN)")
    parser.add_argument("--udp-port", type=int, default=9870)
    parser.add_argument(
        "--home", type=ranged(CoordinateM), nargs=3, metavar=("X", "Y", "Z"), help="payload home, overrides the cell's"
    )
    parser.add_argument(
        "--home-rpy-deg", type=ranged(AngleDeg), nargs=3, default=(0.0, 0.0, 0.0), metavar=("R", "P", "Y")
    )
    parser.add_argument("--workspace-min", type=float, nargs=3, metavar=("X", "Y", "Z"))
    parser.add_argument("--workspace-max", type=float, nargs=3, metavar=("X", "Y", "Z"))
    parser.add_argument(
        "--operator-xyz",
        type=float,
        nargs=3,
        default=(0.0, 0.0, 0.0),
        metavar=("X", "Y", "Z"),
        help="XR reference-space origin in the cell frame [m]",
    )
    parser.add_argument(
        "--operator-yaw-deg", type=float, default=0.0, help="XR reference-space yaw about the cell's z axis"
    )
    parser.add_argument("--grab-hand", choices=HANDS, default="right")
    parser.add_argument("--stale-window-ms", type=float, default=200.0)
    parser.add_argument(
        "--max-lead-ms",
        type=float,
        default=500.0,
        help="drop packets sent more than this ahead of the bridge's clock (senders stamp Unix time)",
    )
    parser.add_argument(
        "--takeover-ms",
        type=float,
        default=500.0,
        help="a hand follows one source; another may take it over after this much silence",
    )
    parser.add_argument("--diagnostics-period", type=float, default=1.0, help="seconds between input/diagnostics")
    add_run_arguments(parser)
    parser.add_argument(
        "--state-dir",
        type=Path,
        default=Path("out/input_bridge"),
        help="where the certificate and the pairing code file are kept",
    )
    g = parser.add_argument_group("pairing")
    g.add_argument("--pairing-code", help=f"use this code instead of a fresh one (default: ${ENV_VAR}, else new)")
    g.add_argument("--pairing-burst", type=int, default=5, help="failed pairing attempts allowed back to back")
    g.add_argument(
        "--pairing-interval",
        type=float,
        nargs=2,
        default=(1.0, 8.0),
        metavar=("S", "MAX_S"),
        help="then one attempt per S seconds, doubling with each failure up to MAX_S",
    )
    g.add_argument(
        "--no-pairing",
        action="store_true",
        help="accept unsigned packets and unpaired pages: only on a trusted lab network",
    )
    g = parser.add_argument_group("web page")
    g.add_argument("--no-web", action="store_true", help="UDP only: no page, no WebSocket")
    g.add_argument("--web-host", default="127.0.0.1", help="HTTPS address (0.0.0.0 for a headset on the LAN)")
    g.add_argument("--https-port", type=int, default=DEFAULT_HTTPS_PORT, help="0: a free port, -1: no HTTPS")
    g.add_argument("--http-host", default="127.0.0.1", help="plain HTTP address, for adb reverse (keep loopback)")
    g.add_argument("--http-port", type=int, default=DEFAULT_HTTP_PORT, help="0: a free port, -1: no plain HTTP")
    g.add_argument("--tls-cert", type=Path, help="your own certificate instead of the generated one")
    g.add_argument("--tls-key", type=Path)
    g.add_argument(
        "--tls-name",
        action="append",
        default=[],
        metavar="NAME",
        help="extra host name or IP for the generated certificate, repeatable",
    )
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    # nested settings are passed as dicts, so a bad one's field path says which option
    config = config_from_args(parser, lambda: _config_from_args(args, parser))
    return config, args, _pairing_from_args(args, parser)


if __name__ == "__main__":
    _config, _args, _pairing = _parse_args()
    setup_logging(_args.log_level)
    logging.getLogger("websockets").setLevel(logging.WARNING)
    try:
        main(_config, duration_s=_args.duration, pairing=_pairing)
    except CertificateError as exc:
        raise SystemExit(f"input bridge: {exc}") from None
