"""The authenticated bus: access-control rules generated from the topic registry, checked against it, and
enforced by a real zenoh router on real sessions (user/password on tcp, mTLS on tls)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import zenoh
from support import free_port, until

from schemas.topics import HEALTH, TOPICS, roles
from services.runtime.access import Grants, access_control
from services.runtime.bus import BusConfig, HealthWatch, declare_health, open_session
from services.runtime.credentials import ensure, role_dir
from services.runtime.router import open_router

REPO = Path(__file__).resolve().parent.parent
CELL = "ur5_trio"
ARM = "ur5_1"


# --- the rules, read the way zenoh reads them, against the registry ------------------------------------------
def _allowed(acl: dict, who: str, message: str, flow: str, key: str) -> bool:
    """Does a session logged in as ``who`` pass ``acl`` with ``message`` on ``key``? Deny unless a rule of a
    policy whose subject names ``who`` allows it, the key included in one of the rule's key expressions."""
    rules = {r["id"]: r for r in acl["rules"]}
    subjects = {s["id"]: s for s in acl["subjects"]}
    for policy in acl["policies"]:
        if not any(who in subjects[s].get("usernames", ()) for s in policy["subjects"]):
            continue
        for r in (rules[i] for i in policy["rules"]):
            if (
                r["permission"] == "allow"
                and message in r["messages"]
                and flow in r["flows"]
                and any(zenoh.KeyExpr(k).includes(zenoh.KeyExpr(key)) for k in r["key_exprs"])
            ):
                return True
    return acl["default_permission"] == "allow"


@pytest.fixture(scope="module")
def acl() -> dict:
    return access_control()


def test_default_deny_and_one_login_per_role(acl):
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    ids = [r["id"] for r in acl["rules"]]
    assert len(ids) == len(set(ids))
    by_user = {s["usernames"][0] for s in acl["subjects"] if "usernames" in s}
    by_cert = {s["cert_common_names"][0] for s in acl["subjects"] if "cert_common_names" in s}
    assert by_user == by_cert == set(roles())
    assert {"input_bridge", "replay", "planner", "simulator", "recorder", "operator", "launcher"} <= set(roles())


@pytest.mark.parametrize("who", [*roles(), "stranger"])
def test_each_role_puts_what_it_writes_and_receives_what_it_reads(acl, who):
    for t in TOPICS.values():
        key = t.key(CELL, ARM)
        assert _allowed(acl, who, "put", "ingress", key) == (who in t.writers), (who, key)
        assert _allowed(acl, who, "declare_subscriber", "ingress", key) == (who in t.readers), (who, key)
        assert _allowed(acl, who, "declare_subscriber", "ingress", t.wildcard(CELL)) == (who in t.readers)
        assert _allowed(acl, who, "put", "egress", key) == (who in t.readers), (who, key)
        for message in ("delete", "query", "declare_queryable", "reply"):
            for flow in ("ingress", "egress"):
                assert not _allowed(acl, who, message, flow, key)
    reads_all = all(who in t.readers for t in TOPICS.values())  # the recorder: one wildcard subscription
    assert _allowed(acl, who, "declare_subscriber", "ingress", f"teleop/{CELL}/**") == reads_all
    writes = any(who in t.writers for t in TOPICS.values())  # and a writer is told of it, or would not send
    assert _allowed(acl, who, "declare_subscriber", "egress", f"teleop/{CELL}/**") == writes
    assert not _allowed(acl, who, "put", "ingress", f"teleop/{CELL}/something/else")


@pytest.mark.parametrize("who", [*roles(), "stranger"])
def test_health_tokens_only_ones_own_and_watchers_see_all(acl, who):
    for holder in HEALTH.holders + ("someone",):
        key = HEALTH.key(CELL, holder)
        assert _allowed(acl, who, "liveliness_token", "ingress", key) == (who == holder and who in HEALTH.holders)
        assert _allowed(acl, who, "liveliness_token", "egress", key) == (who in HEALTH.watchers)
    for message in ("declare_liveliness_subscriber", "liveliness_query"):
        assert _allowed(acl, who, message, "ingress", HEALTH.wildcard(CELL)) == (who in HEALTH.watchers)


def test_extra_grants_add_a_role_and_may_not_redefine_one():
    probe = Grants("probe", writes=("bench/hop",), reads=("bench/hop",))
    acl = access_control([probe])
    assert _allowed(acl, "probe", "put", "ingress", "bench/hop")
    assert not _allowed(acl, "probe", "put", "ingress", TOPICS["command"].key(CELL, ARM))
    with pytest.raises(ValueError, match="planner"):
        access_control([Grants("planner", writes=("**",))])


# --- the router on real sessions ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def credentials(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bus") / "credentials"
    ensure(root, [*roles(), "intruder"])  # "intruder": a valid login the rules know nothing about
    return root


