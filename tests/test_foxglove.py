"""The Foxglove 3D channels (foxglove_scene/), checked by a client of another implementation.

tests/foxglove_client/check.mjs opens each log with @mcap/core, validates every Foxglove-schema message against
@foxglove/schemas' JSON Schemas (ajv), loads every embedded mesh with three.js' GLTFLoader, and checks that on
every planner step every link of every robot is posed, in one tree with one root. Logs come from replay, the
live recorder over a real zenoh session, and the converter of old logs; the live view is read over its
WebSocket by a plain `websockets` client speaking Foxglove's protocol, its messages checked by the same script.

Needs node and the client's node_modules (``npm ci`` in tests/foxglove_client, ``make test`` does it): without
them those tests skip, except under CI (CI set), where they fail.
"""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from mcap.reader import make_reader
from support import free_port, until

from analysis.foxglove_export import ExportError, export
from analysis.view import main as view_main
from foxglove_scene.channels import CHANNELS, ROBOTS_TF, STATIC_TF, TARGETS_TF
from foxglove_scene.frames import CellFrames
from foxglove_scene.log_sink import FoxgloveLog
from foxglove_scene.stream import FoxgloveStream
from kinematics.cell_model import CellModel
from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory
from schemas.messages import Header, JointCommand, JointState
from schemas.topics import topic
from services.planner.replay import replay
from services.runtime.bus import BusConfig, TypedPublisher, open_session
from services.runtime.mcap_log import LogWriter, read_log

REPO = Path(__file__).resolve().parent.parent
CLIENT = REPO / "tests" / "foxglove_client"
LINKS = {"ur5_trio": 33, "yumi_pair": 42}  # every URDF link of every robot


def _missing() -> str | None:
    if shutil.which("node") is None:
        return "node is not installed"
    if not (CLIENT / "node_modules" / "@foxglove" / "schemas").is_dir():
        return "tests/foxglove_client has no node_modules (npm ci there, or make test)"
    return None


_reason = _missing()
if _reason and os.environ.get("CI"):
    raise RuntimeError(f"the Foxglove client checks are required under CI, but {_reason}")
needs_node = pytest.mark.skipif(_reason is not None, reason=f"Foxglove client: {_reason}")


def check(*args: str) -> dict:
    r = subprocess.run(["node", "check.mjs", *args], cwd=CLIENT, capture_output=True, text=True, timeout=600)
    assert r.returncode in (0, 1), r.stderr
    out = json.loads(r.stdout)
    assert out["ok"] == (r.returncode == 0)
    return out


def _short(name: str, n: int, d: Path) -> Path:
    full = load_trajectory(name)
    cut = Trajectory(f"{name}_{n}", full.t[:n].copy(), full.position[:n].copy(), full.quat_xyzw[:n].copy())
    return save_trajectory(cut, d / f"{name}_{n}.csv")


