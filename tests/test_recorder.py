"""The live recorder and live replay over real zenoh sessions on loopback (one free rendezvous port per test):
what goes on the bus comes back out of the MCAP file, through the plain mcap reader and through read_log."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import zenoh
from mcap.reader import make_reader
from support import free_port, replayed_circle, until

from schemas.geometry import Pose
from schemas.messages import BridgeDiagnostics, ControllerState, JointState, PayloadTarget
from schemas.topics import TOPICS, topic
from services.planner.live_replay import live_replay
from services.planner.live_replay import main as live_replay_main
from services.planner.replay import replay
from services.recorder.service import Recorder, RecorderConfig, log_path_for
from services.runtime.bus import BusConfig, HealthWatch, TypedPublisher, open_session
from services.runtime.mcap_log import read_log

REPO = Path(__file__).resolve().parent.parent
CELL = "ur5_trio"
ARMS = ("ur5_0", "ur5_1", "ur5_2")


def bus() -> BusConfig:
    return BusConfig(rendezvous=f"tcp/127.0.0.1:{free_port()}")


@pytest.fixture(scope="module")
def offline_log(tmp_path_factory) -> Path:
    """About a second of circle through the planner offline: every planner topic, per arm, 145 frames."""
    return replayed_circle(tmp_path_factory.mktemp("offline"), CELL, "C", 145)


WARMUP = f"teleop/{CELL}/warmup"
# The tests put whole logs in a burst, which zenoh's default congestion control may drop at the sender's queue on a
# busy machine (a fresh clone's first run lost 28 of 1178): the recorder can only be asked to keep what it is sent.
NO_DROP = {"congestion_control": zenoh.CongestionControl.BLOCK}


def warm_up(session, rec: Recorder) -> None:
    """Put on a key outside the registry until the recorder sees one: from then on its wildcard subscriber is
    known to this session, so nothing put afterwards is dropped for want of a route. Puts made before the route
    existed are lost, so counts below subtract the warm-ups the recorder actually got (rec.stats.unknown[WARMUP],
    final once anything put after them has arrived: one session's puts arrive in order)."""

    def seen():
        session.put(WARMUP, b"{}")
        return rec.stats.unknown_keys > 0

    assert until(seen, poll=0.05), "the recorder never saw the warm-up"


def test_recorder_writes_every_message_of_every_topic_and_counts_the_bad_ones(tmp_path, offline_log):
    source = read_log(offline_log)
    cfg = bus()
    t_start = time.time_ns()
    with (
        Recorder(
            RecorderConfig(cell=CELL, out=tmp_path / "live.mcap", bus=cfg, run_meta={"trajectory": "circle_1s"})
        ) as rec,
        open_session(cfg) as session,
    ):
        warm_up(session, rec)
        expected = {}
        pubs = {}
        for m in source.messages():  # the planner's topics, per arm, as the live planner would put them
            pub = pubs.get(m.key) or pubs.setdefault(
                m.key, TypedPublisher(session, m.topic_name, CELL, m.arm, **NO_DROP)
            )
            pub.put(m.msg)
            expected.setdefault(m.key, []).append(m.msg)
        extra = []
        for arm in ARMS:  # the simulator's and the bridge's topics, absent from an offline log
            pub = TypedPublisher(session, "state", CELL, arm, **NO_DROP)
            for i in range(5):
                extra.append((pub, JointState(header=pub.next_header(), arm=arm, names=["j"], q=[0.1 * i], dq=[0.0])))
        pub = TypedPublisher(session, "controller", CELL, **NO_DROP)
        extra += [
            (
                pub,
                ControllerState(
                    header=pub.next_header(),
                    pose=Pose(),
                    grip=1.0,
                    trigger=0.0,
                    tracked=True,
                    sender_seq=i,
                    sender_stamp_ns=i,
                ),
            )
            for i in range(3)
        ]
        pub = TypedPublisher(session, "bridge_diagnostics", CELL, **NO_DROP)
        extra.append((pub, BridgeDiagnostics(header=pub.next_header(), accepted=3, dropped={"stale": 1})))
        for pub, msg in extra:
            pub.put(msg)
            expected.setdefault(pub.key, []).append(msg)
        session.put(topic("payload_target").key(CELL), b"\x00\xffnot json")
        session.put(topic("command").key(CELL, "ur5_0"), b'{"header": {"seq": 0, "stamp_ns": 0}}')
        session.put(f"teleop/{CELL}/arm/ur5_0/unknown_topic", b"{}")
        total = sum(map(len, expected.values()))
        assert until(lambda: rec.stats.received - rec.stats.unknown[WARMUP] == total + 3), rec.stats
        warmups = rec.stats.unknown[WARMUP]
        path = rec.path
    t_end = time.time_ns()
    assert rec.stats.written == total and rec.stats.decode_errors == 2 and rec.stats.unknown_keys == warmups + 1

    log = read_log(path)
    assert not log.truncated and log.decode_errors == 0
    assert log.cell == CELL and set(log.urdf_texts) == {"ur5"}
    assert log.run_meta["source"] == "live" and log.run_meta["trajectory"] == "circle_1s"
    got = {}
    for m in log.messages():
        got.setdefault(m.key, []).append(m.msg)
    assert got.keys() == expected.keys()
    for key in expected:
        assert got[key] == expected[key], key  # every message, in the order it was put
    summary = log.metadata["recorder"]
    assert int(summary["written"]) == total and int(summary["decode_errors"]) == 2
    assert json.loads(summary["unknown"]) == {WARMUP: warmups, f"teleop/{CELL}/arm/ur5_0/unknown_topic": 1}
    # log time is the receive time: inside the test's run, and after the send stamp of what was stamped live
    assert all(t_start <= m.log_time_ns <= t_end for m in log.messages())
    for m in log.messages():
        if m.topic_name in ("state", "controller", "bridge_diagnostics"):
            assert m.log_time_ns >= m.msg.header.stamp_ns

    with open(path, "rb") as f:  # the plain reader trusts the summary a cleanly closed file has
        reader = make_reader(f)
        s = reader.get_summary()
        extra = sum(log.extra_counts.values())  # the Foxglove 3D channels (tests/test_foxglove.py checks them)
        assert extra > 0 and s.statistics.message_count == total + extra
        by_schema = {sc.name: sc for sc in s.schemas.values()}
        assert all(sc.encoding == "jsonschema" for sc in by_schema.values())
        models = {t.model.__name__: t.model for t in TOPICS.values()}
        n = 0
        for schema, channel, message in reader.iter_messages():
            assert channel.message_encoding == "json"
            if channel.topic.startswith("/foxglove/"):
                assert schema.name.startswith("foxglove.")
                continue
            models[schema.name].model_validate(json.loads(message.data))
            n += 1
        assert n == total


def test_directory_out_gets_a_dated_name_and_an_existing_log_is_not_overwritten(tmp_path):
    from datetime import datetime

    assert log_path_for(tmp_path, CELL, datetime(2026, 1, 2, 3, 4, 5)) == tmp_path / f"{CELL}_20260102-030405.mcap"
    assert log_path_for("logs/", CELL).parent == Path("logs") == log_path_for("logs", CELL).parent
    assert log_path_for(tmp_path / "run.mcap", CELL) == tmp_path / "run.mcap"
    (tmp_path / "run.mcap").write_bytes(b"precious")
    with (
        pytest.raises(FileExistsError, match="--overwrite"),
        Recorder(RecorderConfig(cell=CELL, out=tmp_path / "run.mcap", bus=bus())),
    ):
        pass
    assert (tmp_path / "run.mcap").read_bytes() == b"precious"


def test_close_writes_what_is_queued_even_without_a_flush(tmp_path):
    cfg = bus()
    with (
        Recorder(RecorderConfig(cell=CELL, out=tmp_path / "r.mcap", bus=cfg, flush_period_s=3600)) as rec,
        open_session(cfg) as session,
    ):
        warm_up(session, rec)
        with TypedPublisher(session, "payload_target", CELL, **NO_DROP) as pub:
            sent = [PayloadTarget(header=pub.next_header(), pose=Pose(), source="t") for _ in range(200)]
            for msg in sent:
                pub.put(msg)
            assert until(lambda: rec.stats.received - rec.stats.unknown[WARMUP] == len(sent))
        assert rec.stats.flushes == 0
    assert read_log(rec.path).by_topic("payload_target") == sent


def test_a_burst_is_taken_as_one_batch_after_the_linger_and_every_message_is_written(tmp_path):
    cfg = bus()
    with (
        Recorder(RecorderConfig(cell=CELL, out=tmp_path / "r.mcap", bus=cfg, receive_linger_s=0.1)) as rec,
        open_session(cfg) as session,
    ):
        warm_up(session, rec)
        batches = rec.stats.batches
        with TypedPublisher(session, "payload_target", CELL, **NO_DROP) as pub:
            sent = [PayloadTarget(header=pub.next_header(), pose=Pose(), source="t") for _ in range(30)]
            for msg in sent:  # a burst, well within the 100 ms linger
                pub.put(msg)
            assert until(lambda: rec.counts[pub.key] == len(sent))
        # messages were taken together (no count bound: a slow core may stall the burst past a linger or two)
        assert rec.stats.batches - batches < len(sent)
        # the longest batch so far, wall and the writer's CPU over it (one thread: never more CPU than wall)
        assert rec.stats.batch_us_max > 0 and 0 <= rec.stats.batch_cpu_us <= rec.stats.batch_us_max + 1000
    log = read_log(rec.path)
    assert log.by_topic("payload_target") == sent
    times = log.log_times("payload_target")
    assert times == sorted(times)


def _recorded_so_far(path: Path) -> set[tuple[str, int]]:
    """(key, seq) of the registry's messages a running recorder's file holds so far (its flushed chunks)."""
    try:
        return {(m.key, m.msg.header.seq) for m in read_log(path).messages() if hasattr(m.msg, "header")}
    except Exception:  # a chunk being written as we read: ask again
        return set()


def _start_recorder(tmp_path: Path, endpoint: str, *extra: str) -> subprocess.Popen:
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "services.recorder.service",
            "--cell",
            CELL,
            "--out",
            f"{tmp_path}/",
            "--bus-rendezvous",
            endpoint,
            "--log-level",
            "WARNING",
            *extra,
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONPATH": str(REPO)},
    )
    line = proc.stdout.readline()
    assert "recording" in line, line + proc.stderr.read()
    return proc


