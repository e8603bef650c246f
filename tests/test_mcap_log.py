"""The shared log format: a real MCAP file written by LogWriter, read back by the plain mcap reader and by
read_log, including files a killed writer leaves behind."""

import json

import pytest
from mcap.exceptions import McapError
from mcap.reader import make_reader
from mcap.writer import Writer

from kinematics.cell_model import CellModel
from schemas.geometry import Pose
from schemas.messages import (
    ArmDiagnostics,
    BridgeDiagnostics,
    ControllerState,
    HandleTarget,
    Header,
    JointCommand,
    JointState,
    PayloadTarget,
    PlannerControl,
    PlannerDiagnostics,
    PlannerStatus,
    SimulatorDiagnostics,
)
from schemas.topics import TOPICS, topic
from services.runtime.mcap_log import LogReadError, LogWriteError, LogWriter, read_log

CELL = "ur5_trio"
FRAMES = 50
RUN_META = {"scenario": "C", "source": "test", "note": "unicode ok: \u00b5m"}


@pytest.fixture(scope="module")
def ur5_trio() -> CellModel:
    return CellModel.load(CELL)


def _frame_messages(cell: CellModel, k: int) -> list[tuple[str, object]]:
    """One of every registry topic, per arm where the topic is per arm; values vary with k."""
    h = Header(seq=k, stamp_ns=1_000_000 * k)
    pose = Pose.from_xyz_quat([0.01 * k, -0.02, 0.3], [0.0, 0.0, 0.0, 1.0])
    out = [
        (
            topic("controller").key(CELL),
            ControllerState(header=h, pose=pose, grip=0.5, trigger=0.0, tracked=True, sender_seq=k, sender_stamp_ns=k),
        ),
        (topic("payload_target").key(CELL), PayloadTarget(header=h, pose=pose, source="test")),
        (topic("bridge_diagnostics").key(CELL), BridgeDiagnostics(header=h, accepted=k, dropped={"stale": 1})),
        (topic("planner_control").key(CELL), PlannerControl(header=h, scenario="B")),
        (topic("simulator_diagnostics").key(CELL), SimulatorDiagnostics(header=h, applied=k, refused={"too_fast": 1})),
        (
            topic("planner_status").key(CELL),
            PlannerStatus(header=h, phase="walking", cause="driver_restart", step=k, walk_rad=0.01 * k),
        ),
    ]
    for a in cell.arms:
        q = [0.1 * k + j for j in range(a.nq)]
        out += [
            (topic("handle_target").key(CELL, a.name), HandleTarget(header=h, arm=a.name, pose=pose, step=k)),
            (
                topic("command").key(CELL, a.name),
                JointCommand(
                    header=h, arm=a.name, names=list(a.joint_names), q=q, dq=[0.0] * a.nq, scenario="C", step=k
                ),
            ),
            (
                topic("state").key(CELL, a.name),
                JointState(header=h, arm=a.name, names=list(a.joint_names), q=q, dq=[1e-3] * a.nq),
            ),
        ]
    out.append(
        (
            topic("planner_diagnostics").key(CELL),
            PlannerDiagnostics(
                header=h,
                step=k,
                scenario="C",
                frame_time_us=180.0,
                arms=[
                    ArmDiagnostics(
                        arm=a.name,
                        manipulability=0.07,
                        pos_err_m=1e-6,
                        rot_err_rad=1e-6,
                        free_angle_rad=0.1,
                        iterations=2,
                        solve_time_us=55.0,
                        manip_step="plus",
                    )
                    for a in cell.arms
                ],
            ),
        )
    )
    return out


def _write(path, cell: CellModel, frames=FRAMES, **kw) -> list[tuple[str, int, object]]:
    """Write a log whose messages all have distinct, increasing log times; return (key, log_time, msg)."""
    written = []
    with LogWriter(path, cell.meta(), RUN_META, cell.urdf_texts(), **kw) as log:
        for k in range(frames):
            for i, (key, msg) in enumerate(_frame_messages(cell, k)):
                t = 1_000_000 * k + i
                log.write(key, msg, t)
                written.append((key, t, msg))
    return written


@pytest.fixture(scope="module")
def log_file(tmp_path_factory, ur5_trio):
    path = tmp_path_factory.mktemp("log") / "run.mcap"
    return path, _write(path, ur5_trio)