@pytest.fixture(scope="module")
def logs(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("foxglove")
    traj = _short("circle", 120, d)
    out = {}
    for cell, scenario in (("ur5_trio", "C"), ("yumi_pair", "B")):
        out[cell] = d / f"{cell}.mcap"
        replay(traj, cell, scenario, out[cell], progress=False)
    out["old"] = d / "old.mcap"  # a log as written before the 3D channels
    replay(traj, "ur5_trio", "C", out["old"], progress=False, foxglove=False)
    return out


@needs_node
@pytest.mark.parametrize("cell", ["ur5_trio", "yumi_pair"])
def test_an_offline_log_is_valid_for_foxglove_with_every_link_on_every_step(logs, cell):
    r = check(str(logs[cell]))
    assert r["ok"], r["errors"]
    assert r["steps"] == r["steps_complete"] == 120 and r["links"] == LINKS[cell]
    assert r["roots"] == ["world"] and r["invalid"] == 0
    assert r["foxglove_messages"]["foxglove.SceneUpdate"] == 1
    # per step one robot message and one of the handle targets, one per payload target, the static frames once
    assert r["foxglove_messages"]["foxglove.FrameTransforms"] == 3 * 120 + 1
    if cell == "ur5_trio":  # the UR5's seven STL collision meshes per robot, loaded by three's GLTFLoader
        assert r["models"] == 21 and r["model_triangles"] > 10_000


@needs_node
def test_the_client_catches_an_unposed_link_a_second_root_and_a_bad_quaternion(tmp_path):
    cell = CellModel.load("ur5_trio")
    path = tmp_path / "broken.mcap"
    name = "ur5_trio"
    with LogWriter(path, cell.meta(), {}, cell.urdf_texts()) as w:
        fox = FoxgloveLog(w, cell)
        for a in cell.arms:  # one planner step
            cmd = JointCommand(
                header=Header(seq=0, stamp_ns=7), arm=a.name, names=list(a.joint_names), q=list(a.rest_q),
                dq=[0.0] * a.nq, scenario="A", step=0,
            )  # fmt: skip
            w.write(topic("command").key(name, a.name), cmd, 7)
        # the step's robot transforms, without one link, and a frame hung under a second root
        moving = fox.stream.frames.moving
        tf = {"transforms": []}
        for child in moving[1:]:
            tf["transforms"].append(_tf("world", child, 7))
        tf["transforms"].append(_tf("elsewhere", "stray", 7, w=2.0))
        w.write_extra(ROBOTS_TF, json.dumps(tf).encode(), 7)
        fox.finish()
    r = check(str(path))
    assert not r["ok"]
    text = " | ".join(r["errors"])
    assert "quaternion norm 2" in text and "2 roots" in text
    assert f"step 0: 1 links not posed, e.g. {moving[0]}" in text


def _tf(parent, child, stamp, w=1.0):
    return {
        "timestamp": {"sec": 0, "nsec": stamp},
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
        "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": w},
    }


def test_registry_channels_read_as_without_the_3d_channels(logs):
    """The project's own reader and report see the same log: every registry message byte for byte."""
    new, old = read_log(logs["ur5_trio"]), read_log(logs["old"])
    assert new.decode_errors == 0 and old.decode_errors == 0
    assert set(new.extra_counts) == {c.topic for c in CHANNELS} and not old.extra_counts
    assert new.counts == old.counts
    for topic_name in ("payload_target", "handle_target", "command"):
        assert new.by_topic(topic_name) == old.by_topic(topic_name)
    assert _raw(logs["ur5_trio"], "command") == _raw(logs["old"], "command")
    assert new.metadata["foxglove"]["robot_steps"] == "120"


def _raw(path: Path, topic_name: str) -> list[bytes]:
    suffix = topic(topic_name).template.rsplit("/", 1)[-1]
    with open(path, "rb") as f:
        return [m.data for _, ch, m in make_reader(f).iter_messages() if ch.topic.endswith(suffix)]


@pytest.mark.parametrize("cell_name", ["ur5_trio", "yumi_pair"])
def test_the_transform_tree_composes_to_pinocchios_forward_kinematics(cell_name, random_q, rng):
    cell = CellModel.load(cell_name)
    frames = CellFrames(cell)
    q = random_q(cell, rng)
    for a in cell.arms:
        frames.set_arm(a.name, q[a.q_idx])
    pose = {"world": pin.SE3.Identity()}
    parent_of = {child: (parent, xyzquat) for parent, child, xyzquat in frames.static_poses()}
    for t in json.loads(frames.transforms_json(1))["transforms"]:
        tr, ro = t["translation"], t["rotation"]
        parent_of[t["child_frame_id"]] = (t["parent_frame_id"], [tr[k] for k in "xyz"] + [ro[k] for k in "xyzw"])

    def world(frame):
        if frame not in pose:
            parent, p = parent_of[frame]
            pose[frame] = world(parent) * pin.XYZQUATToSE3(np.array(p))
        return pose[frame]

    data = cell.model.createData()
    pin.framesForwardKinematics(cell.model, data, q)
    names = {f.name: i for i, f in enumerate(cell.model.frames)}
    assert len(frames.links) == LINKS[cell_name]
    for link in frames.links:
        expected = data.oMf[names[link]]
        assert np.allclose(world(link).translation, expected.translation, atol=2e-6), link
        assert np.allclose(world(link).rotation, expected.rotation, atol=1e-5), link
    for a, tool in zip(cell.arms, cell.tool_poses(q)):
        assert np.allclose(world(f"tool/{a.name}").homogeneous, tool.homogeneous, atol=1e-5)


