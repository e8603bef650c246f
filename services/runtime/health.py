"""Is a service of the pipeline up? Its liveliness token ``teleop/<cell>/health/<service>`` as seen on the bus.

    python -m services.runtime.health --cell ur5_trio recorder [planner ...] [--timeout 3] [bus options]

Exit 0 once every named service's token is seen within ``--timeout`` seconds, 1 if some are not (named on
stderr), 2 if the bus cannot be joined (a client whose router is not there). This is the health check of the
containers in docker-compose.yml: a service is healthy when the others can see it on the bus, which a process
that merely runs does not show.

On the authenticated bus (``make run``, docker-compose.yml) it logs in as ``health_check``, the role that may see
every health token: ``--bus-mode client --bus-connect tcp/127.0.0.1:7447 --bus-credentials
out/bus-credentials/health_check``; another role's login sees none (exit 1), no login is refused (exit 2).

``--following`` (with ``planner`` among the services): the planner counts as up only once its ``planner/status``
says ``following``, its walk to the start pose (or after a driver's restart) over, as the launcher waits for. The
status comes again about once a second, so a check that joins late still sees it. The compose file's planner uses
it, so the simulated headset starts only once the arms follow.

The check only watches (``BusConfig.watcher``): in peer mode it connects to the rendezvous instead of trying to
listen on it, so a check run while the pipeline starts cannot become the peer the services meet at.
"""

from __future__ import annotations

import argparse
import contextlib
import re
import sys
import time
from collections.abc import Sequence

import zenoh

from schemas.ranges import TimeoutS
from services.runtime.argtypes import ranged
from services.runtime.bus import (
    BusConfig,
    FollowingWatch,
    HealthWatch,
    add_bus_arguments,
    bus_config_from_args,
    open_session,
)

PROG = "python -m services.runtime.health"


def cell_name(cell: str) -> str:
    """The name in the keys: a cell name as it is, a cell file path read for the name it declares."""
    if re.fullmatch(r"[A-Za-z0-9_]+", cell):
        return cell
    from schemas.cell import load_cell_file  # only for a path: a name needs no YAML and pydantic model loaded

    return load_cell_file(cell).name


WALKING = "planner (walking, not following yet)"


def missing(bus: BusConfig, cell: str, services: Sequence[str], timeout_s: float, following: bool = False) -> set[str]:
    """The services among ``services`` whose token was not seen within ``timeout_s``; with ``following``, also
    :data:`WALKING` if the planner's status did not say ``following`` in that time."""
    wanted = set(services)
    deadline = time.monotonic() + timeout_s
    with contextlib.ExitStack() as stack:
        session = stack.enter_context(open_session(bus.watcher()))
        watch = stack.enter_context(HealthWatch(session, cell))
        status = stack.enter_context(FollowingWatch(session, cell)) if following else None
        # the watch's history query reports tokens already declared; a token declared later arrives as a PUT
        watch.wait_for(lambda alive: wanted <= alive, timeout_s)
        absent = wanted - set(watch.alive)
        if status is not None and not status.wait(deadline - time.monotonic()):
            absent.add(WALKING)
        return absent


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--cell", required=True, help="cell name (cells/<name>.yaml) or path to a cell file")
    parser.add_argument("services", nargs="+", metavar="SERVICE", help="e.g. recorder simulator planner input_bridge")
    parser.add_argument(
        "--timeout", type=ranged(TimeoutS), default=3.0, metavar="S", help="how long to wait for the tokens"
    )
    parser.add_argument(
        "--following",
        action="store_true",
        help="the planner is up only once planner/status says following (its start walk over)",
    )
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    if args.timeout <= 0:
        parser.error("--timeout must be > 0")
    if args.following and "planner" not in args.services:
        parser.error("--following is about the planner: name planner among the services")
    try:
        bus = bus_config_from_args(args)
        cell = cell_name(args.cell)
    except ValueError as exc:  # a bad bus configuration, or a cell file that is not one (CellFileError)
        parser.error(str(exc))
    try:
        absent = missing(bus, cell, args.services, args.timeout, args.following)
    except zenoh.ZError as exc:
        print(f"health: cannot join the bus ({exc})", file=sys.stderr)
        return 2
    if absent:
        print(f"health: not up on teleop/{cell}: {', '.join(sorted(absent))}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
