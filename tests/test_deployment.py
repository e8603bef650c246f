"""docker-compose.yml, checked without a Docker engine, and the health check its containers run, for real.

The compose file is read through `docker-compose config` (or `docker compose config`), which validates it and
resolves its variables as `docker compose up` would. Each container's command must be what the launcher starts
for that service, built here by its own service_argv (services/launch/argv.py), so the two cannot drift apart. Without a
compose command these tests skip (make test installs Debian's docker-compose where it can), except under CI
(TELEOP_REQUIRE_BROWSER=1), where they fail.

The bus is the authenticated router of services/runtime/router.py (the launcher's), its command what the launcher
would run with the compose file's credentials directory and TLS endpoint; every container mounts only its own
role's credentials and the health check's.

The health CLI runs against real zenoh sessions on loopback: a peer that holds liveliness tokens, and the CLI as
a client of it (as in the containers) or as a peer; and against a real authenticated router, with the health
check's login as in the containers.
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import yaml
from support import free_port

from schemas.messages import PlannerStatus
from services.input_bridge import service as bridge_service
from services.input_bridge.config import DEFAULT_HTTP_PORT, DEFAULT_HTTPS_PORT, DEFAULT_UDP_PORT
from services.launch import HEADSET, MODULES, ROUTER, SERVICES, LaunchConfig, router_argv, run_metadata, service_argv
from services.runtime.bus import BusConfig, TypedPublisher, declare_health, open_session
from services.runtime.credentials import ensure, role_dir
from services.runtime.router import open_router

REPO = Path(__file__).resolve().parent.parent
COMPOSE_FILE = REPO / "docker-compose.yml"
ROUTER_ENDPOINT = "tls/router:7447"
ROUTER_LISTEN = "tls/0.0.0.0:7447"
CREDENTIALS = Path("/credentials")  # in every container: /credentials/<role>, its own role's only
HEALTH_ROLE = "health_check"
SIM_HEADSET = "headset_sim"  # the compose service of the launcher's HEADSET
# What the compose file passes to the bridge beyond the launcher's options (the launcher's --bridge-arg).
BRIDGE_EXTRA = ("--web-host", "0.0.0.0", "--http-host", "0.0.0.0", "--state-dir", "/state")
VARIABLES = (
    "CELL",
    "SCENARIO",
    "ZENOH_ROUTER",
    "ZENOH_PUBLISH_ADDR",
    "TELEOP_CREDENTIALS",
    "BRIDGE_HOST",
    "TELEOP_PAIRING_CODE",
    "TELEOP_LOGS",
    "COMPOSE_PROFILES",
    "COMPOSE_FILE",
)


def _compose_command() -> list[str] | None:
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    if shutil.which("docker") and subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    return None


COMPOSE = _compose_command()
_REASON = None if COMPOSE else "neither docker-compose nor docker compose is installed (make deploy-setup)"
if _REASON and os.environ.get("TELEOP_REQUIRE_BROWSER") == "1":
    raise RuntimeError(f"deployment tests required (TELEOP_REQUIRE_BROWSER=1) but {_REASON}")
needs_compose = pytest.mark.skipif(_REASON is not None, reason=f"docker-compose.yml: {_REASON}")


def compose_config(tmp_path: Path, **env: str) -> dict:
    """The resolved compose file, every profile included, with only ``env`` set of its variables (an empty env
    file, so a lab's .env beside the compose file does not change what is tested)."""
    clean = {k: v for k, v in os.environ.items() if k not in VARIABLES}
    env_file = tmp_path / "empty.env"
    env_file.write_text("")
    out = subprocess.run(
        [*COMPOSE, "-f", str(COMPOSE_FILE), "--env-file", str(env_file), "--profile", "sim-headset", "config"],
        cwd=REPO,
        env={**clean, **env},
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, f"compose config failed:\n{out.stderr}"
    return yaml.safe_load(out.stdout)


def ports(service: dict) -> set[tuple[str, int, int, str]]:
    """(host address, published, container port, protocol), from the short or the long syntax."""
    found = set()
    for p in service.get("ports", []):
        if isinstance(p, dict):
            found.add((p.get("host_ip", ""), int(p["published"]), int(p["target"]), p.get("protocol", "tcp")))
            continue
        spec, _, proto = str(p).partition("/")
        *host, published, target = spec.split(":")
        found.add((host[0] if host else "", int(published), int(target), proto or "tcp"))
    return found


def volumes(service: dict) -> dict[str, tuple[str, bool]]:
    """Container path -> (source, read only)."""
    found = {}
    for v in service.get("volumes", []):
        if isinstance(v, dict):
            found[v["target"]] = (v["source"], bool(v.get("read_only", False)))
            continue
        source, target, *mode = str(v).split(":")
        found[target] = (source, mode == ["ro"])
    return found


def option(argv: list[str], name: str) -> str:
    return argv[argv.index(name) + 1]


# --- the compose file -------------------------------------------------------------------------------------
@needs_compose
@pytest.mark.parametrize(
    "env",
    [{}, {"CELL": "yumi_pair", "SCENARIO": "B", "ZENOH_ROUTER": "tls/10.0.0.2:7447", "BRIDGE_HOST": "10.0.0.3"}],
    ids=["defaults", "split"],
)
def test_every_container_runs_what_the_launcher_runs(tmp_path, env):
    services = compose_config(tmp_path, **env)["services"]
    assert set(services) == {ROUTER, *SERVICES, SIM_HEADSET}
    cell, router = env.get("CELL", "ur5_trio"), env.get("ZENOH_ROUTER", ROUTER_ENDPOINT)
    cfg = LaunchConfig(
        cell=cell,
        scenario=env.get("SCENARIO", "D"),
        wait_for_headset=True,
        udp_host="0.0.0.0",
        bus=BusConfig.router_client(router),
        credentials=CREDENTIALS,
        bridge_args=BRIDGE_EXTRA + ("--tls-name", env.get("BRIDGE_HOST", "localhost")),
    )
    meta = {**run_metadata(cfg), "launcher": "docker-compose"}
    expected = {name: service_argv(name, cfg, mcap_path=Path("/logs"), run_meta=meta) for name in SERVICES}
    # the simulated headset sends to the bridge's container, with the code the bridge wrote to the shared volume
    expected[SIM_HEADSET] = service_argv(HEADSET, cfg.model_copy(update={"udp_host": "input_bridge"})) + [
        "--pairing-code-file",
        "/state/pairing_code",
    ]
    expected[ROUTER] = router_argv(cfg, cell, listen=ROUTER_LISTEN)
    for name, argv in expected.items():
        command = services[name]["command"]
        module = "services.runtime.router" if name == ROUTER else MODULES[HEADSET if name == SIM_HEADSET else name]
        assert command[:3] == ["python", "-m", module], name
        assert command[1:] == argv[1:], name  # all but the interpreter's path
    for name in SERVICES:  # healthy when its token is visible on the same bus the service is on
        assert option(services[name]["command"], "--bus-credentials") == str(CREDENTIALS / name)
        assert services[name]["healthcheck"]["test"] == [
            "CMD",
            "python",
            "-m",
            "services.runtime.health",
            "--cell",
            cell,
            name,
            *(["--following"] if name == "planner" else []),  # healthy once its start walk is over
            "--bus-mode",
            "client",
            "--bus-connect",
            router,
            "--bus-credentials",
            str(CREDENTIALS / HEALTH_ROLE),
        ], name
    # the router's own check, inside its container, over the loopback name its certificate holds
    assert services[ROUTER]["healthcheck"]["test"][:7] == ["CMD", "python", "-m", "services.runtime.health"] + [
        "--cell",
        cell,
        ROUTER,
    ]
    assert option(services[ROUTER]["healthcheck"]["test"], "--bus-connect") == "tls/127.0.0.1:7447"


@needs_compose
def test_each_container_sees_only_its_own_credentials(tmp_path):
    creds = tmp_path / "lab-credentials"
    services = compose_config(tmp_path, TELEOP_CREDENTIALS=str(creds))["services"]
    for name in (ROUTER, *SERVICES):
        mounted = {t: v for t, v in volumes(services[name]).items() if t.startswith(str(CREDENTIALS))}
        assert mounted == {
            str(CREDENTIALS / name): (str(creds / name), True),
            str(CREDENTIALS / HEALTH_ROLE): (str(creds / HEALTH_ROLE), True),
        }, name
    assert not any(t.startswith(str(CREDENTIALS)) for t in volumes(services[SIM_HEADSET]))  # not on the bus
    default = compose_config(tmp_path)["services"]["planner"]
    assert volumes(default)[str(CREDENTIALS / "planner")][0] == str(REPO / "out" / "bus-credentials" / "planner")


@needs_compose
def test_the_bridge_command_parses_into_a_lan_bridge(tmp_path):
    command = compose_config(tmp_path)["services"]["input_bridge"]["command"]
    ensure(tmp_path / "credentials", ["input_bridge"])  # what the container mounts, here on the host
    here = [a.replace(str(CREDENTIALS), str(tmp_path / "credentials")) for a in command[3:]]
    config, _args, pairing = bridge_service._parse_args(here)
    assert (config.udp_host, config.web.host, config.web.http_host) == ("0.0.0.0",) * 3
    assert config.state_dir == Path("/state") and pairing is not None
    assert config.bus.mode == "client" and config.bus.connect == (ROUTER_ENDPOINT,)
    assert config.bus.credentials == tmp_path / "credentials" / "input_bridge"


@needs_compose
def test_start_order_and_health_follow_the_launcher(tmp_path):
    services = compose_config(tmp_path)["services"]

    def healthy_deps(name: str) -> set[str]:
        deps = services[name].get("depends_on", {})
        assert all(d["condition"] == "service_healthy" for d in deps.values()), name
        return set(deps)

    first, *rest = SERVICES
    assert healthy_deps(first) == {ROUTER}
    for name in rest:  # the launcher starts them together once the recorder is up
        assert healthy_deps(name) == {first}, name
    assert healthy_deps(SIM_HEADSET) == set(rest)
    for name in (ROUTER, *SERVICES):
        assert services[name]["healthcheck"]["test"], name
    assert services[SIM_HEADSET]["profiles"] == ["sim-headset"]
    assert services["input_bridge"]["environment"] == {"TELEOP_PAIRING_CODE": ""}  # empty: a fresh code


def _seconds(duration: str) -> float:
    value, unit = re.fullmatch(r"([0-9.]+)(ms|s)", duration).groups()
    return float(value) / (1000 if unit == "ms" else 1)


@needs_compose
def test_a_service_that_dies_is_restarted_as_the_launcher_restarts_it(tmp_path):
    services = compose_config(tmp_path)["services"]
    launcher = LaunchConfig(cell="ur5_trio")  # the launcher's defaults
    for name in SERVICES:
        assert services[name]["restart"] == f"on-failure:{launcher.restarts}", name
        policy = services[name]["deploy"]["restart_policy"]
        assert policy["condition"] == "on-failure" and policy["max_attempts"] == launcher.restarts, name
        assert _seconds(policy["delay"]) == launcher.restart_delay_s, name
        assert _seconds(policy["window"]) == launcher.restart_window_s, name
    # the simulated headset plays its trajectory once, as the launcher's does
    assert services[SIM_HEADSET]["restart"] == "no"
    assert services[SIM_HEADSET]["deploy"]["restart_policy"]["condition"] == "none"


@needs_compose
def test_ports_and_volumes(tmp_path):
    cfg = compose_config(tmp_path)
    services = cfg["services"]
    bridge = services["input_bridge"]
    assert int(option(bridge["command"], "--udp-port")) == DEFAULT_UDP_PORT
    assert ports(bridge) == {
        ("", DEFAULT_UDP_PORT, DEFAULT_UDP_PORT, "udp"),
        ("", DEFAULT_HTTPS_PORT, DEFAULT_HTTPS_PORT, "tcp"),
        ("127.0.0.1", DEFAULT_HTTP_PORT, DEFAULT_HTTP_PORT, "tcp"),
    }  # adb reverse: loopback
    assert ports(services[ROUTER]) == {("127.0.0.1", 7447, 7447, "tcp")}
    assert volumes(bridge)["/state"] == ("bridge-state", False)
    assert volumes(services[SIM_HEADSET]) == {"/state": ("bridge-state", True)}
    assert "bridge-state" in cfg["volumes"]
    recorder = services["recorder"]
    assert option(recorder["command"], "--out") == "/logs"
    assert volumes(recorder)["/logs"][0] == str(REPO / "logs")
    for name in (ROUTER, *SERVICES):
        assert services[name]["image"] == "multiarm-teleop" and Path(services[name]["build"]["context"]) == REPO

    logs = tmp_path / "lab-logs"
    split = compose_config(tmp_path, ZENOH_PUBLISH_ADDR="0.0.0.0", TELEOP_LOGS=str(logs))["services"]
    assert ports(split[ROUTER]) in ({("0.0.0.0", 7447, 7447, "tcp")}, {("", 7447, 7447, "tcp")})
    assert volumes(split["recorder"])["/logs"][0] == str(logs)


@needs_compose
def test_the_router_listens_only_with_tls(tmp_path):
    router = compose_config(tmp_path)["services"][ROUTER]
    listen = [router["command"][i + 1] for i, a in enumerate(router["command"]) if a == "--listen"]
    assert listen == [ROUTER_LISTEN]  # mTLS and logins on the one port that may reach the LAN


def test_image_installs_as_make_setup_does():
    dockerfile = (REPO / "Dockerfile").read_text()
    base = re.search(r"^FROM python:(\d+\.\d+)-", dockerfile, re.M)
    assert base and base.group(1) == f"{sys.version_info.major}.{sys.version_info.minor}"  # the lock's Python
    assert "pip install --require-hashes -r requirements.lock" in dockerfile
    assert "pip install --no-deps --no-build-isolation -e ." in dockerfile
    assert re.search(r"apt-get install .*\bopenssl\b", dockerfile)  # the bridge's certificate
    ignored = set((REPO / ".dockerignore").read_text().split())
    assert {".git", ".venv", "out", "logs", "**/node_modules"} <= ignored


# --- the health check -------------------------------------------------------------------------------------
def health(*args: str, timeout: str = "5") -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "services.runtime.health", "--timeout", timeout, *args],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.fixture
def bus_peer():
    """A peer listening on a free loopback port, the stand-in for the router; yields (session, endpoint)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with open_session(BusConfig(listen=(endpoint,), rendezvous=None)) as session:
        yield session, endpoint


@pytest.mark.parametrize("how", ["client", "peer", "cell file"])
def test_health_sees_a_live_token(bus_peer, how):
    session, endpoint = bus_peer
    token = declare_health(session, "ur5_trio", "planner")
    bus = {
        "client": ["--bus-mode", "client", "--bus-connect", endpoint],
        "peer": ["--bus-rendezvous", endpoint],
        "cell file": ["--bus-mode", "client", "--bus-connect", endpoint],
    }[how]
    cell = str(REPO / "cells" / "ur5_trio.yaml") if how == "cell file" else "ur5_trio"
    out = health("--cell", cell, "planner", *bus)
    assert out.returncode == 0, out.stderr
    token.undeclare()


def test_health_fails_for_a_missing_or_gone_token(bus_peer):
    session, endpoint = bus_peer
    bus = ["--bus-mode", "client", "--bus-connect", endpoint]
    declare_health(session, "testcell", "simulator").undeclare()
    keep = declare_health(session, "testcell", "planner")
    t0 = time.monotonic()
    out = health("--cell", "testcell", "planner", "simulator", "recorder", *bus, timeout="0.5")
    assert out.returncode == 1 and time.monotonic() - t0 < 20
    assert "not up on teleop/testcell: recorder, simulator" in out.stderr
    assert health("--cell", "othercell", "planner", *bus, timeout="0.5").returncode == 1  # another cell's token
    keep.undeclare()


def test_health_waits_for_a_token_declared_later(bus_peer):
    session, endpoint = bus_peer
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.runtime.health",
            "--timeout",
            "20",
            "--cell",
            "testcell",
            "recorder",
            "--bus-mode",
            "client",
            "--bus-connect",
            endpoint,
        ],
        cwd=REPO,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        time.sleep(1.5)  # the CLI is up and watching by now (it starts in ~0.3 s)
        assert proc.poll() is None, proc.stderr.read()
        token = declare_health(session, "testcell", "recorder")
        assert proc.wait(timeout=20) == 0, proc.stderr.read()
        token.undeclare()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


class StatusSender:
    """The planner's status, again every 0.2 s as the planner repeats it (there: once a second)."""

    def __init__(self, session, cell: str, phase: str):
        self.pub = TypedPublisher(session, "planner_status", cell)
        self.phase = phase
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while not self.done.wait(0.2):
            header = self.pub.next_header()
            self.pub.put(PlannerStatus(header=header, phase=self.phase, cause="start", step=0, walk_rad=0.5))

    def stop(self) -> None:
        self.done.set()
        self.thread.join(5)


def test_health_following_waits_for_the_planner_to_follow(bus_peer):
    session, endpoint = bus_peer
    bus = ["--bus-mode", "client", "--bus-connect", endpoint]
    token = declare_health(session, "testcell", "planner")
    sender = StatusSender(session, "testcell", "walking")
    try:
        assert health("--cell", "testcell", "planner", *bus).returncode == 0  # the token alone
        walking = health("--cell", "testcell", "planner", "--following", *bus, timeout="1")
        assert walking.returncode == 1 and "planner (walking, not following yet)" in walking.stderr
        sender.phase = "following"
        assert health("--cell", "testcell", "planner", "--following", *bus).returncode == 0
        refused = health("--cell", "testcell", "recorder", "--following", *bus)
        assert refused.returncode == 2 and "name planner among the services" in refused.stderr
    finally:
        sender.stop()
        token.undeclare()


def test_health_without_a_router_is_an_error():
    out = health(
        "--cell", "testcell", "recorder", "--bus-mode", "client", "--bus-connect", f"tcp/127.0.0.1:{free_port()}"
    )
    assert out.returncode == 2 and "cannot join the bus" in out.stderr


def test_health_on_the_authenticated_bus_needs_the_health_check_login(tmp_path):
    """As the containers run it: the router on tls with mTLS, the check logged in as health_check."""
    root = tmp_path / "credentials"
    ensure(root)
    endpoint = f"tls/127.0.0.1:{free_port()}"
    planner = BusConfig(mode="client", connect=(endpoint,), credentials=role_dir(root, "planner"))
    with open_router(root, [endpoint]), open_session(planner) as session:
        token = declare_health(session, "ur5_trio", "planner")
        bus = ["--bus-mode", "client", "--bus-connect", endpoint, "--bus-credentials"]
        ok = health("--cell", "ur5_trio", "planner", *bus, str(role_dir(root, HEALTH_ROLE)))
        assert ok.returncode == 0, ok.stderr
        blind = health("--cell", "ur5_trio", "planner", *bus, str(role_dir(root, "simulator")), timeout="1")
        assert blind.returncode == 1  # the simulator's login is not a watcher's: it is sent no tokens
        anonymous = health("--cell", "ur5_trio", "planner", "--bus-mode", "client", "--bus-connect", endpoint)
        assert anonymous.returncode == 2 and "cannot join the bus" in anonymous.stderr
        sender = StatusSender(session, "ur5_trio", "following")  # the health_check login may read the status
        try:
            follows = health("--cell", "ur5_trio", "planner", "--following", *bus, str(role_dir(root, HEALTH_ROLE)))
            assert follows.returncode == 0, follows.stderr
        finally:
            sender.stop()
        token.undeclare()