def test_untrusted_commands_are_skipped_and_a_lost_one_still_closes_its_step():
    cell = CellModel.load("ur5_trio")
    s = FoxgloveStream(cell)
    a0, a1, a2 = cell.arms

    def cmd(arm, step, q=None, names=None):
        # unvalidated, as from a source that does not refuse NaN the way the registry's models now do
        return JointCommand.model_construct(
            header=Header(seq=step, stamp_ns=100 + step), arm=arm.name, names=names or list(arm.joint_names),
            q=list(arm.rest_q) if q is None else q, dq=[0.0] * arm.nq, scenario="A", step=step,
        )  # fmt: skip

    first = s.feed("command", a0.name, cmd(a0, 0, q=[float("nan")] * 6), 1)
    assert [t for t, _, _ in first] == [TARGETS_TF]  # no payload target yet: the payload at home, once
    assert json.loads(first[0][1])["transforms"][0]["child_frame_id"] == "payload"
    assert s.feed("command", a1.name, cmd(a1, 0, names=["a", "b"]), 2) == []
    assert s.feed("command", "no_such_arm", cmd(a2, 0), 3) == []
    out = s.feed("command", a0.name, cmd(a0, 1), 4)  # step 0 never completed: drawn as it stands
    assert [(t, lt) for t, _, lt in out] == [(ROBOTS_TF, 2)]
    assert json.loads(out[0][1])["transforms"][0]["timestamp"] == {"sec": 0, "nsec": 100}
    assert s.skipped == {
        "command with non-finite q": 1,
        "command with other joint names": 1,
        "command of an arm not in the cell": 1,
    }
    assert [t for t, _, _ in s.finish()] == [ROBOTS_TF]
    assert "nan" not in out[0][1].decode()


def test_a_stream_wants_only_what_it_draws_from_once_the_payload_is_posed():
    """The recorder skips feeding what ``wants`` refuses: those messages would have given nothing."""
    cell = CellModel.load("ur5_trio")
    s = FoxgloveStream(cell)
    arm = cell.arms[0]
    state = JointState(
        header=Header(seq=0, stamp_ns=5), arm=arm.name, names=list(arm.joint_names), q=list(arm.rest_q),
        dq=[0.0] * arm.nq,
    )  # fmt: skip
    assert s.wants("state")  # the first message of any topic poses the payload at home
    assert [t for t, _, _ in s.feed("state", arm.name, state, 7)] == [TARGETS_TF]
    assert not s.wants("state") and not s.wants("controller") and not s.wants("planner_diagnostics")
    assert s.feed("state", arm.name, state, 8) == []
    assert s.wants("command") and s.wants("handle_target") and s.wants("payload_target")


def test_the_scene_draws_every_link_with_geometry_and_the_payload():
    cell = CellModel.load("ur5_trio")
    out = FoxgloveStream(cell).start(5, 5)
    assert [t for t, _, _ in out] == ["/foxglove/scene", STATIC_TF]
    scene = json.loads(out[0][1])
    frames = {e["frame_id"] for e in scene["entities"]}
    # the UR5's URDF draws 7 of its 11 links (the others are frames without geometry), and the payload
    assert len(frames) == 3 * 7 + 1 and "payload" in frames
    models = [m for e in scene["entities"] for m in e["models"]]
    glb = __import__("base64").b64decode(models[0]["data"])
    magic, version, length = struct.unpack_from("<III", glb)
    assert (magic, version, length) == (0x46546C67, 2, len(glb))


