"""``teleop-view``: a log as a rerun recording, to scrub through a run in the rerun viewer.

    teleop-view LOG.mcap [--out LOG.rrd | --connect [URL]] [--no-meshes]
    teleop-view --foxglove LOG.mcap [--out LOG.foxglove.mcap] [--force]   (the log for Foxglove: foxglove_export.py)

What is drawn, in the cell frame (z up):
- each arm as a stick figure (its joint origins joined base to tool, from forward kinematics of the simulator's
  joint states when the log has them, else of the joint commands) with its tool frame as axes, and, where the
  robot's URDF meshes resolve, the robot itself (``<robot>/...`` entities, posed by the same kinematics);
- the payload sphere following the payload targets, with its handles fixed on it, and each arm's handle target
  as axes;
- per arm m(q) of the drawn configuration, and from the planner's diagnostics its own position residual and the
  frame time, as time series under ``plots/``.

Every entity is sent as whole-log columns (``rr.send_columns``), so a long run converts in seconds. Timelines:
``log_time`` (a timestamp for live logs, time since start for offline ones) and ``step`` (the planner step) on
everything that carries one.
"""

from __future__ import annotations

import argparse
import os
import re
import socket
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
import pinocchio as pin
import rerun as rr

from kinematics.batch_fk import MissingJoints, batch_fk, cell_configurations, joint_order
from kinematics.cell_model import Arm, CellModel, joint_chain
from kinematics.manipulability import manipulability
from kinematics.robots import urdf_path
from kinematics.rotations import matrix_to_quat
from schemas.messages import PayloadTarget, PlannerDiagnostics
from services.runtime.mcap_log import LogData, LogReadError, read_log

PROG = "teleop-view"
APP_ID = "multiarm_teleop"
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"
# Log times above this are wall-clock stamps (a live log), below it time since the run start (an offline one).
EPOCH_THRESHOLD_NS = 10**17
HANDLE_BAR_M = 0.1  # the cell gives the handle's place, not its length: drawn long enough to see its axis
ARM_COLORS = [(230, 85, 60), (60, 140, 230), (90, 190, 90), (200, 160, 40), (170, 90, 200), (60, 190, 190)]
PAYLOAD_COLOR = (200, 200, 200)
WORLD_FRAME = "tf#/world"
CONNECT_TIMEOUT_S = 3.0
PACKAGE_URI = re.compile(r'filename="package://([^/"]+)/')


class ViewError(ValueError):
    """A log the viewer cannot draw; the message names the file and why."""


@dataclass
class Track:
    """One arm's drawn configurations: from ``source`` ("state" or "command"), in the arm's joint order."""

    source: str
    t_ns: np.ndarray  # (N,)
    steps: np.ndarray | None  # (N,) planner steps, for commands
    q: np.ndarray  # (N, n)


@dataclass
class Kinematics:
    """Forward kinematics of one arm's track."""

    joints: np.ndarray  # (N, J, 3): base, every joint origin of the chain, the tool point
    tool_xyz: np.ndarray  # (N, 3)
    tool_quat: np.ndarray  # (N, 4) xyzw
    m: np.ndarray  # (N,)
    links: dict[str, tuple[np.ndarray, np.ndarray]]  # Pinocchio body frame -> (N, 3) xyz, (N, 4) xyzw


