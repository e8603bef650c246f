"""The zenoh bus every service shares: session setup from a config, typed pub/sub keyed by the topic registry,
latest-wins inputs and liveliness tokens.

Messages travel as the pydantic model's JSON (``model_dump_json()``, encoding ``application/json``), so any
zenoh tool and the MCAP recorder can read them without this code.

Embedded default: every service is a zenoh *peer* on loopback. The first one up listens on the rendezvous
endpoint (``tcp/127.0.0.1:7447``); the others connect to it and also listen on an ephemeral loopback port, which
gossip scouting hands to the rest so peers link to each other directly. No router and no multicast are needed,
and start order does not matter (peers retry their connect endpoints in the background). A router deployment
uses ``mode="client"`` with ``connect=[<router endpoint>]`` and nothing else changes.

Authenticated bus (what ``make run`` and the compose file run): a zenoh router (services/runtime/router.py) with
zenoh's user/password authentication and access-control rules generated from the topic registry, and every
service a client of it with ``credentials``, its role's directory (services/runtime/credentials.py). A ``tls/``
endpoint adds mTLS with the role's certificate. zenoh's user/password check is one-way (the side that accepts a
connection learns who opened it, not the other way round), so the rules can only be enforced by the one node
everybody connects to, never among peers: credentials go with client mode.
"""

from __future__ import annotations

import argparse
import json
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Generic, Literal, TypeVar, cast, get_args

import zenoh
from pydantic import BaseModel, ConfigDict, ValidationError, model_validator

from schemas.messages import Header
from schemas.topics import HEALTH, Topic
from schemas.topics import topic as lookup_topic
from services.runtime.credentials import CredentialsError, RoleCredentials

log = logging.getLogger(__name__)

M = TypeVar("M", bound=BaseModel)

DEFAULT_RENDEZVOUS = "tcp/127.0.0.1:7447"
EPHEMERAL_LOOPBACK = "tcp/127.0.0.1:0"


BusMode = Literal["peer", "client"]


