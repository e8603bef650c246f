"""numba's cache keyed by all kernel sources (kinematics/numba_cache.py): an edit of a callee's file alone must not
leave the caller's cached kernel running the old callee. Real numba, in fresh processes as a service would start."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numba

from kinematics import numba_cache

CALLEE = "import numba\n\n\n@numba.njit(cache=True)\ndef f():\n    return {value}\n"
CALLER = "import numba\n\nimport b\n\n\n@numba.njit(cache=True)\ndef g():\n    return b.f() + 0\n"
KEYED = (
    "import sys\nfrom pathlib import Path\nfrom kinematics.numba_cache import configure\n"
    "configure([Path(sys.argv[1])], Path(sys.argv[2]))\nsys.path.insert(0, sys.argv[1])\nimport a\nprint(a.g())\n"
)
PLAIN = "import sys\nsys.path.insert(0, sys.argv[1])\nimport a\nprint(a.g())\n"


def _run(script: str, pkg: Path, cache: Path) -> int:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache)}
    done = subprocess.run(
        [sys.executable, "-c", script, str(pkg), str(cache)], env=env, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    return int(done.stdout.split()[-1])


def _package(tmp_path: Path, name: str) -> Path:
    pkg = tmp_path / name
    pkg.mkdir()
    (pkg / "a.py").write_text(CALLER)
    (pkg / "b.py").write_text(CALLEE.format(value=1))
    return pkg


def test_an_edited_callee_is_compiled_afresh(tmp_path):
    keyed, plain = _package(tmp_path, "keyed"), _package(tmp_path, "plain")
    assert _run(KEYED, keyed, tmp_path / "cache_keyed") == 1
    assert _run(PLAIN, plain, tmp_path / "cache_plain") == 1
    for pkg in (keyed, plain):
        (pkg / "b.py").write_text(CALLEE.format(value=2))
    assert _run(KEYED, keyed, tmp_path / "cache_keyed") == 2
    # numba alone serves the caller's cached kernel with the old callee inside: the fault the keying removes.
    assert _run(PLAIN, plain, tmp_path / "cache_plain") == 1


def test_the_key_follows_every_source_and_nothing_else(tmp_path):
    one, two = tmp_path / "one", tmp_path / "two"
    for pkg in (one, two):
        pkg.mkdir()
        (pkg / "k.py").write_text("import numba\nx = 1\n")
    (one / "notes.txt").write_text("not a source")
    (one / "plain.py").write_text("y = 1\n")  # no kernel in it, none it could call
    key = numba_cache.source_key([one, two])
    (one / "notes.txt").write_text("still not a source")
    (one / "plain.py").write_text("y = 2\n")
    assert numba_cache.source_key([one, two]) == key
    (two / "k.py").write_text("import numba\nx = 2\n")
    assert numba_cache.source_key([one, two]) != key


def test_the_project_cache_is_keyed_and_old_keys_are_pruned(tmp_path, monkeypatch):
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    assert Path(numba_cache.CACHE_DIR).name == f"kernels-{numba_cache.source_key(numba_cache.KERNEL_PACKAGES)}"
    root = tmp_path / ".numba-cache"
    for i in range(numba_cache.KEEP + 3):
        (root / f"kernels-old{i}").mkdir(parents=True)
        os.utime(root / f"kernels-old{i}", (1000 + i, 1000 + i))
    monkeypatch.setattr(numba_cache, "_ROOT", tmp_path)
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "k.py").write_text("x = 1\n")
    monkeypatch.setattr(numba.config, "CACHE_DIR", numba.config.CACHE_DIR)  # type: ignore[attr-defined]
    current = numba_cache.configure([pkg], None)
    kept = sorted(p.name for p in root.glob("kernels-*"))
    newest = [f"kernels-old{i}" for i in range(3, numba_cache.KEEP + 3)]
    assert current.parent == root
    assert kept == sorted([current.name, *newest])
