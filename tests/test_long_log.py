"""The generated session log (bench/long_log.py) and the report streaming it: the streamed reading measures
exactly what the in-memory one does."""

import json

import numpy as np
import pytest

from analysis.report import analyze_path
from analysis.runs import analyze
from bench.long_log import write_long_log
from schemas.topics import topic
from services.runtime.mcap_log import read_log


@pytest.fixture(scope="module")
def long_log(tmp_path_factory):
    path = tmp_path_factory.mktemp("long") / "long.mcap"
    return path, write_long_log(path, 0.5, log=lambda s: None)


@pytest.mark.slow
def test_the_generated_log_holds_every_step_and_joint_states_at_250_hz(long_log):
    path, made = long_log
    log = read_log(path)
    assert not log.truncated and log.decode_errors == 0
    steps = made["steps"]
    assert steps == 0.5 * 60 * 144
    arms = [m.arm for m in log.messages("command")][:3]
    assert log.counts[topic("planner_diagnostics").key("ur5_trio")] == steps
    for a in arms:
        assert log.counts[topic("command").key("ur5_trio", a)] == steps
        assert abs(log.counts[topic("state").key("ur5_trio", a)] - 0.5 * 60 * 250) <= 1
    stamps = np.array(log.log_times("planner_diagnostics"))
    assert np.all(np.diff(stamps) > 0) and np.median(np.diff(stamps)) == pytest.approx(1e9 / 144, abs=1)
    q = np.array([m.msg.q for m in log.messages("command", arms[0])])
    # played back and forth: no jump at a turn (the largest step is a planner step's, not a lap's)
    assert np.abs(np.diff(q, axis=0)).max() < 0.05


@pytest.mark.slow
def test_streamed_report_measures_what_the_in_memory_one_does(long_log):
    path, _ = long_log
    streamed = analyze_path(path).to_json()
    in_memory = analyze(read_log(path, topics=("command", "handle_target", "planner_diagnostics")), path).to_json()
    assert json.dumps(streamed, sort_keys=True) == json.dumps(in_memory, sort_keys=True)
    assert streamed["frames"] == 0.5 * 60 * 144
