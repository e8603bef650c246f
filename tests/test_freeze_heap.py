"""freeze_heap (services/runtime/lifecycle.py): what a service built before serving is out of the collector's way,
and what it makes afterwards is still collected. In a process of its own: freezing the test runner's heap would
outlive the test."""

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

PROBE = """
import gc, json, weakref
import services.planner.service  # a service's imports: tens of thousands of objects
from services.runtime.lifecycle import freeze_heap
before = len(gc.get_objects())
freeze_heap()
frozen, full = gc.get_freeze_count(), len(gc.get_objects(2))

class Node:
    pass

a, b = Node(), Node()
a.other, b.other = b, a  # a cycle: only the collector frees it
gone = weakref.ref(a)
del a, b
gc.collect()
print(json.dumps({"before": before, "frozen": frozen, "full": full, "cycle_collected": gone() is None}))
"""


def test_a_frozen_heap_leaves_the_oldest_generation_empty_and_new_cycles_are_still_collected():
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=REPO, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["before"] > 20_000 and r["frozen"] >= 0.8 * r["before"]
    assert r["full"] < 0.01 * r["frozen"]  # what a full collection still scans
    assert r["cycle_collected"]
