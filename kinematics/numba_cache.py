"""Where numba keeps its compiled kernels: a directory named for a hash of every kernel source.

numba checks a cached function against its own file only. A kernel that calls a kernel of another file has that
callee compiled into it, so after an edit of the callee's file alone numba would go on serving the old callee from
the caller's cache. Every kernel file imports this module before its first decorator runs; it points numba at a
directory keyed by the sources of all kernel packages, so an edit of any of them compiles afresh into a new one.
``NUMBA_CACHE_DIR``, where set, stays the root; the keyed directory goes inside it.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numba

_ROOT = Path(__file__).resolve().parents[1]
# The packages with numba kernels, and what they import: services.planner.core calls kinematics' kernels.
KERNEL_PACKAGES = (_ROOT / "kinematics", _ROOT / "services" / "planner" / "core")
KEEP = 4  # keyed directories kept beside the current one (other branches' checkouts)


def source_key(packages: Iterable[Path]) -> str:
    """A hash of the path (relative to its package) and bytes of every .py file that imports numba, in a fixed
    order: a compiled callee can only be a numba function, so the files without one cannot change a kernel, and
    editing them (the planner, the service) keeps the compiled kernels."""
    digest = hashlib.sha256()
    for package in packages:
        for path in sorted(package.glob("*.py")):
            source = path.read_bytes()
            if b"import numba" not in source:
                continue
            digest.update(f"{package.name}/{path.name}\0".encode())
            digest.update(source)
            digest.update(b"\0")
    return digest.hexdigest()[:16]


def _prune(root: Path, current: Path) -> None:
    """Drop all but the KEEP most recently made keyed directories besides ``current``: old sources' kernels."""
    others = [p for p in root.glob("kernels-*") if p.is_dir() and p != current]
    others.sort(key=lambda p: p.stat().st_mtime, reverse=True)
    for stale in others[KEEP:]:
        shutil.rmtree(stale, ignore_errors=True)


def configure(packages: Iterable[Path] = KERNEL_PACKAGES, root: Path | None = None) -> Path:
    """Point numba's cache at ``root``/kernels-<source key> and return that directory. The root is
    ``NUMBA_CACHE_DIR`` if set, else .numba-cache in the checkout, else (read-only install) a per-user temp dir."""
    own_root = root is None and not os.environ.get("NUMBA_CACHE_DIR")
    if root is None:
        env = os.environ.get("NUMBA_CACHE_DIR")
        root = Path(env) if env else _ROOT / ".numba-cache"
    keyed = root / f"kernels-{source_key(packages)}"
    try:
        keyed.mkdir(parents=True, exist_ok=True)
    except OSError:
        keyed = Path(tempfile.gettempdir()) / f"teleop-numba-{os.getuid()}" / keyed.name
        keyed.mkdir(parents=True, exist_ok=True)
    if own_root:
        _prune(keyed.parent, keyed)
    numba.config.CACHE_DIR = str(keyed)  # set from the environment at import
    return keyed


CACHE_DIR = configure()
