"""A service process started ahead of need: its imports done (and its ``warm_up`` run), waiting for its command line.

    python -m services.runtime.standby MODULE [ARG ...]

The launcher keeps one per restartable service, so a service that dies is back in the time its session takes to
open instead of an interpreter's start, numpy, pydantic, Pinocchio, numba's kernels from their cache and the rest
(0.5-2 s on a quiet 2-core machine, several times that under load). Until it is handed a command line it does
nothing a service does: no bus, no port, no file written; its output goes nowhere but one line, ``ready``, on
stdout once its warm-up is done (the launcher starts the next standby only then, so they do not all take the
cores at once).

It imports ``MODULE`` and, if the module has one, calls ``warm_up(ARGS)`` (the service's first command line, for
the cell it will run): what the first moments of its run need loaded, on throwaway objects. A warm-up that fails
is ignored (the run itself reports what is wrong). Then it reads one line of JSON from stdin, ``{"argv": [ARG
...], "log": PATH}``, sends its stdout and stderr to the end of PATH and runs ``MODULE`` as ``python -m MODULE
ARG ...`` would. End of input instead of a line: it exits 0 without running anything.
"""

from __future__ import annotations

import contextlib
import importlib
import json
import os
import runpy
import sys

MAX_LINE = 1 << 20  # a command line; anything longer is not one
READY = "ready"


def _redirect(log_path: str) -> None:
    fd = os.open(log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    null = os.open(os.devnull, os.O_RDONLY)
    os.dup2(null, 0)  # a service runs with nothing on stdin, as the launcher starts it otherwise
    os.close(null)


def read_order(stream) -> tuple[list[str], str] | None:
    """The command line and log path of one order line; None at end of input. ValueError for anything else."""
    line = stream.readline(MAX_LINE + 1)
    if not line:
        return None
    if len(line) > MAX_LINE:
        raise ValueError("order line too long")
    order = json.loads(line)
    if not isinstance(order, dict):
        raise ValueError("an order is a JSON object")
    argv, log = order.get("argv"), order.get("log")
    if not isinstance(argv, list) or not all(isinstance(a, str) for a in argv) or not isinstance(log, str):
        raise ValueError("an order is {'argv': [str, ...], 'log': str}")
    return argv, log


def main(argv: list[str]) -> int:
    if not argv:
        print("usage: python -m services.runtime.standby MODULE [ARG ...]", file=sys.stderr)
        return 2
    module, warm_args = argv[0], argv[1:]
    mod = importlib.import_module(module)
    warm_up = getattr(mod, "warm_up", None)
    if callable(warm_up):
        # best effort: the run itself says what is wrong with its options
        with contextlib.suppress(Exception, SystemExit):
            warm_up(warm_args)
    print(READY, flush=True)
    try:
        order = read_order(sys.stdin)
    except ValueError as exc:
        print(f"standby: error: {exc}", file=sys.stderr)
        return 2
    if order is None:
        return 0
    run_args, log_path = order
    _redirect(log_path)
    sys.argv = [module, *run_args]  # run_module puts the module's file in argv[0], as python -m does
    # run as __main__ from its source, as python -m runs it: the copy imported for the warm-up is not it (and
    # run_module warns about a module found imported ahead)
    del mod, warm_up
    sys.modules.pop(module, None)
    runpy.run_module(module, run_name="__main__", alter_sys=True)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
