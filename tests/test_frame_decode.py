"""The report's streamed reading (a chunk's messages a channel at a time, analysis/frame_decode.py) against the
in-memory reference (every message validated into its model, analysis/runs.py): on real planner logs the same
report, byte for byte; on logs with damaged messages in the fields the report reads the same report and the
same count of messages that did not decode."""

import json

import pytest

from analysis.report import analyze_path
from analysis.runs import PLANNER_TOPICS, analyze
from kinematics.trajectory import TRAJECTORY_DIR
from services.planner.replay import replay
from services.runtime.mcap_log import LogWriter, read_log

FRAMES = 288  # 2 s at 144 Hz of the circle's start, sampled fast enough to move


def _reference(path) -> dict:
    return analyze(read_log(path, topics=PLANNER_TOPICS), path).to_json()


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    root = tmp_path_factory.mktemp("decode")
    lines = (TRAJECTORY_DIR / "circle.csv").read_text().splitlines()
    rows = [lines[0]] + [f"{k / 144:.12f}," + row.split(",", 1)[1] for k, row in enumerate(lines[1::4][:FRAMES])]
    csv = root / "circle.csv"
    csv.write_text("\n".join(rows) + "\n")
    out = []
    for cell, scenario in [("ur5_trio", "B"), ("ur5_trio", "D"), ("yumi_pair", "C")]:
        path = root / f"{cell}_{scenario}.mcap"
        replay(csv, cell, scenario, path, progress=False, limit_commands=scenario == "D")
        out.append(path)
    return out


@pytest.mark.slow
def test_the_streamed_report_of_real_planner_logs_is_the_reference_byte_for_byte(replayed):
    for path in replayed:
        got, want = analyze_path(path).to_json(), _reference(path)
        assert got["frames"] == FRAMES
        assert json.dumps(got, sort_keys=True) == json.dumps(want, sort_keys=True), path.name


def _damage(key: str, topic: str, data: bytes, k: int) -> bytes:
    """Every 37th message of a topic with one of the faults a model refuses in a field the report reads."""
    if k % 37:
        return data
    msg = json.loads(data)
    fault = (k // 37) % 4
    if topic == "command":
        if fault == 0:
            msg["q"][1] = "0.5"  # a string where a float goes
        elif fault == 1:
            msg["step"] = -1  # a count below zero
        elif fault == 2:
            msg["names"] = "shoulder_pan_joint"  # a string, not a list
        else:
            return data.replace(b'"q":[', b'"q":[1e400,', 1)  # overflows to inf
    elif topic == "handle_target":
        if fault in (0, 1):
            del msg["pose"]["position"]["x"]  # a default the model fills in: not damage, but the slow path
        else:
            msg["header"]["stamp_ns"] = 2**64  # past int64
    elif topic == "planner_diagnostics":
        if fault == 0:
            msg["arms"][0]["manip_step"] = "sideways"
        elif fault == 1:
            msg["frame_time_us"] = 12  # an integer: the model takes it as a float
        elif fault == 2:
            del msg["arms"][1]["manip_step"]  # the model's default
        else:
            msg["arms"] = {"arm": "ur5_0"}
    return json.dumps(msg).encode()


@pytest.mark.slow
def test_damaged_messages_are_skipped_or_read_as_their_models_would(replayed, tmp_path):
    src = replayed[0]
    data = read_log(src)
    bad = tmp_path / "damaged.mcap"
    seen: dict[str, int] = {}
    with LogWriter(bad, data.cell_meta, data.run_meta, data.urdf_texts) as log:
        for m in data.messages():
            k = seen[m.topic_name] = seen.get(m.topic_name, -1) + 1
            log.write_json(m.key, _damage(m.key, m.topic_name, m.msg.model_dump_json().encode(), k), m.log_time_ns)
    reference = read_log(bad, topics=PLANNER_TOPICS)
    assert reference.decode_errors > 0
    got, want = analyze_path(bad).to_json(), analyze(reference, bad).to_json()
    assert 0 < got["frames"] < FRAMES
    want["notes"].append(f"{reference.decode_errors} message(s) did not decode and were skipped")
    assert json.dumps(got, sort_keys=True) == json.dumps(want, sort_keys=True)


@pytest.mark.slow
def test_a_batch_sink_sees_every_wanted_message_and_the_counts_are_read_logs(replayed):
    path = replayed[1]
    plain = read_log(path, topics=PLANNER_TOPICS)
    got: dict[str, list[int]] = {}

    def sink(batches):
        for b in batches:
            assert b.topic.name in PLANNER_TOPICS and len(b.log_times) == len(b.data)
            got.setdefault(b.key, []).extend(b.log_times)
        return []

    batched = read_log(path, topics=PLANNER_TOPICS, batch_sink=sink)
    assert batched.counts == plain.counts and batched.extra_counts == plain.extra_counts
    assert plain.extra_counts  # the replay's Foxglove channels: counted, never handed on
    assert batched.decode_errors == plain.decode_errors == 0 and not batched.truncated
    for key in {m.key for m in plain.messages()}:
        assert got[key] == [m.log_time_ns for m in plain.messages() if m.key == key]