class BusConfig(BaseModel):
    """How a service joins the bus. The defaults are the embedded loopback peer setup described above."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    mode: BusMode = "peer"
    listen: tuple[str, ...] = (EPHEMERAL_LOOPBACK,)
    connect: tuple[str, ...] = ()
    rendezvous: str | None = DEFAULT_RENDEZVOUS
    multicast_scouting: bool = False
    gossip_scouting: bool = True
    credentials: Path | None = None  # a role's directory (services/runtime/credentials.py); client mode only

    @model_validator(mode="before")
    @classmethod
    def _client_defaults(cls, data: Any) -> Any:
        # A client neither listens nor takes part in the peer rendezvous; fill that in rather than make every
        # router deployment spell it out.
        if isinstance(data, dict) and data.get("mode") == "client":
            data = dict(data)
            data.setdefault("listen", ())
            data.setdefault("rendezvous", None)
        return data

    @model_validator(mode="after")
    def _consistent(self) -> BusConfig:
        if self.mode == "client":
            if not self.connect:
                raise ValueError("mode 'client' needs at least one connect endpoint (the router)")
            if self.listen:
                raise ValueError("mode 'client' does not listen: leave 'listen' empty")
            if self.rendezvous:
                raise ValueError("'rendezvous' is for peers; a client connects to the router in 'connect'")
        elif self.credentials is not None:
            raise ValueError(
                "bus credentials are for clients of the authenticated router (--bus-mode client --bus-connect "
                "ROUTER): a peer would accept anyone on its own listen endpoints"
            )
        if self.credentials is not None:
            try:  # here, so a command line naming missing or unprivate credentials fails before anything starts
                RoleCredentials.load(self.credentials)
            except CredentialsError as exc:
                raise ValueError(str(exc)) from None
        return self

    @classmethod
    def router_client(cls, router: str = DEFAULT_RENDEZVOUS, credentials: Path | str | None = None) -> BusConfig:
        return cls(mode="client", connect=(router,), credentials=None if credentials is None else Path(credentials))

    def watcher(self) -> BusConfig:
        """The same bus for a process that only watches (the launcher, a health check): it connects to the peer
        rendezvous, retried in the background until a service listens there, instead of trying to hold it and
        becoming the peer the services meet at."""
        if self.mode == "peer" and self.rendezvous:
            return self.model_copy(update={"connect": self.connect + (self.rendezvous,), "rendezvous": None})
        return self

    def zenoh_config(self, *, extra_listen: tuple[str, ...] = (), extra_connect: tuple[str, ...] = ()) -> zenoh.Config:
        cfg = zenoh.Config()
        cfg.insert_json5("mode", json.dumps(self.mode))
        cfg.insert_json5("listen/endpoints", json.dumps(list(self.listen + extra_listen)))
        cfg.insert_json5("connect/endpoints", json.dumps(list(self.connect + extra_connect)))
        cfg.insert_json5("scouting/multicast/enabled", json.dumps(self.multicast_scouting))
        cfg.insert_json5("scouting/gossip/enabled", json.dumps(self.gossip_scouting))
        if self.credentials is not None:
            login = RoleCredentials.load(self.credentials)
            cfg.insert_json5("transport/auth/usrpwd/user", json.dumps(login.user))
            cfg.insert_json5("transport/auth/usrpwd/password", json.dumps(login.password))
            if any(e.startswith("tls/") for e in self.connect + extra_connect):
                tls = {
                    "root_ca_certificate": str(login.ca),
                    "enable_mtls": True,
                    "connect_certificate": str(login.cert),
                    "connect_private_key": str(login.key),
                }
                cfg.insert_json5("transport/link/tls", json.dumps(tls))
        return cfg


def open_session(cfg: BusConfig | None = None) -> zenoh.Session:
    """Open a zenoh session (a context manager: ``with open_session(cfg) as session: ...``)."""
    cfg = cfg or BusConfig()
    if cfg.mode == "peer" and cfg.rendezvous:
        try:
            session = zenoh.open(cfg.zenoh_config(extra_listen=(cfg.rendezvous,)))
            log.info("bus: peer listening on rendezvous %s", cfg.rendezvous)
            return session
        except zenoh.ZError as exc:
            # Someone already holds the rendezvous endpoint (bind is atomic, so exactly one peer wins): join it.
            log.debug("bus: rendezvous %s taken (%s); connecting to it", cfg.rendezvous, exc)
        return zenoh.open(cfg.zenoh_config(extra_connect=(cfg.rendezvous,)))
    return zenoh.open(cfg.zenoh_config())


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The bus options every service's command line shares."""
    g = parser.add_argument_group("bus (zenoh)")
    g.add_argument("--bus-mode", choices=get_args(BusMode), default="peer")
    g.add_argument(
        "--bus-listen",
        action="append",
        metavar="ENDPOINT",
        help=f"endpoint to listen on, repeatable (peer default {EPHEMERAL_LOOPBACK})",
    )
    g.add_argument(
        "--bus-connect",
        action="append",
        metavar="ENDPOINT",
        default=[],
        help="endpoint to connect to, repeatable (the router in client mode)",
    )
    g.add_argument(
        "--bus-rendezvous",
        default=DEFAULT_RENDEZVOUS,
        metavar="ENDPOINT",
        help="peer rendezvous: the first peer up listens here, the rest connect; 'none' to disable",
    )
    g.add_argument("--bus-multicast", action="store_true", help="enable multicast scouting (off by default)")
    g.add_argument(
        "--bus-credentials",
        type=Path,
        default=None,
        metavar="DIR",
        help="this role's credentials directory, e.g. out/bus-credentials/planner, to log in to an "
        "authenticated router (client mode; a tls/ router endpoint also uses its certificate)",
    )


def bus_config_from_args(args: argparse.Namespace) -> BusConfig:
    fields: dict[str, Any] = {
        "mode": args.bus_mode,
        "connect": tuple(args.bus_connect),
        "multicast_scouting": args.bus_multicast,
        "credentials": getattr(args, "bus_credentials", None),
    }
    if args.bus_listen is not None:
        fields["listen"] = tuple(args.bus_listen)
    if args.bus_mode == "peer":
        fields["rendezvous"] = None if str(args.bus_rendezvous).lower() == "none" else args.bus_rendezvous
    return BusConfig(**fields)