@pytest.fixture(scope="module", params=["tcp", "tls"])
def router(request, credentials):
    endpoint = f"{request.param}/127.0.0.1:{free_port()}"
    with open_router(credentials, [endpoint]):
        yield endpoint


def client(endpoint: str, credentials: Path, role: str | None) -> zenoh.Session:
    creds = None if role is None else role_dir(credentials, role)
    return open_session(BusConfig(mode="client", connect=(endpoint,), credentials=creds))


class Inbox:
    def __init__(self, session: zenoh.Session, *keys: str):
        self.got: list[tuple[str, str]] = []
        self._subs = [session.declare_subscriber(k, self._on) for k in keys]

    def _on(self, sample: zenoh.Sample) -> None:
        self.got.append((str(sample.key_expr), sample.payload.to_string()))

    def has(self, payload: str) -> bool:
        return any(p == payload for _, p in self.got)


def test_a_client_without_credentials_or_with_a_wrong_password_is_refused(router, credentials, tmp_path):
    with pytest.raises(zenoh.ZError):
        client(router, credentials, None)
    forged = tmp_path / "forged"
    forged.mkdir(mode=0o700)
    for name in ("user", "password"):
        (forged / name).write_text("planner\n" if name == "user" else "guessed\n")
        (forged / name).chmod(0o600)
    for name in ("ca.pem", "cert.pem", "key.pem"):  # the certificate is genuine: only the password is wrong
        (forged / name).write_bytes((role_dir(credentials, "planner") / name).read_bytes())
        (forged / name).chmod(0o600)
    with pytest.raises(zenoh.ZError):
        open_session(BusConfig(mode="client", connect=(router,), credentials=forged))


def test_a_peer_without_credentials_gets_no_link_and_its_puts_never_arrive(router, credentials):
    command = TOPICS["command"].key(CELL, ARM)
    with client(router, credentials, "recorder") as rec, client(router, credentials, "planner") as planner:
        inbox = Inbox(rec, TOPICS["command"].wildcard(CELL))
        # a peer opens without its connect endpoint answering (it retries in the background), as the issue's
        # attacker's session did; it never gets a transport to the router
        with open_session(BusConfig(listen=(), connect=(router,), rendezvous=None)) as anon:
            for i in range(20):
                anon.put(command, f"anon {i}")
                planner.put(command, f"planner {i}")
            assert until(lambda: inbox.has("planner 19"))
            assert list(anon.info.routers_zid()) == [] and list(anon.info.peers_zid()) == []
        assert not any(p.startswith("anon") for _, p in inbox.got)


def test_the_simulator_login_cannot_publish_commands_or_payload_targets(router, credentials):
    """Each forbidden put is followed by an allowed one on the same session: once that has arrived, the
    forbidden one, sent before it on the same link, would have too."""
    command, target = TOPICS["command"].key(CELL, ARM), TOPICS["payload_target"].key(CELL)
    state = TOPICS["state"].key(CELL, ARM)
    with client(router, credentials, "recorder") as rec, client(router, credentials, "simulator") as sim:
        inbox = Inbox(rec, TOPICS["command"].wildcard(CELL), target, TOPICS["state"].wildcard(CELL))
        assert until(lambda: (sim.put(state, "warm-up") or True) and inbox.has("warm-up"), poll=0.05)
        sim.put(command, "forged command")
        sim.put(target, "forged target")
        sim.put(state, "marker")
        assert until(lambda: inbox.has("marker"))
        assert not inbox.has("forged command") and not inbox.has("forged target")
        with client(router, credentials, "planner") as planner:  # and the planner's command does arrive
            assert until(
                lambda: (planner.put(command, "real command") or True) and inbox.has("real command"), poll=0.05
            )


def test_a_login_the_rules_do_not_name_can_do_nothing(router, credentials):
    control = TOPICS["planner_control"].key(CELL)
    with client(router, credentials, "planner") as planner, client(router, credentials, "intruder") as intruder:
        inbox = Inbox(planner, control)
        spy = Inbox(intruder, TOPICS["command"].wildcard(CELL))
        for i in range(5):
            intruder.put(control, f"intruder {i}")
            planner.put(TOPICS["command"].key(CELL, ARM), "a command")
        with client(router, credentials, "operator") as operator:
            assert until(lambda: (operator.put(control, "operator") or True) and inbox.has("operator"), poll=0.05)
        assert not any(p.startswith("intruder") for _, p in inbox.got)
        assert spy.got == []  # it subscribed, but is sent nothing