def view(
    log_path: str | Path,
    out: str | Path | None = None,
    connect: str | None = None,
    meshes: bool = True,
    force: bool = False,
) -> dict:
    """Convert ``log_path`` into a rerun recording saved to ``out`` and/or streamed to the viewer at ``connect``
    (neither: ``LOG.rrd`` beside the log). An existing ``out`` is replaced only with ``force``. Returns what was
    sent."""
    log_path = Path(log_path)
    if out is None and connect is None:
        out = log_path.with_suffix(".rrd")
    if out is not None:
        if Path(out).is_dir():
            raise ViewError(f"--out {out} is a directory; give the recording's file name")
        if Path(out).exists() and not force:
            raise ViewError(f"{out} exists; give --force to replace it (or --out another file)")
    if connect:
        check_viewer(connect)
    try:
        log = read_log(log_path)
    except LogReadError as e:
        raise ViewError(str(e)) from None
    t0 = time.perf_counter()
    rec = rr.RecordingStream(APP_ID, recording_id=f"{log_path.stem}-{os.getpid()}-{time.time_ns()}")
    sinks = ([rr.FileSink(str(out))] if out is not None else []) + ([rr.GrpcSink(connect)] if connect else [])
    rec.set_sinks(*sinks)
    try:
        summary = build(log, rec, meshes=meshes)
        rec.flush()
    except RuntimeError as e:  # rerun's flush: a viewer that is not there, a file that cannot be written
        raise ViewError(f"{log_path}: sending the recording failed: {e}") from None
    finally:
        rec.disconnect()
    summary.update(
        log=str(log_path),
        out=str(out) if out is not None else None,
        connect=connect,
        seconds=time.perf_counter() - t0,
        truncated=log.truncated,
    )
    if out is not None:
        summary["bytes"] = Path(out).stat().st_size
    return summary