def _as_topic(t: Topic | str) -> Topic:
    return t if isinstance(t, Topic) else lookup_topic(t)


class TypedPublisher(Generic[M]):
    """Publishes one topic's model as JSON and numbers its headers: seq goes up by one per message."""

    def __init__(self, session: zenoh.Session, topic: Topic | str, cell: str, arm: str | None = None, **zenoh_opts):
        self.topic = _as_topic(topic)
        self.key = self.topic.key(cell, arm)
        self._pub = session.declare_publisher(self.key, encoding=zenoh.Encoding.APPLICATION_JSON, **zenoh_opts)
        self._seq = 0
        self.published = 0

    def next_header(self, stamp_ns: int | None = None) -> Header:
        """The header for the next message: call once per message put, just before building it. ``stamp_ns``:
        a stamp the caller took (a planner step's, shared by its messages); default now."""
        header = Header(seq=self._seq, stamp_ns=time.time_ns() if stamp_ns is None else stamp_ns)
        self._seq += 1
        return header

    @property
    def matching(self) -> bool:
        """Whether someone subscribes to this key (on an authenticated bus: someone this role may reach)."""
        status: Any = self._pub.matching_status  # a MatchingStatus, whatever zenoh's stub says (a bool)
        return bool(status.matching)

    def put(self, msg: M) -> None:
        if not isinstance(msg, self.topic.model):
            raise TypeError(f"{self.key} carries {self.topic.model.__name__}, not {type(msg).__name__}")
        self._pub.put(msg.model_dump_json())
        self.published += 1

    def undeclare(self) -> None:
        self._pub.undeclare()

    def __enter__(self) -> TypedPublisher[M]:
        return self

    def __exit__(self, *exc) -> None:
        self.undeclare()


@dataclass
class DecodeStats:
    """What a typed subscription received; oversized and undecodable payloads are dropped, counted and never
    raised (``decode_errors`` counts both, ``oversized`` the first kind)."""

    received: int = 0
    decoded: int = 0
    decode_errors: int = 0
    oversized: int = 0
    callback_errors: int = 0
    last_error: str | None = None


def decode_payload(t: Topic, key: object, payload: zenoh.ZBytes, stats: DecodeStats) -> BaseModel | None:
    """``payload`` as the topic's model, or None (counted in ``stats``): a payload over the topic's size bound
    is refused before it is even copied out of zenoh, one that does not validate (NaN and inf included) after."""
    stats.received += 1
    size = len(payload)
    if size > t.max_bytes:
        stats.oversized += 1
        _refuse(t, stats, f"{key}: {size} bytes, over the {t.max_bytes} a {t.model.__name__} can take")
        return None
    try:
        msg = t.model.model_validate_json(payload.to_bytes())
    except (ValidationError, ValueError) as exc:
        _refuse(t, stats, f"{key}: {exc.__class__.__name__}: {str(exc).splitlines()[0]}")
        return None
    stats.decoded += 1
    return msg


def _refuse(t: Topic, stats: DecodeStats, reason: str) -> None:
    stats.decode_errors += 1
    stats.last_error = reason
    if stats.decode_errors == 1 or stats.decode_errors % 1000 == 0:
        log.warning("bus: dropped a %s (%d so far): %s", t.model.__name__, stats.decode_errors, reason)