@needs_node
def test_an_old_log_converts_to_one_foxglove_opens_with_the_same_messages(logs, tmp_path, capsys):
    out = tmp_path / "old.foxglove.mcap"
    assert view_main(["--foxglove", str(logs["old"]), "--out", str(out)]) == 0
    assert "120 planner steps drawn" in capsys.readouterr().err
    r = check(str(out))
    assert r["ok"], r["errors"]
    assert r["steps_complete"] == 120 and r["links"] == 33
    old, new = read_log(logs["old"]), read_log(out)
    assert new.counts == old.counts and new.decode_errors == 0
    assert [m.msg for m in new.messages()] == [m.msg for m in old.messages()]
    assert [m.log_time_ns for m in new.messages()] == [m.log_time_ns for m in old.messages()]
    assert _raw(out, "command") == _raw(logs["old"], "command")
    with pytest.raises(ExportError, match="exists; give --force to replace it"):
        export(logs["old"], out)
    with pytest.raises(ExportError, match="replace its own input"):
        export(out, out, force=True)
    again = export(out, tmp_path / "again.mcap")  # a log that has the channels already: made anew, not doubled
    assert read_log(tmp_path / "again.mcap").extra_counts == new.extra_counts and again["robot_steps"] == 120


def test_a_cut_log_converts_up_to_its_last_complete_chunk(logs, tmp_path):
    data = logs["old"].read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])
    s = export(cut, tmp_path / "cut.foxglove.mcap")
    assert s["truncated"] and 0 < s["robot_steps"] < 120
    assert read_log(tmp_path / "cut.foxglove.mcap").counts == read_log(cut).counts


@needs_node
def test_the_recorder_writes_the_3d_channels_of_what_crosses_the_bus(tmp_path, logs):
    from test_recorder import NO_DROP, warm_up

    from services.recorder.service import Recorder, RecorderConfig

    source = read_log(logs["old"])
    cfg = BusConfig(rendezvous=f"tcp/127.0.0.1:{free_port()}")
    with Recorder(RecorderConfig(cell="ur5_trio", out=tmp_path / "live.mcap", bus=cfg)) as rec:
        with open_session(cfg) as session:
            warm_up(session, rec)
            pubs = {}
            for m in source.messages():
                pub = pubs.get(m.key) or pubs.setdefault(
                    m.key, TypedPublisher(session, m.topic_name, "ur5_trio", m.arm, **NO_DROP)
                )
                pub.put(m.msg)
            total = sum(source.counts.values())
            assert until(lambda: rec.stats.written == total), rec.stats
        path = rec.path
    assert rec.stats.foxglove_errors == 0
    r = check(str(path))
    assert r["ok"], r["errors"]
    assert r["steps"] == r["steps_complete"] == 120 and r["links"] == 33
    log = read_log(path)
    assert log.decode_errors == 0 and log.extra_counts[ROBOTS_TF] == 120 and log.extra_counts[TARGETS_TF] == 240


