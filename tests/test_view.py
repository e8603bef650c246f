"""teleop-view: logs converted into real .rrd files and read back with rerun's own reader."""

from __future__ import annotations

import socket
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader
from support import replayed_circle

from analysis.view import main, view
from kinematics.cell_model import CellModel
from schemas.geometry import Pose
from schemas.messages import JointState, PayloadTarget
from schemas.topics import topic
from services.runtime.mcap_log import LogWriter, read_log

CELL = "ur5_trio"


@pytest.fixture(scope="module")
def offline_log(tmp_path_factory) -> Path:
    return replayed_circle(tmp_path_factory.mktemp("offline"), CELL, "C", 145)


@pytest.fixture(scope="module")
def live_yumi_log(tmp_path_factory) -> Path:
    """What the recorder writes for a YuMi cell with the simulator up: joint states, wall-clock log times."""
    cell = CellModel.load("yumi_pair")
    path = tmp_path_factory.mktemp("live") / "yumi_live.mcap"
    t0 = time.time_ns()
    with LogWriter(path, cell.meta(), {"source": "live"}, cell.urdf_texts()) as log:
        for k in range(60):
            t = t0 + k * 4_000_000
            log.write(
                topic("payload_target").key("yumi_pair"),
                PayloadTarget(header={"seq": k, "stamp_ns": t}, pose=Pose()),
                t,
            )
            for a in cell.arms:
                q = a.rest_q + 0.2 * np.sin(0.1 * k)
                log.write(
                    topic("state").key("yumi_pair", a.name),
                    JointState(
                        header={"seq": k, "stamp_ns": t},
                        arm=a.name,
                        names=[f"{a.robot}/{n}" for n in a.joint_names],
                        q=q.tolist(),
                        dq=[0.0] * a.nq,
                    ),
                    t + 1000,
                )
    return path


def rrd(path: Path) -> tuple[Counter, set[str], dict[str, list[pa.RecordBatch]]]:
    """Temporal rows per entity, the static entities, and each entity's temporal record batches."""
    rows, static, batches = Counter(), set(), defaultdict(list)
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            static.add(chunk.entity_path)
        else:
            rows[chunk.entity_path] += chunk.num_rows
            batches[chunk.entity_path].append(chunk.to_record_batch())
    return rows, static, batches


def column(batches: list[pa.RecordBatch], name: str, sort_by: str = "step") -> list:
    out = []
    for b in batches:
        out += list(zip(b.column(sort_by).cast(pa.int64()).to_pylist(), b.column(name).to_pylist()))
    return [v for _, v in sorted(out, key=lambda x: x[0])]


