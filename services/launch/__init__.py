"""The launcher: the whole pipeline as local processes (``python -m services.launch``, what ``make run`` runs).

- ``config.py``: what a launch is (:class:`LaunchConfig`);
- ``bus.py``: the bus of a launch: the authenticated router it runs and each process's login;
- ``argv.py``: each process's command line and the run metadata (docker-compose.yml runs the same);
- ``preflight.py``: a taken rendezvous or UDP port refused before anything starts;
- ``child.py``: one process, its output in a file; a standby process that becomes one (services/runtime/standby.py);
- ``supervisor.py``: the processes of a run watched (health tokens, exits, output), a dead service restarted;
- ``restarts.py``: when it is restarted (a limit per window, a doubling delay);
- ``memory.py``: what the launcher remembers of the bus, so a restarted service resumes where the pipeline was;
- ``pipeline.py``: :class:`Pipeline`, the one start-up sequence (the launcher, the benches and the tests);
- ``progress.py``: the console's progress line;
- ``cli.py``: the command line and the run.
"""

from .argv import HEADSET, MODULES, SERVICES, bus_argv, isolated_bridge_args, pairing_env, run_metadata, service_argv
from .bus import ROUTER, role_bus, router_argv
from .child import child_env
from .config import LaunchConfig, LaunchError
from .pipeline import Pipeline

__all__ = [
    "HEADSET",
    "MODULES",
    "ROUTER",
    "SERVICES",
    "LaunchConfig",
    "LaunchError",
    "Pipeline",
    "bus_argv",
    "child_env",
    "isolated_bridge_args",
    "pairing_env",
    "role_bus",
    "router_argv",
    "run_metadata",
    "service_argv",
]