def test_plain_mcap_reader_sees_schemas_channels_metadata_attachments(log_file, ur5_trio):
    path, written = log_file
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schemas = {s.id: s for s in summary.schemas.values()}
        by_name = {s.name: s for s in schemas.values()}
        assert set(by_name) == {t.model.__name__ for t in TOPICS.values()}
        for t in TOPICS.values():
            s = by_name[t.model.__name__]
            assert s.encoding == "jsonschema"
            assert json.loads(s.data) == t.model.model_json_schema()
        channels = {c.topic: c for c in summary.channels.values()}
        assert set(channels) == {key for key, _, _ in written}
        cell_wide = sum("{arm}" not in t.template for t in TOPICS.values())
        assert len(channels) == cell_wide + 3 * len(ur5_trio.arms)
        for key, c in channels.items():
            assert c.message_encoding == "json"
            assert schemas[c.schema_id].name == type(next(m for k, _, m in written if k == key)).__name__
        assert summary.statistics.message_count == len(written)
        assert all(ci.compression == "zstd" for ci in summary.chunk_indexes)

        n = 0
        for schema, _channel, message in reader.iter_messages():
            model = next(t.model for t in TOPICS.values() if t.model.__name__ == schema.name)
            model.model_validate(json.loads(message.data))
            n += 1
        assert n == len(written)

        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
        assert json.loads(metadata["cell"]["json"]) == ur5_trio.meta()
        assert metadata["run"] == RUN_META
        attachments = {a.name: a for a in reader.iter_attachments()}
        assert set(attachments) == {"urdf/ur5.urdf"}
        assert attachments["urdf/ur5.urdf"].media_type == "application/xml"
        assert attachments["urdf/ur5.urdf"].data.decode() == ur5_trio.urdf_texts()["ur5"]


def test_read_log_round_trip(log_file, ur5_trio):
    path, written = log_file
    log = read_log(path)
    assert not log.truncated and log.decode_errors == 0
    assert log.cell == CELL and log.cell_meta == ur5_trio.meta()
    assert log.run_meta == RUN_META
    assert log.urdf_texts == ur5_trio.urdf_texts()
    got = list(log.messages())
    assert [(m.key, m.log_time_ns, m.msg) for m in got] == written
    for m in got:
        assert isinstance(m.msg, TOPICS[m.topic_name].model)
        assert m.key == TOPICS[m.topic_name].key(CELL, m.arm)
    arms = [a.name for a in ur5_trio.arms]
    commands = log.by_arm("command")
    assert list(commands) == arms
    assert all(len(v) == FRAMES for v in commands.values())
    assert [c.step for c in log.by_topic("command", arm=arms[1])] == list(range(FRAMES))
    assert len(log.by_topic("payload_target")) == FRAMES
    assert log.counts[topic("state").key(CELL, arms[2])] == FRAMES
    with pytest.raises(KeyError, match="unknown topic"):
        list(log.messages("comand"))


def test_read_log_topic_filter_decodes_only_those(log_file):
    path, written = log_file
    log = read_log(path, topics=["payload_target", "planner_diagnostics"])
    assert {m.topic_name for m in log.messages()} == {"payload_target", "planner_diagnostics"}
    assert sum(log.counts.values()) == len(written)  # the rest is still counted


def test_messages_come_back_in_log_time_order(tmp_path, ur5_trio):
    key = topic("payload_target").key(CELL)
    times = [5, 1, 4, 2, 3, 3]
    with LogWriter(tmp_path / "o.mcap", ur5_trio.meta(), {}, {}) as log:
        for i, t in enumerate(times):
            log.write(key, PayloadTarget(header=Header(seq=i, stamp_ns=t), pose=Pose()), t)
    got = list(read_log(tmp_path / "o.mcap").messages())
    assert [m.log_time_ns for m in got] == sorted(times)
    assert [m.msg.header.seq for m in got if m.log_time_ns == 3] == [4, 5]  # ties keep file order


def test_writer_refuses_unknown_keys_other_cells_wrong_models_and_non_string_meta(tmp_path, ur5_trio):
    msg = PayloadTarget(header=Header(seq=0, stamp_ns=0), pose=Pose())
    with LogWriter(tmp_path / "r.mcap", ur5_trio.meta(), {}, {}) as log:
        with pytest.raises(LogWriteError, match="not in the topic registry"):
            log.write(f"teleop/{CELL}/payload/targets", msg, 0)
        with pytest.raises(LogWriteError, match="not in the topic registry"):
            log.write("somewhere/else", msg, 0)
        with pytest.raises(LogWriteError, match=r"cell 'ur5_trio'.*'yumi_pair'"):
            log.write(topic("payload_target").key("yumi_pair"), msg, 0)
        with pytest.raises(LogWriteError, match="carries JointCommand, got PayloadTarget"):
            log.write(topic("command").key(CELL, "ur5_0"), msg, 0)
        log.write(topic("payload_target").key(CELL), msg, 0)
    assert len(read_log(tmp_path / "r.mcap").by_topic("payload_target")) == 1
    with pytest.raises(LogWriteError, match="strings"):
        LogWriter(tmp_path / "s.mcap", ur5_trio.meta(), {"frames": 3}, {})


