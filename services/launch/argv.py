"""The command line of each process of the pipeline, and the run metadata the recorder writes into the log.

docker-compose.yml runs the same commands (tests/test_deployment.py builds them from here).
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

from services.runtime.bus import BusConfig

from .bus import role_bus
from .config import LaunchConfig

SERVICES = ("recorder", "simulator", "planner", "input_bridge")  # start order; stopped in reverse
HEADSET = "headset"
MODULES = {
    "recorder": "services.recorder.service",
    "simulator": "services.simulator.service",
    "planner": "services.planner.service",
    "input_bridge": "services.input_bridge.service",
    HEADSET: "services.input_bridge.headset_sim",
}
# The processes the pairing code is given to: the bridge checks packets with it, the simulated headset signs them.
PAIRED = ("input_bridge", HEADSET)


def pairing_env() -> dict[str, str]:
    """One pairing code for the input bridge and the simulated headset (the environment variable both read), so
    the simulated headset signs its packets as a paired headset does; none if the caller has chosen a code."""
    from services.input_bridge.pairing import ENV_VAR, new_code

    return {} if os.environ.get(ENV_VAR) else {ENV_VAR: new_code()}


def isolated_bridge_args(state_dir: Path) -> list[str]:
    """Bridge options for a run beside others on one machine (tests, the bench): the WebXR page on free ports,
    the certificate and the pairing code file in ``state_dir``."""
    return ["--https-port", "0", "--http-port", "0", "--state-dir", str(state_dir)]


def bus_argv(bus: BusConfig) -> list[str]:
    """The shared bus options (services/runtime/bus.py) that give a service this bus configuration."""
    argv = ["--bus-mode", bus.mode]
    for endpoint in bus.listen:
        argv += ["--bus-listen", endpoint]
    for endpoint in bus.connect:
        argv += ["--bus-connect", endpoint]
    if bus.mode == "peer":
        argv += ["--bus-rendezvous", bus.rendezvous or "none"]
    if bus.multicast_scouting:
        argv.append("--bus-multicast")
    if bus.credentials is not None:
        argv += ["--bus-credentials", str(bus.credentials)]
    return argv


def _arg_path(value: str) -> str:
    """A bundled name stays a name; a path becomes absolute, as the children need not share the caller's idea
    of where it is."""
    p = Path(value)
    return str(p.resolve()) if (p.suffix or "/" in value or os.sep in value or p.exists()) else value


def service_argv(
    name: str, cfg: LaunchConfig, *, mcap_path: Path | None = None, run_meta: dict[str, str] | None = None
) -> list[str]:
    """The command line of one service of the pipeline."""
    py = [sys.executable, "-m", MODULES[name]]
    cell = _arg_path(cfg.cell)
    operator = [
        "--operator-xyz",
        *(repr(float(v)) for v in cfg.operator_xyz),
        "--operator-yaw-deg",
        repr(float(cfg.operator_yaw_deg)),
    ]
    if name == HEADSET:
        to_host = "127.0.0.1" if cfg.udp_host in ("0.0.0.0", "") else cfg.udp_host
        return py + [
            "--to",
            f"{to_host}:{cfg.udp_port}",
            "--trajectory",
            _arg_path(cfg.trajectory),
            "--rate",
            repr(float(cfg.headset_rate_hz)),
            "--cell",
            cell,
            *operator,
        ]
    argv = py + ["--cell", cell]
    if name == "recorder":
        if mcap_path is None:
            raise ValueError("the recorder needs mcap_path")
        argv += ["--out", str(mcap_path)]
        for k, v in (run_meta or {}).items():
            argv += ["--meta", f"{k}={v}"]
    elif name == "simulator":
        if cfg.gui:
            argv.append("--gui")
    elif name == "planner":
        argv += ["--scenario", cfg.scenario, "--state-timeout", repr(float(cfg.startup_timeout_s))]
        if cfg.regularization:
            argv += ["--regularization", cfg.regularization]
        if cfg.theta_m is not None:
            argv += ["--theta-m", repr(float(cfg.theta_m))]
        if cfg.warm_start:
            argv += ["--warm-start", cfg.warm_start]
        if not cfg.limit_commands:
            argv.append("--no-limit-commands")
    elif name == "input_bridge":
        argv += ["--udp-host", cfg.udp_host, "--udp-port", str(cfg.udp_port), *operator, *cfg.bridge_args]
    return argv + bus_argv(role_bus(cfg, name))


def run_metadata(cfg: LaunchConfig) -> dict[str, str]:
    meta = {
        "launcher": "services.launch",
        "scenario": cfg.scenario,
        "input": "udp" if cfg.wait_for_headset else "headset_sim",
    }
    if cfg.regularization:
        meta["regularization"] = cfg.regularization
    if cfg.theta_m is not None:
        meta["theta_m"] = f"{cfg.theta_m:g}"
    if cfg.warm_start:
        meta["warm_start"] = cfg.warm_start
    meta["limiter"] = "on" if cfg.limit_commands else "off"
    if not cfg.wait_for_headset:
        meta["trajectory"] = cfg.trajectory
        meta["headset_rate_hz"] = f"{cfg.headset_rate_hz:g}"
    return meta
