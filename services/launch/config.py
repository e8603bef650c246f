"""What one launch is: the cell, the planner's formulation, the headset, the bus and the timeouts."""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

from schemas.options import Regularization, Scenario, WarmStart
from schemas.ranges import MINUTE_S, WEEK_S, AngleDeg, CoordinateM, DurationS, RateHz, Threshold, TimeoutS
from services.runtime.bus import BusConfig

Echo = Literal["warnings", "all", "none"]
# How the processes are let onto the bus (services/launch/bus.py): logins to the launcher's router, the same over
# mTLS, or an open peer bus (for measurements only).
BusAuth = Literal["usrpwd", "mtls", "none"]
DEFAULT_CREDENTIALS = Path("out/bus-credentials")


class LaunchError(RuntimeError):
    """The pipeline could not be brought up; the message names the service and what it last printed."""


class LaunchConfig(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    cell: str = Field(description="a cell name (cells/<name>.yaml) or a cell file path")
    scenario: Scenario = "D"
    regularization: Regularization | None = None
    theta_m: Threshold | None = Field(None, description="the manipulability step's threshold; None: the cell's")
    warm_start: WarmStart | None = Field(None, description="previous or extrapolate; None: the cell's")
    limit_commands: bool = Field(True, description="the planner acceleration- and jerk-limits its commands")
    duration_s: float | None = Field(None, ge=0, le=WEEK_S, description="counted from when the pipeline is up")
    logs: Path = Path("logs")
    wait_for_headset: bool = False
    udp_host: str = "127.0.0.1"
    udp_port: int = Field(9870, ge=1, le=65535)
    trajectory: str = "teleop"
    headset_rate_hz: RateHz = 144.0
    gui: bool = False
    operator_xyz: tuple[CoordinateM, CoordinateM, CoordinateM] = (0.0, 0.0, 0.0)
    operator_yaw_deg: AngleDeg = 0.0
    bus: BusConfig = BusConfig()
    bus_auth: BusAuth = "usrpwd"
    credentials: Path = Field(DEFAULT_CREDENTIALS, description="the bus credentials (services/runtime/credentials.py)")
    startup_timeout_s: TimeoutS = 60.0
    stop_timeout_s: TimeoutS = 10.0
    tail_s: float = Field(1.5, ge=0, le=MINUTE_S)
    echo: Echo = "warnings"
    bridge_args: tuple[str, ...] = Field((), description="passed to the input bridge as they are")
    restarts: int = Field(3, ge=0, le=100, description="restarts of a service that dies, within restart_window_s")
    restart_window_s: DurationS = 60.0
    restart_delay_s: float = Field(0.1, ge=0, le=60, description="before the first restart; doubled for each next")
    standby: bool = Field(
        True, description="keep a started, warmed-up process per restartable service for its restart (runtime/standby)"
    )