def _recorded_seqs(path: Path) -> list[int]:
    try:
        return [m.header.seq for m in read_log(path, topics=["payload_target"]).by_topic("payload_target")]
    except Exception:  # the live file may be between chunks, or have none yet
        return []


def _put(pub: TypedPublisher) -> int:
    header = pub.next_header()
    pub.put(PayloadTarget(header=header, pose=Pose(), source="t"))
    return header.seq


def _publish_until_recorded(pub: TypedPublisher, path: Path, n: int) -> list[int]:
    """Put targets until the recorder's flushed file shows one, then n more, and wait until those show too."""
    assert until(lambda: _put(pub) is not None and bool(_recorded_seqs(path)), poll=0.1)
    last = [_put(pub) for _ in range(n)][-1]
    assert until(lambda: (_recorded_seqs(path) or [-1])[-1] == last, poll=0.1)
    return _recorded_seqs(path)


def test_sigterm_closes_a_complete_file_and_reports_where_and_how_much(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = _start_recorder(tmp_path, endpoint, "--flush-period", "0.2")
    try:
        path = next(tmp_path.glob("*.mcap"))
        with (
            open_session(BusConfig(rendezvous=endpoint)) as session,
            HealthWatch(session, CELL) as watch,
            TypedPublisher(session, "payload_target", CELL) as pub,
        ):
            assert watch.wait_for(lambda alive: "recorder" in alive, timeout=20)
            seqs = _publish_until_recorded(pub, path, 300)
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=20)
            assert watch.wait_for(lambda alive: "recorder" not in alive, timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert str(path) in out and "SIGTERM" in out and f"{len(seqs)} messages written" in out
    log = read_log(path)
    assert not log.truncated
    got = [m.header.seq for m in log.by_topic("payload_target")]
    assert got == seqs and got == list(range(got[0], got[-1] + 1))  # contiguous: nothing lost once routed
    assert int(log.metadata["recorder"]["written"]) == len(got)
    with open(path, "rb") as f:  # and the Foxglove 3D channels: the scene, the static frames, the targets' poses
        assert make_reader(f).get_summary().statistics.message_count == len(got) + sum(log.extra_counts.values())
    # a pose for each target, or at most one every 5 ms of their stamps (a burst, here), and always the last one
    drawn, skipped = log.extra_counts["/foxglove/tf/targets"], int(log.metadata["recorder"]["foxglove_targets_skipped"])
    assert drawn >= 1 and drawn + skipped == len(got)


def test_sigkill_leaves_a_readable_prefix_with_every_flushed_chunk(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = _start_recorder(tmp_path, endpoint, "--flush-period", "0.2")
    try:
        path = next(tmp_path.glob("*.mcap"))
        with (
            open_session(BusConfig(rendezvous=endpoint)) as session,
            TypedPublisher(session, "payload_target", CELL) as pub,
        ):
            flushed = _publish_until_recorded(pub, path, 300)
            last = [_put(pub) for _ in range(500)][-1]  # in flight, queued or in an open chunk when the kill lands
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    log = read_log(path)
    assert log.truncated and "recorder" not in log.metadata and log.cell == CELL
    got = [m.header.seq for m in log.by_topic("payload_target")]
    assert got[: len(flushed)] == flushed  # everything seen flushed before the kill survived it
    assert got == list(range(got[0], got[-1] + 1)) and got[-1] <= last


def test_live_replay_into_a_running_recorder_keeps_every_pose_in_order(tmp_path, offline_log):
    original = read_log(offline_log, topics=["payload_target"]).by_topic("payload_target")
    cfg = bus()
    with Recorder(RecorderConfig(cell=CELL, out=tmp_path / "replayed.mcap", bus=cfg)) as rec:
        summary = live_replay(offline_log, cfg, wait_for=("recorder",))
        assert until(lambda: rec.stats.written >= len(original))
    assert summary["published"] == len(original) and not summary["stopped_early"]
    got = read_log(rec.path).by_topic("payload_target")
    assert [m.pose for m in got] == [m.pose for m in original]
    assert [m.header.seq for m in got] == list(range(len(original)))
    assert all(m.source == "replay" for m in got)
    stamps = [m.header.stamp_ns for m in got]
    assert stamps == sorted(stamps) and stamps[0] > original[-1].header.stamp_ns  # fresh wall-clock stamps
    # and the live log is input the offline replay takes as it is
    again = replay(rec.path, None, "A", tmp_path / "again.mcap", progress=False)
    assert again["frames"] == len(original) and again["input_kind"] == "mcap"


def test_live_replay_command_line_with_its_own_cell_and_no_pacing(tmp_path, offline_log, capsys):
    n = len(read_log(offline_log, topics=["payload_target"]).by_topic("payload_target"))
    cfg = bus()
    with Recorder(RecorderConfig(cell=CELL, out=tmp_path / "cli.mcap", bus=cfg)) as rec:
        code = live_replay_main(
            [str(offline_log), "--live", "--speed", "inf", "--wait-for", "recorder", "--bus-rendezvous", cfg.rendezvous]
        )
        assert code == 0, capsys.readouterr().err
        assert until(lambda: rec.stats.written >= n)
    assert f"{n}/{n} payload targets" in capsys.readouterr().err
    assert len(read_log(rec.path).by_topic("payload_target")) == n
    with pytest.raises(SystemExit):  # an offline replay's option is refused, not silently ignored
        live_replay_main([str(offline_log), "--live", "--scenario", "A"])


def test_live_replay_refuses_to_publish_into_the_void(offline_log):
    with pytest.raises(TimeoutError, match="payload/target"):
        live_replay(offline_log, bus(), wait_timeout_s=0.5)


def test_sigkill_mid_run_leaves_a_file_the_mcap_library_and_the_report_read_losing_under_a_second(
    tmp_path, offline_log, capsys
):
    """A real recorder (default flush period) killed with -9 while a planner's worth of messages streams in:
    the mcap library's own reader opens the file and reads every message in it, at most the last second before
    the kill is missing, and teleop-report measures it and says, on stderr too, that it was cut."""
    from mcap.reader import NonSeekingReader

    from analysis.report import main as report_main

    frames: dict[int, list] = {}
    for m in read_log(offline_log, topics=["command", "handle_target", "planner_diagnostics"]).messages():
        frames.setdefault(m.msg.step, []).append(m)
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    proc = _start_recorder(tmp_path, endpoint)
    sent: list[tuple[str, int, int]] = []  # (key, seq, time put)
    try:
        path = next(tmp_path.glob("*.mcap"))
        with open_session(BusConfig(rendezvous=endpoint)) as session:
            pubs = {}
            seqs: dict[str, int] = {}

            def put_frame(step: int, loop: int) -> None:
                for m in frames[step]:
                    if m.key not in pubs:
                        pubs[m.key] = session.declare_publisher(m.key, **NO_DROP)
                    seq = seqs.get(m.key, 0)
                    seqs[m.key] = seq + 1
                    header = m.msg.header.model_copy(update={"seq": seq, "stamp_ns": time.time_ns()})
                    msg = m.msg.model_copy(update={"header": header, "step": m.msg.step + loop * len(frames)})
                    pubs[m.key].put(msg.model_dump_json())
                    sent.append((m.key, seq, time.time_ns()))

            steps = sorted(frames)
            assert until(lambda: put_frame(steps[0], 0) is None and bool(read_log(path).counts), poll=0.1)
            t0 = time.perf_counter()
            for k in range(int(3.4 * 144)):  # 3.4 s at 144 Hz
                put_frame(steps[k % len(steps)], 1 + k // len(steps))
                time.sleep(max(0.0, t0 + (k + 1) / 144 - time.perf_counter()))
            last_ns = sent[-1][2]
            # A recorder on a slow core may still be receiving: kill it once its file holds everything sent over
            # 1 s before the last message (its flushes, every 0.5 s, have caught up that far), so what the kill
            # may cost is the unflushed tail and not how far a busy machine let the recorder fall behind.
            early = {(key, seq) for key, seq, t in sent if t < last_ns - 1_000_000_000}
            assert until(lambda: early <= _recorded_so_far(path), timeout=60, poll=0.05)
            proc.send_signal(signal.SIGKILL)
            proc.wait(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()

    with open(path, "rb") as f:
        reader = make_reader(f)
        recorded = {  # the registry's messages (the Foxglove 3D channels, "/foxglove/...", have no header)
            (c.topic, json.loads(m.data)["header"]["seq"])
            for _, c, m in reader.iter_messages()
            if not c.topic.startswith("/")
        }
        assert {m.name for m in reader.iter_metadata()} == {"cell", "run"}  # no recorder summary: it was killed
    with open(path, "rb") as f:
        assert len([c for _, c, _ in NonSeekingReader(f).iter_messages() if not c.topic.startswith("/")]) == len(
            recorded
        )
    missing = [t for key, seq, t in sent if (key, seq) not in recorded]
    lost_s = (last_ns - min(missing)) / 1e9 if missing else 0.0
    with capsys.disabled():
        print(f"\n{len(recorded)} of {len(sent)} messages in the killed recorder's file; the last {lost_s:.2f} s lost")
    assert len(recorded) > 0.5 * len(sent) and lost_s <= 1.0

    code = report_main([str(path), "--json", str(tmp_path / "r.json"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 0, err
    assert "warning" in err and "cut short" in err and str(path) in err
    (run,) = json.loads((tmp_path / "r.json").read_text())["runs"]
    assert any("cut short" in n for n in run["notes"]) and run["frames"] > 144