class TypedSubscriber(Generic[M]):
    """Calls ``callback(msg)`` for every sample that decodes into the topic's model, on zenoh's thread.

    ``arm="*"`` subscribes to every arm of a per-arm topic.
    """

    def __init__(
        self,
        session: zenoh.Session,
        topic: Topic | str,
        cell: str,
        callback: Callable[[M], object],
        arm: str | None = None,
    ):
        self.topic = _as_topic(topic)
        self.key = self.topic.wildcard(cell) if arm == "*" else self.topic.key(cell, arm)
        self.stats = DecodeStats()
        self._callback = callback
        self._sub = session.declare_subscriber(self.key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        msg = decode_payload(self.topic, sample.key_expr, sample.payload, self.stats)
        if msg is None:
            return
        try:
            # the caller names M for the topic it subscribes to; the registry knows the model only at run time
            self._callback(cast(M, msg))
        except Exception:  # an exception here would only reach zenoh's thread and vanish: log and count it
            self.stats.callback_errors += 1
            log.exception("bus: callback for %s failed", self.key)

    def undeclare(self) -> None:
        self._sub.undeclare()

    def __enter__(self) -> TypedSubscriber[M]:
        return self

    def __exit__(self, *exc) -> None:
        self.undeclare()


class LatestSubscriber(Generic[M]):
    """Latest-wins input: zenoh's ``RingChannel(1)``, so a slow reader always gets the newest message and nothing
    ever queues behind it. A sample that a newer one replaces is dropped inside zenoh, without taking the GIL or
    being decoded; only the sample taken is decoded.

    ``wake=True`` (a reader that sleeps until something arrives, the planner): one thread waits on the ring with
    the GIL released and hands each sample it gets to :meth:`wait` through a slot of one. (A Python callback would
    not do: zenoh hands callbacks their samples through a FIFO and a thread of its own, which blocks zenoh's
    receive thread when full, and every sample would cost a GIL hand-over.) ``wake=False`` (a reader polling at its
    own rate, the simulator): :meth:`take` reads the ring itself and no thread is started.

    ``on_message`` (with ``wake=True``): the thread decodes each sample it takes and calls ``on_message(msg)``
    itself, so the reader's work starts where the sample arrives, with no hand-over to another thread (the
    planner steps there); meanwhile the ring keeps only the newest sample, which is the next one taken.
    :meth:`take` and :meth:`wait` then have nothing to give. An exception from it is logged and counted.

    One key only: a ring of one under a wildcard would let one arm's message replace another's.
    """

    def __init__(
        self,
        session: zenoh.Session,
        topic: Topic | str,
        cell: str,
        arm: str | None = None,
        *,
        wake: bool = True,
        on_message: Callable[[M], object] | None = None,
    ):
        if arm is not None and ("*" in arm or "$" in arm):
            raise ValueError(f"latest-wins takes one key, not the wildcard arm {arm!r}: subscribe per arm")
        if on_message is not None and not wake:
            raise ValueError("on_message runs on the subscriber's own thread: it needs wake=True")
        self.topic = _as_topic(topic)
        self.key = self.topic.key(cell, arm)
        self.stats = DecodeStats()
        self.latest: M | None = None
        self._on_message = on_message
        self._slot: zenoh.Sample | None = None
        self._arrived = threading.Event()
        self._sub = session.declare_subscriber(self.key, zenoh.handlers.RingChannel(1))
        # the handler, not the subscriber: a thread blocked in Subscriber.recv() holds a borrow that undeclare needs
        self._ring: Any = self._sub.handler
        self._pump: threading.Thread | None = None
        if wake:
            self._pump = threading.Thread(target=self._forward, name=f"latest {self.key}", daemon=True)
            self._pump.start()

    def _forward(self) -> None:
        try:
            while True:
                sample = self._ring.recv()  # the GIL released while it waits
                if sample.kind != zenoh.SampleKind.PUT:
                    continue
                if self._on_message is None:
                    self._slot = sample  # one reference assignment: atomic under the GIL
                    self._arrived.set()
                    continue
                msg = cast(M | None, decode_payload(self.topic, sample.key_expr, sample.payload, self.stats))
                if msg is None:
                    continue
                self.latest = msg
                try:
                    self._on_message(msg)
                except Exception:  # it would end this thread, and with it the input: log, count and go on
                    self.stats.callback_errors += 1
                    log.exception("bus: on_message for %s failed", self.key)
        except zenoh.ZError:  # undeclared: the ring is closed
            return

    def newest(self, msg: M) -> M:
        """On the subscriber's own thread (from ``on_message``): the message the ring took since ``msg`` came,
        decoded and checked, if one did, else ``msg``. For a reader that waits before it acts on ``msg``."""
        while (sample := self._ring.try_recv()) is not None:
            if sample.kind != zenoh.SampleKind.PUT:
                continue
            newer = cast(M | None, decode_payload(self.topic, sample.key_expr, sample.payload, self.stats))
            if newer is not None:
                msg = self.latest = newer
        return msg

    def _next_sample(self) -> zenoh.Sample | None:
        if self._pump is not None:
            sample, self._slot = self._slot, None
            return sample
        while (sample := self._ring.try_recv()) is not None and sample.kind != zenoh.SampleKind.PUT:
            pass
        return sample

    def take(self) -> M | None:
        """The message that arrived since the last call (the newest if several did), else None. Never blocks."""
        sample = self._next_sample()
        if sample is None:
            return None
        msg = cast(M | None, decode_payload(self.topic, sample.key_expr, sample.payload, self.stats))
        if msg is not None:
            self.latest = msg
        return msg

    def wait(self, timeout: float) -> M | None:
        """Like take(), but waits up to ``timeout`` seconds for a message (``wake=True`` only)."""
        if self._pump is None:
            raise RuntimeError(f"{self.key}: wait() needs a LatestSubscriber made with wake=True")
        deadline = time.monotonic() + timeout
        while True:
            self._arrived.clear()  # before take(): a sample stored after it sets the event again
            msg = self.take()
            remaining = deadline - time.monotonic()
            if msg is not None or remaining <= 0:
                return msg
            self._arrived.wait(remaining)

    def undeclare(self) -> None:
        self._sub.undeclare()  # closes the ring, which ends the waiting thread
        if self._pump is not None:
            self._pump.join(timeout=1.0)

    def __enter__(self) -> LatestSubscriber[M]:
        return self

    def __exit__(self, *exc) -> None:
        self.undeclare()


def health_key(cell: str, service: str) -> str:
    return HEALTH.key(cell, service)


def declare_health(session: zenoh.Session, cell: str, service: str) -> zenoh.LivelinessToken:
    """A liveliness token that shows ``service`` is up for as long as the session (or the token) lives."""
    return session.liveliness().declare_token(health_key(cell, service))


def alive_services(session: zenoh.Session, cell: str, timeout: float = 1.0) -> set[str]:
    """Names of the services whose health token is visible from this session right now."""
    prefix = health_key(cell, "")
    names = set()
    for reply in session.liveliness().get(health_key(cell, "*"), timeout=timeout):
        if reply.ok is not None:
            names.add(str(reply.ok.key_expr)[len(prefix) :])
    return names


class FollowingWatch:
    """Whether the planner's ``planner/status`` last said ``following`` (its walk to the start pose over). The
    planner repeats its phase about once a second, so a watch opened late still learns it. A context manager."""

    def __init__(self, session: zenoh.Session, cell: str):
        self._following = threading.Event()
        self._sub: TypedSubscriber = TypedSubscriber(session, "planner_status", cell, self._on_status)

    def _on_status(self, status) -> None:
        (self._following.set if status.phase == "following" else self._following.clear)()

    def wait(self, timeout_s: float) -> bool:
        """True once following, False if ``timeout_s`` passed first."""
        return self._following.wait(max(timeout_s, 0.0))

    def __enter__(self) -> FollowingWatch:
        return self

    def __exit__(self, *exc) -> None:
        self._sub.undeclare()


class HealthWatch:
    """Tracks which services of a cell are up, from liveliness tokens appearing (PUT) and vanishing (DELETE)."""

    def __init__(self, session: zenoh.Session, cell: str):
        self._prefix = health_key(cell, "")
        self._lock = threading.Condition()
        self.alive: set[str] = set()
        self._sub = session.liveliness().declare_subscriber(health_key(cell, "*"), self._on_sample, history=True)

    def _on_sample(self, sample: zenoh.Sample) -> None:
        name = str(sample.key_expr)[len(self._prefix) :]
        with self._lock:
            if sample.kind == zenoh.SampleKind.PUT:
                self.alive.add(name)
            else:
                self.alive.discard(name)
            self._lock.notify_all()

    def wait_for(self, predicate: Callable[[set[str]], bool], timeout: float) -> bool:
        with self._lock:
            return self._lock.wait_for(lambda: predicate(self.alive), timeout)

    def undeclare(self) -> None:
        self._sub.undeclare()

    def __enter__(self) -> HealthWatch:
        return self

    def __exit__(self, *exc) -> None:
        self.undeclare()