def test_a_role_is_sent_only_what_it_reads(router, credentials):
    command, state = TOPICS["command"].key(CELL, ARM), TOPICS["state"].key(CELL, ARM)
    with client(router, credentials, "operator") as operator, client(router, credentials, "recorder") as rec:
        snoop = Inbox(operator, command, state)
        inbox = Inbox(rec, command)
        with client(router, credentials, "planner") as planner, client(router, credentials, "simulator") as sim:
            assert until(lambda: (planner.put(command, "c") or True) and inbox.has("c"), poll=0.05)
            sim.put(state, "s")
            planner.put(command, "last")
            assert until(lambda: inbox.has("last"))
        assert snoop.got == []


def test_health_tokens_a_watcher_sees_and_nobody_can_fake(router, credentials):
    with client(router, credentials, "launcher") as launcher, HealthWatch(launcher, CELL) as watch:
        with client(router, credentials, "simulator") as sim:
            fake = declare_health(sim, CELL, "planner")  # not its own: dropped
            real = declare_health(sim, CELL, "simulator")
            assert watch.wait_for(lambda alive: "simulator" in alive, 20)
            assert "planner" not in watch.alive
            fake.undeclare()
            real.undeclare()
        with client(router, credentials, "operator") as operator, HealthWatch(operator, CELL) as blind:
            with client(router, credentials, "planner") as planner, declare_health(planner, CELL, "planner"):
                assert watch.wait_for(lambda alive: "planner" in alive, 20)
            assert blind.alive == set()


def test_tls_wants_a_certificate_of_the_local_ca(credentials, tmp_path):
    endpoint = f"tls/127.0.0.1:{free_port()}"
    other = tmp_path / "other"
    ensure(other, ["planner"])  # a planner login of another CA's making: right user name, foreign certificate
    with open_router(credentials, [endpoint]):
        with client(endpoint, credentials, "planner"):
            pass
        with pytest.raises(zenoh.ZError):
            open_session(BusConfig(mode="client", connect=(endpoint,), credentials=other / "planner"))
        no_cert = zenoh.Config()  # the right login over TLS, but no client certificate (no mTLS)
        no_cert.insert_json5("mode", '"client"')
        no_cert.insert_json5("connect/endpoints", json.dumps([endpoint]))
        no_cert.insert_json5("transport/link/tls/root_ca_certificate", json.dumps(str(credentials / "router/ca.pem")))
        login = role_dir(credentials, "planner")
        no_cert.insert_json5("transport/auth/usrpwd/user", '"planner"')
        no_cert.insert_json5("transport/auth/usrpwd/password", json.dumps((login / "password").read_text().strip()))
        with pytest.raises(zenoh.ZError):
            zenoh.open(no_cert)


def test_the_router_process(credentials):
    """As the launcher and the compose file run it: a process, its health token, a clean stop on SIGINT."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = subprocess.Popen(
        [sys.executable, "-m", "services.runtime.router", "--credentials", str(credentials), "--listen", endpoint]
        + ["--cell", CELL],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        assert "router: listening" in proc.stdout.readline()
        with client(endpoint, credentials, "health_check") as s, HealthWatch(s, CELL) as watch:
            assert watch.wait_for(lambda alive: "router" in alive, 20)
    finally:
        proc.send_signal(2)
        out, _ = proc.communicate(timeout=120)  # a hang detector: closing waits for the sessions to go
    assert proc.returncode == 0, out
    assert "router: stopped (SIGINT)" in out


def test_the_router_refuses_credentials_others_can_read(credentials, tmp_path):
    root = tmp_path / "c"
    ensure(root, ["planner"])
    (root / "router" / "usrpwd.txt").chmod(0o644)
    r = subprocess.run(
        [sys.executable, "-m", "services.runtime.router", "--credentials", str(root)],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2
    assert "usrpwd.txt is accessible to others" in r.stderr and "chmod 600" in r.stderr


def test_the_recorder_wildcard_gets_a_topic_only_it_reads_and_only_registered_topics(credentials):
    """The recorder subscribes to teleop/<cell>/**: the bridge's controller states, which nobody else reads,
    reach it; a key outside the registry, put by a role allowed to (the probe's extra grant), does not."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    stray, state = f"teleop/{CELL}/stray", TOPICS["state"].key(CELL, ARM)
    probe = Grants("intruder", writes=(stray, TOPICS["state"].wildcard("*")))
    with (
        open_router(credentials, [endpoint], extra=[probe]),
        client(endpoint, credentials, "recorder") as rec,
        client(endpoint, credentials, "intruder") as w,
    ):
        inbox = Inbox(rec, f"teleop/{CELL}/**")
        with client(endpoint, credentials, "input_bridge") as bridge:
            controller = TOPICS["controller"].key(CELL)
            assert until(lambda: (bridge.put(controller, "grip") or True) and inbox.has("grip"), poll=0.05)
        assert until(lambda: (w.put(state, "warm-up") or True) and inbox.has("warm-up"), poll=0.05)
        w.put(stray, "stray")
        w.put(state, "marker")
        assert until(lambda: inbox.has("marker"))
        assert not inbox.has("stray")
