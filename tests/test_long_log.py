"""The generated session log (bench/long_log.py) and the report streaming it: the streamed reading measures
exactly what the in-memory one does."""

import json
import tracemalloc

import numpy as np
import pytest

from analysis.quantiles import REL_ERR
from analysis.report import analyze_path
from analysis.run_streamed import analyze_streamed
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


@pytest.mark.slow
def test_a_stream_settled_in_many_small_windows_measures_the_same(long_log):
    """Windows of a few hundred messages and a horizon of a few steps: every frame still finds all its
    messages (the generated log is in step order), and the derivatives carry across the windows' seams."""
    path, _ = long_log
    whole, _, _ = analyze_streamed(path)
    small, _, _ = analyze_streamed(path, flush_messages=777, horizon=3)
    assert json.dumps(small.to_json(), sort_keys=True) == json.dumps(whole.to_json(), sort_keys=True)
    assert "approximate" not in whole.to_json() and not whole.series.decimated


@pytest.mark.slow
def test_past_the_sample_cap_percentiles_are_within_their_bound_and_the_report_says_so(long_log):
    path, _ = long_log
    exact = analyze_path(path)
    run, _, _ = analyze_streamed(path, sample_cap=2_000, series_cap=500, flush_messages=5_000)
    got, want = run.to_json(), exact.to_json()
    assert got["frames"] == want["frames"]
    for key in ("pos_err_mm", "vel", "acc", "jerk", "payload_drift_mm", "payload_deformation_mm"):
        for stat in ("mean", "std"):
            assert got[key][stat] == pytest.approx(want[key][stat], rel=1e-9), (key, stat)
        assert got[key]["max"] == want[key]["max"], key
        for stat in ("p50", "p99"):
            assert abs(got[key][stat] - want[key][stat]) <= REL_ERR * want[key][stat] * (1 + 1e-9), (key, stat)
    for arm in want["per_arm"]:
        assert got["per_arm"][arm]["manipulability"]["min"] == want["per_arm"][arm]["manipulability"]["min"]
        assert got["per_arm"][arm]["manip_steps_kept"] == want["per_arm"][arm]["manip_steps_kept"]
    assert got["checks"]["max_abs_m_vs_logged"] == want["checks"]["max_abs_m_vs_logged"]
    assert got["approximate"]["percentile_rel_err"] == REL_ERR and "pos_err_mm" in got["approximate"]["statistics"]
    assert any("log-bucketed histogram" in n for n in got["notes"])
    # the plots' envelope: a fixed number of points that keeps each arm's extremes
    assert run.series.decimated and len(run.series.steps) < want["frames"]
    full = exact.series
    assert run.series.m.max(axis=0).tolist() == full.m.max(axis=0).tolist()
    assert run.series.pos_err_mm.max(axis=0).tolist() == full.pos_err_mm.max(axis=0).tolist()
    with pytest.raises(ValueError, match="decimated"):
        run.series.full()


@pytest.mark.slow
def test_the_streamed_reports_memory_does_not_grow_with_the_log(long_log, tmp_path):
    """Python's allocations (numpy's included) at their peak, on the log and on one twice as long, with caps
    small enough that both are past them: the same within 10 %."""
    path, _ = long_log
    longer = tmp_path / "longer.mcap"
    write_long_log(longer, 1.0, log=lambda s: None)
    peaks = []
    for p in (path, longer):
        tracemalloc.start()
        run, _, _ = analyze_streamed(p, sample_cap=2_000, series_cap=500, flush_messages=5_000)
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
        assert run.approximate is not None
    assert peaks[1] <= 1.1 * peaks[0], peaks