def test_not_mcap_missing_file_and_missing_cell_metadata_are_clear_errors(tmp_path):
    (tmp_path / "a.mcap").write_text("t,x,y,z,qx,qy,qz,qw\n")
    with pytest.raises(LogReadError, match="not an MCAP file"):
        read_log(tmp_path / "a.mcap")
    with pytest.raises(LogReadError, match="no such file"):
        read_log(tmp_path / "missing.mcap")
    with open(tmp_path / "bare.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("run", {"x": "y"})
        w.finish()
    with pytest.raises(LogReadError, match="no 'cell' metadata"):
        read_log(tmp_path / "bare.mcap")


def test_undecodable_messages_are_counted_and_skipped(tmp_path, ur5_trio):
    good = PayloadTarget(header=Header(seq=0, stamp_ns=0), pose=Pose())
    key = topic("payload_target").key(CELL)
    with open(tmp_path / "d.mcap", "wb") as f:
        w = Writer(f)
        w.start()
        w.add_metadata("cell", {"json": json.dumps(ur5_trio.meta())})
        sid = w.register_schema("PayloadTarget", "jsonschema", b"{}")
        ch = w.register_channel(key, "json", sid)
        stray = w.register_channel("teleop/ur5_trio/camera/image", "json", 0)
        w.add_message(ch, 1, good.model_dump_json().encode(), 1)
        w.add_message(ch, 2, b"{not json", 2)
        w.add_message(ch, 3, b'{"header": {"seq": -1, "stamp_ns": 0}, "pose": {}}', 3)
        w.add_message(stray, 4, b"{}", 4)
        w.add_message(ch, 5, good.model_dump_json().encode(), 5)
        w.finish()
    log = read_log(tmp_path / "d.mcap")
    assert [m.log_time_ns for m in log.messages()] == [1, 5]
    assert log.decode_errors == 3
    reasons = {k: r for (k, r) in log.decode_error_reasons}
    assert "matches no registered topic" in reasons["teleop/ur5_trio/camera/image"]
    assert log.counts[key] == 4
    assert log.run_meta == {}


def _complete_chunk_messages(path, cut: int, written) -> list:
    """The messages a reader can recover from the first ``cut`` bytes: those of chunks that end by then."""
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    done = [c for c in chunks if c.chunk_start_offset + c.chunk_length <= cut]
    last = max((c.message_end_time for c in done), default=-1)
    return [w for w in written if w[1] <= last]


def test_truncated_file_yields_the_messages_of_its_complete_chunks(tmp_path, ur5_trio):
    """A killed recorder: the summary and the last chunk are missing. read_log recovers every complete chunk
    (the plain mcap reader, which trusts the footer, fails on such a file)."""
    path = tmp_path / "full.mcap"
    written = _write(path, ur5_trio, frames=200, chunk_size=16 * 1024)
    data = path.read_bytes()
    with open(path, "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 4
    mid_chunk = chunks[len(chunks) // 2]
    cuts = {
        "inside a chunk": mid_chunk.chunk_start_offset + mid_chunk.chunk_length // 2,
        "at a chunk boundary": mid_chunk.chunk_start_offset,
        "inside the summary": len(data) - 60,
    }
    for where, cut in cuts.items():
        cut_path = tmp_path / f"cut_{cut}.mcap"
        cut_path.write_bytes(data[:cut])
        with open(cut_path, "rb") as f, pytest.raises(McapError):
            list(make_reader(f).iter_messages())
        log = read_log(cut_path)
        expected = _complete_chunk_messages(path, cut, written)
        assert log.truncated, where
        assert log.truncation_reason, where
        assert [(m.key, m.log_time_ns, m.msg) for m in log.messages()] == expected, where
        assert log.cell_meta == ur5_trio.meta() and log.run_meta == RUN_META, where
        assert log.urdf_texts == ur5_trio.urdf_texts(), where
    assert len(_complete_chunk_messages(path, cuts["inside the summary"], written)) == len(written)


def test_file_cut_before_its_metadata_is_a_clear_error(tmp_path, ur5_trio):
    path = tmp_path / "full.mcap"
    _write(path, ur5_trio, frames=2)
    cut = tmp_path / "head.mcap"
    cut.write_bytes(path.read_bytes()[:40])
    with pytest.raises(LogReadError, match=r"nothing readable|no 'cell' metadata"):
        read_log(cut)