def check_viewer(url: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """Fail in one line when nothing listens at ``url``: rerun's gRPC sink would otherwise retry silently and the
    final flush wait for a viewer that never comes."""
    try:
        parts = urlsplit(url)
        host, port = parts.hostname, parts.port
    except ValueError as e:
        raise ViewError(f"--connect {url}: not a URL: {e}") from None
    if not host or not port:
        raise ViewError(f"--connect {url}: the URL needs a host and a port, e.g. {DEFAULT_URL}")
    try:
        socket.create_connection((host, port), timeout=timeout).close()
    except OSError as e:
        raise ViewError(
            f"no rerun viewer at {url} ({e.strerror or type(e).__name__} within {timeout:g} s): "
            f"start one with {Path(sys.executable).parent / 'rerun'}, or write a file with --out"
        ) from None


def build(log: LogData, rec: rr.RecordingStream, meshes: bool = True) -> dict:
    """Send everything ``log`` holds to ``rec``; returns rows sent per entity and notes."""
    try:
        cell = CellModel.from_meta(log.cell_meta, log.urdf_texts or None)
    except Exception as e:  # pydantic, Pinocchio and URDF parsing each raise their own types
        raise ViewError(f"{log.path}: cannot rebuild the cell from the log's metadata: {e}") from e
    absolute = _is_wall_clock(log)
    sent: dict[str, int] = {}
    notes: list[str] = []

    def send(entity: str, t_ns, steps, columns) -> None:
        rec.send_columns(entity, _time_columns(t_ns, steps, absolute), columns)
        sent[entity] = len(t_ns)

    rec.send_recording_name(log.path.stem)
    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    rec.log("log/info", rr.TextDocument(_info_markdown(log), media_type="text/markdown"), static=True)
    colors = {a.name: ARM_COLORS[i % len(ARM_COLORS)] for i, a in enumerate(cell.arms)}

    _payload(log, cell, rec, send, colors)
    for arm, msgs, t_ns in _group(log, "handle_target"):
        rec.log(f"world/handle_targets/{arm}", rr.TransformAxes3D(0.06), static=True)
        xyz = np.array([x.pose.position.as_list() for x in msgs])
        quat = np.array([x.pose.orientation.as_list() for x in msgs])
        send(
            f"world/handle_targets/{arm}",
            t_ns,
            np.array([x.step for x in msgs]),
            rr.Transform3D.columns(translation=xyz, quaternion=quat),
        )

    tracks = _tracks(log, cell, notes)
    moved_by = _links_moved_by(cell)
    kin: dict[str, Kinematics] = {}
    for arm in cell.arms:
        track = tracks.get(arm.name)
        if track is None:
            continue
        k = _kinematics(cell, arm, track.q, moved_by[arm.name])
        kin[arm.name] = k
        base = f"world/arms/{arm.name}"
        rec.log(f"{base}/tool", rr.TransformAxes3D(0.1), static=True)
        send(
            f"{base}/tool",
            track.t_ns,
            track.steps,
            rr.Transform3D.columns(translation=k.tool_xyz, quaternion=k.tool_quat),
        )
        n, j = k.joints.shape[:2]
        rec.log(f"{base}/links", rr.LineStrips3D.from_fields(colors=[colors[arm.name]], radii=[0.012]), static=True)
        send(
            f"{base}/links",
            track.t_ns,
            track.steps,
            rr.LineStrips3D.columns(strips=list(k.joints)).partition(np.ones(n, dtype=int)),
        )
        rec.log(f"{base}/joints", rr.Points3D.from_fields(colors=[(40, 40, 40)], radii=[0.02]), static=True)
        send(
            f"{base}/joints",
            track.t_ns,
            track.steps,
            rr.Points3D.columns(positions=k.joints.reshape(-1, 3)).partition(np.full(n, j)),
        )
        send(f"plots/manipulability/{arm.name}", track.t_ns, track.steps, rr.Scalars.columns(scalars=k.m))
        rec.log(
            f"plots/manipulability/{arm.name}",
            rr.SeriesLines(colors=[colors[arm.name]], names=[f"m(q) {arm.name} ({track.source})"]),
            static=True,
        )
    _diagnostics(log, rec, send, colors)
    if meshes and kin:
        _robot_meshes(log, cell, rec, send, tracks, kin, moved_by, notes)
    return {
        "cell": cell.config.name,
        "entities": sent,
        "frames": max(sent.values(), default=0),
        "sources": {a: t.source for a, t in tracks.items()},
        "absolute_time": absolute,
        "notes": notes,
    }


def _is_wall_clock(log: LogData) -> bool:
    first = next(iter(log.messages()), None)
    return first is not None and first.log_time_ns > EPOCH_THRESHOLD_NS


def _time_columns(t_ns, steps, absolute: bool) -> list:
    t_ns = np.asarray(t_ns, dtype=np.int64)
    cols = [
        rr.TimeColumn("log_time", timestamp=t_ns.astype("datetime64[ns]"))
        if absolute
        else rr.TimeColumn("log_time", duration=t_ns.astype("timedelta64[ns]"))
    ]
    if steps is not None:
        cols.append(rr.TimeColumn("step", sequence=np.asarray(steps, dtype=np.int64)))
    return cols


def _group(log: LogData, topic_name: str):
    """(arm, messages, log times) per arm of a per-arm topic."""
    by_arm: dict[str, tuple[list, list]] = {}
    for m in log.messages(topic_name):
        if m.arm is None:
            raise ValueError(f"{topic_name!r} is not a per-arm topic")
        msgs, times = by_arm.setdefault(m.arm, ([], []))
        msgs.append(m.msg)
        times.append(m.log_time_ns)
    for arm, (msgs, times) in by_arm.items():
        yield arm, msgs, np.array(times, dtype=np.int64)


def _payload(log: LogData, cell: CellModel, rec, send, colors) -> None:
    targets = log.by_topic_as("payload_target", PayloadTarget)
    radius = cell.config.payload.diameter / 2
    rec.log("world/payload/sphere", rr.Ellipsoids3D(half_sizes=[[radius] * 3], colors=[PAYLOAD_COLOR]), static=True)
    strips, labels, strip_colors = [], [], []
    for a in cell.arms:
        h = a.handle
        centre, bar = h.translation, h.rotation[:, 0] * HANDLE_BAR_M / 2
        surface = centre / np.linalg.norm(centre) * radius
        strips += [[centre - bar, centre + bar], [surface, centre]]
        labels += [a.name, ""]
        strip_colors += [colors[a.name]] * 2
    rec.log(
        "world/payload/handles", rr.LineStrips3D(strips, colors=strip_colors, labels=labels, radii=0.008), static=True
    )
    if targets:
        xyz = np.array([m.pose.position.as_list() for m in targets])
        quat = np.array([m.pose.orientation.as_list() for m in targets])
        send(
            "world/payload",
            np.array(log.log_times("payload_target")),
            None,
            rr.Transform3D.columns(translation=xyz, quaternion=quat),
        )
    else:
        home = cell.home
        rec.log(
            "world/payload",
            rr.Transform3D(translation=home.translation, quaternion=rr.Quaternion(xyzw=matrix_to_quat(home.rotation))),
            static=True,
        )


def _diagnostics(log: LogData, rec, send, colors) -> None:
    diags = log.by_topic_as("planner_diagnostics", PlannerDiagnostics)
    if not diags:
        return
    t_ns = np.array(log.log_times("planner_diagnostics"), dtype=np.int64)
    steps = np.array([d.step for d in diags], dtype=np.int64)
    send("plots/frame_time_us", t_ns, steps, rr.Scalars.columns(scalars=[d.frame_time_us for d in diags]))
    arms = list(dict.fromkeys(a.arm for d in diags for a in d.arms))
    for arm in arms:
        rows = [(i, a) for i, d in enumerate(diags) for a in d.arms if a.arm == arm]
        idx = np.array([i for i, _ in rows])
        send(
            f"plots/solver_pos_err_mm/{arm}",
            t_ns[idx],
            steps[idx],
            rr.Scalars.columns(scalars=[a.pos_err_m * 1e3 for _, a in rows]),
        )
        rec.log(f"plots/solver_pos_err_mm/{arm}", rr.SeriesLines(colors=[colors.get(arm, PAYLOAD_COLOR)]), static=True)


def _tracks(log: LogData, cell: CellModel, notes: list[str]) -> dict[str, Track]:
    """Per arm the simulator's states if the log has them, else the planner's commands."""
    out = {}
    states = {arm: (msgs, t) for arm, msgs, t in _group(log, "state")}
    commands = {arm: (msgs, t) for arm, msgs, t in _group(log, "command")}
    for arm in cell.arms:
        source = "state" if arm.name in states else "command" if arm.name in commands else None
        if source is None:
            notes.append(f"arm {arm.name}: no joint states or commands, not drawn")
            continue
        msgs, t_ns = (states if source == "state" else commands)[arm.name]
        try:
            order = _joint_order(msgs[0].names, arm)
        except ViewError as e:
            notes.append(str(e))
            continue
        q = np.array([np.asarray(m.q)[order] for m in msgs if len(m.q) == len(m.names)], dtype=float)
        if len(q) != len(msgs):
            notes.append(
                f"arm {arm.name}: {len(msgs) - len(q)} {source} message(s) with q and names of "
                f"different lengths left out"
            )
            keep = [i for i, m in enumerate(msgs) if len(m.q) == len(m.names)]
            msgs, t_ns = [msgs[i] for i in keep], t_ns[keep]
        steps = np.array([m.step for m in msgs], dtype=np.int64) if source == "command" else None
        out[arm.name] = Track(source, t_ns, steps, q)
    return out


def _joint_order(names: list[str], arm: Arm) -> np.ndarray:
    try:
        return joint_order(names, arm)
    except MissingJoints as e:
        raise ViewError(f"arm {arm.name}: messages lack joints {e.missing}, not drawn") from None


def _links_moved_by(cell: CellModel) -> dict[str, list[int]]:
    """Per arm the body frames (links) its joints move; links no arm moves stay where the rest pose puts them."""
    model = cell.model
    chains = {a.name: set(joint_chain(model, model.frames[a.tool_frame].parentJoint)) for a in cell.arms}
    out: dict[str, list[int]] = {a.name: [] for a in cell.arms}
    for i, f in enumerate(model.frames):
        if f.type != pin.FrameType.BODY:
            continue
        support = set(joint_chain(model, f.parentJoint))
        # the arm whose chain holds all the link's joints (a YuMi's right arm, not its left, for a link of the
        # right arm, though both chains start with their mobile base's joints); else any arm that moves it
        owner = next((arm for arm, chain in chains.items() if support and support <= chain), None)
        owner = owner or next((arm for arm, chain in chains.items() if support & chain), None)
        if owner is not None:
            out[owner].append(i)
    return out


def _kinematics(cell: CellModel, arm: Arm, q_arm: np.ndarray, link_frames: list[int]) -> Kinematics:
    model = cell.model
    # a mobile base's joints sit at the floor's origin and slide: the stick starts at the robot's base instead
    chain = joint_chain(model, model.frames[arm.tool_frame].parentJoint)[arm.n_base :]
    q = cell_configurations(cell, [arm], [q_arm])
    fk = batch_fk(cell, q, frames=[arm.tool_frame, *link_frames], joints=chain, jacobian_arms=[arm])
    n = len(q_arm)
    joints = np.empty((n, len(chain) + 2, 3))
    joints[:, 0] = np.asarray(arm.base.xyz, dtype=float)
    if arm.n_base:
        joints[:, 0, :2] = q_arm[:, :2]
    joints[:, 1:-1] = fk.joint_xyz
    joints[:, -1] = fk.frame_xyz[:, 0]
    links = {
        model.frames[f].name: (fk.frame_xyz[:, 1 + li], matrix_to_quat(fk.frame_rot[:, 1 + li]))
        for li, f in enumerate(link_frames)
    }
    return Kinematics(
        joints,
        fk.frame_xyz[:, 0].copy(),
        matrix_to_quat(fk.frame_rot[:, 0]),
        manipulability(fk.jacobians[0][:, :, arm.n_base :]),
        links,
    )


def _robot_meshes(log: LogData, cell: CellModel, rec, send, tracks, kin, moved_by, notes) -> None:
    """The robots' URDF geometry, each link posed in the world by the same forward kinematics as the sticks.

    rerun's URDF importer gives every link's geometry a named frame ``<prefix><link>``; connecting each such
    frame straight to the world frame (rather than replaying the URDF's joint chain) reuses Pinocchio's FK."""
    from rerun.urdf import UrdfTree

    model = cell.model
    data = model.createData()
    pin.framesForwardKinematics(model, data, cell.rest_q)
    moving = {model.frames[f].name for frames in moved_by.values() for f in frames}
    with tempfile.TemporaryDirectory(prefix="teleop-view-") as tmp:
        for robot in cell.config.robots:
            text = log.urdf_texts.get(robot.kind)
            try:
                repo_urdf = urdf_path(robot.kind)
            except (KeyError, FileNotFoundError):
                repo_urdf = None
            if text is None:
                if repo_urdf is None:
                    notes.append(f"robot {robot.name}: no URDF in the log or the repository, no meshes")
                    continue
                text = repo_urdf.read_text()
            _add_package_paths(text, repo_urdf)
            path = Path(tmp) / f"{robot.name}.urdf"
            path.write_text(text)
            try:
                tree = UrdfTree.from_file_path(path, entity_path_prefix=robot.name, frame_prefix=f"{robot.name}/")
                # collision shapes duplicate the visuals' bytes and only clutter a replay view
                rec.send_chunks(
                    c
                    for c in tree.stream(include_joint_transforms=False)
                    if "/collision_geometries/" not in c.entity_path
                )
            except Exception as e:  # rerun's importer raises its own error types; meshes are a bonus
                notes.append(f"robot {robot.name}: URDF geometry not loaded ({type(e).__name__}: {e})")
                continue
            prefix = f"{robot.name}/"
            for i, f in enumerate(model.frames):
                if f.type != pin.FrameType.BODY or not f.name.startswith(prefix) or f.name in moving:
                    continue
                p = data.oMf[i]
                rec.log(
                    f"world/robots/{robot.name}/tf/{f.name[len(prefix) :]}",
                    rr.Transform3D(
                        translation=p.translation,
                        quaternion=rr.Quaternion(xyzw=matrix_to_quat(p.rotation)),
                        parent_frame=WORLD_FRAME,
                        child_frame=f.name,
                    ),
                    static=True,
                )
    for arm in cell.arms:
        if arm.name not in kin:
            continue
        track = tracks[arm.name]
        for name, (xyz, quat) in kin[arm.name].links.items():
            n = len(xyz)
            robot, _, link = name.partition("/")
            send(
                f"world/robots/{robot}/tf/{link}",
                track.t_ns,
                track.steps,
                rr.Transform3D.columns(
                    translation=xyz, quaternion=quat, parent_frame=[WORLD_FRAME] * n, child_frame=[name] * n
                ),
            )


def _add_package_paths(urdf: str, repo_urdf: Path | None) -> None:
    """Let rerun resolve ``package://NAME/...`` meshes: NAME is an ancestor folder of the repository's URDF."""
    if repo_urdf is None:
        return
    paths = [p for p in os.environ.get("ROS_PACKAGE_PATH", "").split(os.pathsep) if p]
    for name in set(PACKAGE_URI.findall(urdf)):
        for parent in repo_urdf.resolve().parents:
            if parent.name == name and str(parent.parent) not in paths:
                paths.append(str(parent.parent))
                break
    if paths:
        os.environ["ROS_PACKAGE_PATH"] = os.pathsep.join(paths)


def _info_markdown(log: LogData) -> str:
    lines = [f"# {log.path.name}", "", "| run | |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in sorted(log.run_meta.items())]
    lines += ["", "| key | messages |", "|---|---|"]
    lines += [f"| {k} | {n} |" for k, n in sorted(log.counts.items())]
    if log.truncated:
        lines += ["", f"**Truncated log**: {log.truncation_reason}"]
    if log.decode_errors:
        lines += ["", f"{log.decode_errors} undecodable message(s) left out"]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog=PROG, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("log", help="an MCAP log (live or offline)")
    parser.add_argument("--out", help="the .rrd file to write (default: LOG.rrd, unless --connect is given)")
    parser.add_argument(
        "--connect",
        nargs="?",
        const=DEFAULT_URL,
        metavar="URL",
        help=f"stream to a running rerun viewer (default URL {DEFAULT_URL})",
    )
    parser.add_argument("--no-meshes", action="store_true", help="stick figures only, no URDF geometry")
    parser.add_argument(
        "--foxglove",
        action="store_true",
        help="write a copy of the log with the Foxglove 3D channels instead (--out: the MCAP to write, "
        "default LOG.foxglove.mcap); for logs recorded without them",
    )
    parser.add_argument(
        "--force", action="store_true", help="replace the output if it exists (the .rrd, or with --foxglove the MCAP)"
    )
    args = parser.parse_args(argv)
    if args.foxglove:
        return _foxglove(args)
    try:
        s = view(args.log, args.out, args.connect, meshes=not args.no_meshes, force=args.force)
    except ViewError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    where = " and ".join(
        x
        for x in (
            s["out"] and f"{s['out']} ({s['bytes'] / 1e6:.1f} MB)",
            s["connect"] and f"the viewer at {s['connect']}",
        )
        if x
    )
    sources = ", ".join(f"{a} from {src}s" for a, src in s["sources"].items()) or "no arms"
    print(
        f"{PROG}: {s['log']} -> {where}: {s['frames']} frames, {len(s['entities'])} entities ({sources}) "
        f"in {s['seconds']:.1f} s",
        file=sys.stderr,
    )
    for note in s["notes"]:
        print(f"{PROG}: note: {note}", file=sys.stderr)
    return 0


def _foxglove(args) -> int:
    from .foxglove_export import ExportError, export

    if args.connect:
        print(f"{PROG}: error: --foxglove writes a file; --connect is for the rerun viewer", file=sys.stderr)
        return 2
    try:
        s = export(args.log, args.out, force=args.force)
    except ExportError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return 2
    print(
        f"{PROG}: {s['log']} -> {s['out']} ({s['bytes'] / 1e6:.1f} MB): {s['copied']} messages copied, "
        f"{s['robot_steps']} planner steps drawn, {s['foxglove_messages']} Foxglove messages "
        f"in {s['seconds']:.1f} s; open it in Foxglove (Open local file) and add a 3D panel",
        file=sys.stderr,
    )
    for note in s["notes"] + ([f"{s['dropped']} messages of other channels not copied"] if s["dropped"] else []):
        print(f"{PROG}: note: {note}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