def _rewritten(src, dst, seed: int = 3) -> int:
    """``src``'s planner messages rewritten to ``dst`` as a recorder on a busy machine might have received them:
    each run of 5 steps' messages in a shuffled order, 1 % of the commands twice (the second, with a changed q,
    is the one that counts), 0.5 % of the handle targets lost, and one diagnostics message 3000 steps late. Log
    times increase in file order, so the in-memory reading (log-time order) sees the file's order too. Returns
    the late message's step."""
    from services.runtime.mcap_log import LogWriter

    data = read_log(src, topics=("command", "handle_target", "planner_diagnostics"))
    rng = np.random.default_rng(seed)
    msgs = list(data.messages())
    out, group, late, late_step = [], [], None, None
    for m in msgs:
        if group and m.msg.step // 5 != group[0].msg.step // 5:
            out.extend(group[i] for i in rng.permutation(len(group)))
            group = []
        if m.topic_name == "handle_target" and rng.random() < 0.005:
            continue
        if m.topic_name == "planner_diagnostics" and m.msg.step == 1000:
            late, late_step = m, m.msg.step
            continue
        group.append(m)
        if m.topic_name == "command" and rng.random() < 0.01:
            group.append(m._replace(msg=m.msg.model_copy(update={"q": [v + 0.01 for v in m.msg.q]})))
    out.extend(group)
    out.insert(out.index(next(m for m in out if m.msg.step == late_step + 3000)), late)
    with LogWriter(dst, data.cell_meta, data.run_meta, data.urdf_texts) as log:
        for i, m in enumerate(out):
            log.write(m.key, m.msg, 1_000_000 * (i + 1))
    return late_step


@pytest.mark.slow
def test_a_stream_out_of_step_order_duplicated_and_gappy_measures_what_the_in_memory_one_does(long_log, tmp_path):
    path, _ = long_log
    messy = tmp_path / "messy.mcap"
    _rewritten(path, messy)
    in_memory = analyze(read_log(messy, topics=("command", "handle_target", "planner_diagnostics")), messy)
    want = in_memory.to_json()
    assert 0 < want["frames"] < 0.5 * 60 * 144  # the lost targets' steps are left out
    assert any("left out" in n for n in want["notes"])
    # a horizon past the late message: every message finds its step, as in memory
    streamed, _, _ = analyze_streamed(messy, flush_messages=500, horizon=4000)
    assert json.dumps(streamed.to_json(), sort_keys=True) == json.dumps(want, sort_keys=True)
    # a horizon of 8 steps: the shuffled runs of 5 are still within it, the late message is not
    short, _, _ = analyze_streamed(messy, flush_messages=500, horizon=8)
    got = short.to_json()
    assert short.frames == in_memory.frames - 1
    assert any("1 message(s) came more than 8 steps after" in n for n in got["notes"])


@pytest.mark.slow
def test_steps_that_stand_still_keep_the_window_small_and_the_last_message_counts(long_log, tmp_path):
    """A log whose step number advances once in 1000 planner steps (every message of those 1000 claims one step):
    the window holds the last message of each topic, step and arm, not the 1000 steps' messages, and the
    frames are those the in-memory reading makes (the last message of each)."""
    from analysis.frame_stream import FrameStream
    from services.runtime.mcap_log import LogWriter

    path, _ = long_log
    data = read_log(path, topics=("command", "handle_target", "planner_diagnostics"))
    still = tmp_path / "still.mcap"
    with LogWriter(still, data.cell_meta, data.run_meta, data.urdf_texts) as log:
        for m in data.messages():
            log.write(m.key, m.msg.model_copy(update={"step": m.msg.step // 1000}), m.log_time_ns)
    want = analyze(read_log(still, topics=("command", "handle_target", "planner_diagnostics")), still).to_json()
    got, _, _ = analyze_streamed(still, flush_messages=500, horizon=2)
    assert json.dumps(got.to_json(), sort_keys=True) == json.dumps(want, sort_keys=True)
    assert want["frames"] == 5
    arms = want["arms"]
    held = []
    stream = FrameStream(arms, lambda block: None, flush_messages=500, horizon=2)
    for i, m in enumerate(read_log(still, topics=("command", "handle_target", "planner_diagnostics")).messages()):
        stream(m)
        if i % 500 == 499:
            held.append(len(stream._cmd.old["step"]) + len(stream._tgt.old["step"]) + len(stream._diag.old["step"]))
    assert max(held) <= 3 * (2 * len(arms) + 1)  # the horizon's steps, one message per topic and arm each