@needs_node
def test_the_live_view_serves_foxglove_messages_a_late_client_can_draw(tmp_path, logs):
    from test_recorder import NO_DROP

    from services.foxglove_view.service import FoxgloveView, FoxgloveViewConfig

    source = read_log(logs["old"])
    cfg = BusConfig(rendezvous=f"tcp/127.0.0.1:{free_port()}")
    with FoxgloveView(FoxgloveViewConfig(cell="ur5_trio", port=0, bus=cfg)) as view, open_session(cfg) as session:
        pubs = {}
        messages = list(source.messages())

        def publish(part):
            # a burst the exact frame count below needs whole: zenoh's default drops under load (40 of 43 once,
            # beside a full make test's other work)
            for m in part:
                pub = pubs.get(m.key) or pubs.setdefault(
                    m.key, TypedPublisher(session, m.topic_name, "ur5_trio", m.arm, **NO_DROP)
                )
                pub.put(m.msg)

        publish(messages[: len(messages) // 2])  # before any client connects: it must still get the standing ones
        assert until(lambda: view.stream.steps >= 1), view.stats
        want = ("/foxglove/", "teleop/ur5_trio/payload/target")
        received = asyncio.run(_foxglove_client(view.url, want, lambda: publish(messages[len(messages) // 2 :])))
    lines = tmp_path / "live.jsonl"
    lines.write_text("".join(json.dumps({"schema": s, "data": d}) + "\n" for s, d in received if s.startswith("fox")))
    r = check("--messages", str(lines))
    assert r["ok"], r["errors"]
    assert r["roots"] == ["world"] and r["models"] == 21
    assert r["foxglove_messages"]["foxglove.SceneUpdate"] == 1 and r["frames"] == 43  # links, tools, targets
    assert any(s == "PayloadTarget" for s, _ in received)


async def _foxglove_client(url: str, want: tuple[str, ...], then) -> list[tuple[str, str]]:
    """Foxglove's WebSocket protocol by hand: read the advertisement, subscribe to the channels whose topics
    start with ``want``, call ``then()``, collect (schema name, JSON text) until every channel has sent and then
    none for 3 s (stopping at the first of each, the check once saw 40 of the 43 frames; a wait, not a figure: only a
    delivery stalled over 3 s could end it early)."""
    import websockets

    out: list[tuple[str, str]] = []
    async with websockets.connect(url, subprotocols=["foxglove.sdk.v1"], max_size=None) as ws:
        channels = {}
        while not channels:
            msg = await asyncio.wait_for(ws.recv(), 10)
            if isinstance(msg, str) and json.loads(msg).get("op") == "advertise":
                channels = {c["id"]: c for c in json.loads(msg)["channels"] if c["topic"].startswith(want)}
        subs = [{"id": i, "channelId": cid} for i, cid in enumerate(channels)]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        by_sub = {s["id"]: channels[s["channelId"]] for s in subs}
        then()
        topics_seen: set[str] = set()
        while True:
            every = len(topics_seen) == len(channels)
            try:
                msg = await asyncio.wait_for(ws.recv(), 3.0 if every else 10)
            except TimeoutError:
                if every:
                    break
                raise
            if isinstance(msg, bytes) and msg[0] == 0x01:
                (sub,) = struct.unpack_from("<I", msg, 1)
                ch = by_sub[sub]
                topics_seen.add(ch["topic"])
                out.append((ch["schemaName"], msg[13:].decode()))
    return out


def test_the_live_view_logs_in_to_the_authenticated_bus_as_its_own_role(tmp_path, logs):
    """``make run``'s bus: a router with access control from the registry, where foxglove_view reads every topic
    and holds its own health token."""
    from services.foxglove_view.service import FoxgloveView, FoxgloveViewConfig
    from services.runtime.bus import HealthWatch
    from services.runtime.credentials import ensure, role_dir
    from services.runtime.router import open_router

    creds = tmp_path / "credentials"
    ensure(creds, ["foxglove_view", "planner", "launcher"])
    endpoint = f"tcp/127.0.0.1:{free_port()}"

    def login(role: str) -> BusConfig:
        return BusConfig(mode="client", connect=(endpoint,), credentials=role_dir(creds, role))

    commands = [m for m in read_log(logs["old"]).messages("command")][:30]  # ten steps of three arms
    with (
        open_router(creds, [endpoint]),
        FoxgloveView(FoxgloveViewConfig(cell="ur5_trio", port=0, bus=login("foxglove_view"))) as view,
        open_session(login("launcher")) as watcher,
        HealthWatch(watcher, "ur5_trio") as watch,
        open_session(login("planner")) as planner,
    ):
        assert watch.wait_for(lambda alive: "foxglove_view" in alive, timeout=20)
        pubs = {m.arm: TypedPublisher(planner, "command", "ur5_trio", m.arm) for m in commands}
        assert until(lambda: all(p.matching for p in pubs.values()))
        for m in commands:
            pubs[m.arm].put(m.msg)
        assert until(lambda: view.stream.steps == 10), view.stats
    assert view.stats.served == 30 and view.stats.undecodable == 0