def test_offline_log_becomes_a_recording_with_robots_payload_targets_and_m(tmp_path, offline_log):
    out = tmp_path / "run.rrd"
    s = view(offline_log, out)
    assert out.is_file() and s["bytes"] == out.stat().st_size > 100_000 and not s["notes"]
    log = read_log(offline_log)
    n = len(log.by_topic("payload_target"))
    rows, static, batches = rrd(out)
    arms = ("ur5_0", "ur5_1", "ur5_2")
    expected = {"/world/payload", "/plots/frame_time_us"}
    expected |= {f"/world/arms/{a}/{part}" for a in arms for part in ("tool", "links", "joints")}
    expected |= {
        f"/{kind}/{a}"
        for a in arms
        for kind in ("world/handle_targets", "plots/manipulability", "plots/solver_pos_err_mm")
    }
    assert expected <= set(rows) and all(rows[e] == n for e in expected)
    assert {"/world", "/world/payload/sphere", "/world/payload/handles", "/log/info"} <= static
    assert any(e.startswith("/ur5_0/") and "visual_geometries" in e for e in static)  # the URDF meshes
    assert rows["/world/robots/ur5_1/tf/wrist_3_link"] == n
    assert s["sources"] == {a: "command" for a in arms} and not s["absolute_time"]

    b = batches["/world/payload"][0]
    assert pa.types.is_duration(b.schema.field("log_time").type)  # offline log times are time since start
    cell = CellModel.load(CELL)
    commands = log.by_arm("command")
    diags = log.by_topic("planner_diagnostics")
    for i, a in enumerate(cell.arms):
        m = column(batches[f"/plots/manipulability/{a.name}"], "Scalars:scalars")
        logged = [next(x.manipulability for x in d.arms if x.arm == a.name) for d in diags]
        np.testing.assert_allclose(np.ravel(m), logged, rtol=1e-6)  # FK of the commands = the planner's own m
        tool = np.array(column(batches[f"/world/arms/{a.name}/tool"], "Transform3D:translation"))[:, 0]
        for k in (0, n // 2, n - 1):
            q = cell.rest_q.copy()
            q[a.q_idx] = commands[a.name][k].q
            np.testing.assert_allclose(tool[k], cell.tool_poses(q)[i].translation, atol=1e-6)
    centres = np.array(column(batches["/world/payload"], "Transform3D:translation", "log_time"))[:, 0]
    np.testing.assert_allclose(centres, [m.pose.position.as_list() for m in log.by_topic("payload_target")])


def test_live_log_draws_the_joint_states_on_a_wall_clock_timeline(tmp_path, live_yumi_log):
    out = tmp_path / "yumi.rrd"
    s = view(live_yumi_log, out, meshes=False)
    arms = ("yumi_a_left", "yumi_a_right", "yumi_b_left", "yumi_b_right")
    assert s["sources"] == {a: "state" for a in arms} and s["absolute_time"]
    rows, static, batches = rrd(out)
    for arm in s["sources"]:
        assert rows[f"/world/arms/{arm}/links"] == 60 and rows[f"/plots/manipulability/{arm}"] == 60
        b = batches[f"/world/arms/{arm}/links"][0]
        assert pa.types.is_timestamp(b.schema.field("log_time").type) and "step" not in b.schema.names
    assert not any("visual_geometries" in e for e in static) and not any("/tf/" in e for e in rows)
    cell = CellModel.load("yumi_pair")
    a = cell.arms[0]
    strips = column(batches[f"/world/arms/{a.name}/links"], "LineStrips3D:strips", "log_time")
    q = cell.rest_q.copy()
    q[a.q_idx] = a.rest_q + 0.2 * np.sin(0.1 * 7)
    np.testing.assert_allclose(strips[7][0][-1], cell.tool_poses(q)[0].translation, atol=1e-6)


def test_a_cut_log_still_converts_what_it_has(tmp_path, offline_log):
    data = offline_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    s = view(cut, tmp_path / "cut.rrd", meshes=False)
    assert s["truncated"] and 0 < s["frames"] < len(read_log(offline_log).by_topic("payload_target"))


def test_command_line_writes_beside_the_log_and_fails_cleanly(tmp_path, offline_log, capsys):
    log = tmp_path / offline_log.name
    log.write_bytes(offline_log.read_bytes())
    assert main([str(log), "--no-meshes"]) == 0
    assert log.with_suffix(".rrd").is_file()
    assert "145 frames" in capsys.readouterr().err
    (tmp_path / "bad.mcap").write_text("t,x,y,z\n")
    assert main([str(tmp_path / "bad.mcap")]) == 2
    assert "not an MCAP file" in capsys.readouterr().err


def test_connect_with_no_viewer_running_fails_in_one_line_instead_of_hanging(tmp_path, offline_log, capsys):
    with socket.socket() as s:  # a port nothing listens on: bound, then closed again
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    t0 = time.monotonic()
    assert main([str(offline_log), "--connect", f"rerun+http://127.0.0.1:{port}/proxy", "--no-meshes"]) == 2
    assert time.monotonic() - t0 < 30
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and err.startswith("teleop-view: error: no rerun viewer at ")
    assert str(port) in err


def test_an_existing_recording_is_kept_without_force(tmp_path, offline_log, capsys):
    out = tmp_path / "kept.rrd"
    out.write_bytes(b"precious")
    assert main([str(offline_log), "--out", str(out), "--no-meshes"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.splitlines() == [err] and "exists" in err and "--force" in err
    assert out.read_bytes() == b"precious"
    assert main([str(offline_log), "--out", str(out), "--no-meshes", "--force"]) == 0
    assert out.read_bytes() != b"precious"
