"""Offline replay end to end: short trajectories through the planner into real MCAP logs, read back."""

import re
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
from mcap.reader import make_reader

from kinematics.cell_model import CellModel
from kinematics.trajectory import Trajectory, load_trajectory, save_trajectory
from schemas.topics import resolve, topic
from services.planner.core.planner import Planner
from services.planner.replay import ReplayError, main, replay
from services.planner.replay_messages import check_message
from services.runtime.mcap_log import read_log

REPO = Path(__file__).resolve().parents[1]
CELL = "ur5_trio"
SECONDS = 2.0


def _command_q(log) -> dict[str, np.ndarray]:
    return {arm: np.array([c.q for c in cmds]) for arm, cmds in log.by_arm("command").items()}


@pytest.fixture(scope="module")
def short_csv(tmp_path_factory) -> Path:
    """The first 2 s of circle: still at home, then the start of the +x approach."""
    full = load_trajectory("circle")
    n = int(SECONDS * 144) + 1
    cut = Trajectory("circle_2s", full.t[:n].copy(), full.position[:n].copy(), full.quat_xyzw[:n].copy())
    return save_trajectory(cut, tmp_path_factory.mktemp("traj") / "circle_2s.csv")


@pytest.fixture(scope="module")
def ur5_trio() -> CellModel:
    return CellModel.load(CELL)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, short_csv):
    out = tmp_path_factory.mktemp("logs")
    return {sc: (replay(short_csv, CELL, sc, out / f"{sc}.mcap", progress=False), out / f"{sc}.mcap") for sc in "ABC"}


@pytest.mark.parametrize("scenario", "ABC")
def test_log_has_every_topic_per_arm_with_one_message_a_frame(runs, scenario, short_csv, ur5_trio):
    summary, path = runs[scenario]
    traj = load_trajectory(short_csv)
    n = len(traj)
    assert summary["frames"] == n and summary["scenario"] == scenario and summary["bytes"] == path.stat().st_size
    log = read_log(path)
    assert not log.truncated and log.decode_errors == 0
    arms = [a.name for a in ur5_trio.arms]
    expected = {topic("payload_target").key(CELL), topic("planner_diagnostics").key(CELL)}
    expected |= {topic(t).key(CELL, a) for t in ("handle_target", "command") for a in arms}
    assert set(log.counts) == expected
    assert all(c == n for c in log.counts.values())
    assert log.run_meta == {
        "scenario": scenario,
        "regularization": "rest",
        "trajectory": "circle_2s",
        "input": str(short_csv),
        "input_kind": "csv",
        "cell": CELL,
        "rate_hz": "144",
        "frames": str(n),
        "source": "offline",
        "theta_m": "0.0001",
        "dt": "0.007",
        "warm_start": "extrapolate",
        "limiter": "off",
    }
    assert log.cell_meta == ur5_trio.meta() and log.urdf_texts == ur5_trio.urdf_texts()

    stamps = np.round(traj.t * 1e9).astype(int).tolist()
    for key in expected:
        msgs = [m for m in log.messages() if m.key == key]
        assert [m.msg.header.seq for m in msgs] == list(range(n)), key
        assert [m.msg.header.stamp_ns for m in msgs] == stamps, key
        assert [m.log_time_ns for m in msgs] == stamps, key

    targets = log.by_topic("payload_target")
    assert {t.source for t in targets} == {"replay"}
    positions, _ = traj.in_cell_frame(ur5_trio.home.translation, pin.Quaternion(ur5_trio.home.rotation).coeffs())
    np.testing.assert_allclose([t.pose.position.as_list() for t in targets], positions, atol=1e-12)

    k = n - 1  # a frame away from home: each handle target is the payload pose times the arm's grasp
    payload = pin.XYZQUATToSE3(np.array(targets[k].pose.as_list()))
    for arm, want in zip(arms, ur5_trio.handle_targets(payload)):
        got = log.by_topic("handle_target", arm=arm)[k]
        assert got.arm == arm and got.step == k
        assert pin.XYZQUATToSE3(np.array(got.pose.as_list())).isApprox(want, 1e-9)

    for a in ur5_trio.arms:
        cmds = log.by_topic("command", arm=a.name)
        assert all(c.names == list(a.joint_names) and c.scenario == scenario and c.arm == a.name for c in cmds)
        assert [c.step for c in cmds] == list(range(n))
        q = np.array([c.q for c in cmds])
        np.testing.assert_allclose(np.array([c.dq for c in cmds])[1:], np.diff(q, axis=0) * 144.0, atol=1e-9)
        assert np.all(np.abs(q - a.rest_q) < np.pi)  # settled near rest, no branch flip in 2 s

    diags = log.by_topic("planner_diagnostics")
    assert [d.step for d in diags] == list(range(n))
    assert all([x.arm for x in d.arms] == arms and d.scenario == scenario for d in diags)
    assert all(x.pos_err_m < 1e-3 and x.manipulability > 0 for d in diags for x in d.arms)
    steps = {x.manip_step for d in diags for x in d.arms}
    if scenario in "AB":
        assert steps == {"none"}
    else:
        assert steps <= {"none", "plus", "minus"}


@pytest.mark.parametrize("limited", [False, True])
def test_every_message_is_what_its_validated_model_writes(short_csv, tmp_path, limited):
    """The replay writes JSON it builds without models: each message must be byte for byte what pydantic writes
    of it after validation, so the log reads as the live planner's (and as the replay's of before)."""
    path = tmp_path / "D.mcap"
    replay(short_csv, CELL, "D", path, progress=False, limit_commands=limited)
    checked = Counter()
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages():
            if channel.topic.startswith("/"):
                continue  # the Foxglove channels: test_foxglove.py
            name = resolve(channel.topic)[0].name
            check_message(name, message.data)
            checked[name] += 1
    n = len(load_trajectory(short_csv))
    assert checked == {"payload_target": n, "handle_target": 3 * n, "command": 3 * n, "planner_diagnostics": n}


def test_two_runs_give_identical_commands(runs, short_csv, tmp_path):
    again = tmp_path / "C2.mcap"
    replay(short_csv, CELL, "C", again, progress=False)
    first, second = read_log(runs["C"][1]), read_log(again)
    assert first.by_topic("command") == second.by_topic("command")
    assert first.by_topic("handle_target") == second.by_topic("handle_target")
    assert first.by_topic("payload_target") == second.by_topic("payload_target")


def test_replaying_a_log_reproduces_its_payload_targets(runs, tmp_path):
    src_summary, src = runs["A"]
    out = tmp_path / "from_log.mcap"
    s = replay(src, None, "A", out, progress=False)  # the cell comes from the log
    assert s["input_kind"] == "mcap" and s["cell"] == CELL and s["frames"] == src_summary["frames"]
    original, again = read_log(src), read_log(out)
    assert again.by_topic("payload_target") == original.by_topic("payload_target")
    assert again.run_meta["trajectory"] == "circle_2s" and again.run_meta["input_kind"] == "mcap"
    assert float(again.run_meta["rate_hz"]) == pytest.approx(144.0)
    # Same targets, same cell, same scenario: the commands come out the same too.
    for arm, q in _command_q(original).items():
        np.testing.assert_allclose(_command_q(again)[arm], q, atol=1e-12)


def test_log_of_one_cell_replayed_on_another_moves_about_that_cells_home(runs, tmp_path):
    out = tmp_path / "on_yumi.mcap"
    replay(runs["B"][1], "yumi_pair", "B", out, progress=False)
    src, log = read_log(runs["B"][1]), read_log(out)
    yumi = CellModel.load("yumi_pair")
    assert log.cell == "yumi_pair" and set(log.by_arm("command")) == {a.name for a in yumi.arms}
    src_home = CellModel.load(CELL).home
    for a, b in zip(src.by_topic("payload_target"), log.by_topic("payload_target")):
        rel_a = src_home.actInv(pin.XYZQUATToSE3(np.array(a.pose.as_list())))
        rel_b = yumi.home.actInv(pin.XYZQUATToSE3(np.array(b.pose.as_list())))
        assert rel_a.isApprox(rel_b, 1e-9)


def test_another_rate_resamples_the_trajectory(short_csv, tmp_path):
    s = replay(short_csv, CELL, "A", tmp_path / "72.mcap", progress=False, rate=72.0)
    log = read_log(tmp_path / "72.mcap")
    n = int(SECONDS * 72) + 1
    assert s["frames"] == n and log.run_meta["rate_hz"] == "72"
    stamps = [t.header.stamp_ns for t in log.by_topic("payload_target")]
    assert stamps == [round(k / 72.0 * 1e9) for k in range(n)]


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"input": "spiral"}, "unknown trajectory 'spiral'"),
        ({"cell": "ur5_quartet"}, "no cell named 'ur5_quartet'"),
        ({"scenario": "E"}, "unknown scenario 'E'"),
        ({"cell": None}, "needs --cell"),
        ({"input": "missing.mcap"}, "no such file"),
        ({"rate": -1.0}, "positive"),
    ],
)
def test_bad_input_is_refused_before_anything_is_written(kwargs, message, short_csv, tmp_path):
    args = {"input": short_csv, "cell": CELL, "scenario": "A", "out": tmp_path / "x.mcap"} | kwargs
    with pytest.raises(ReplayError, match=message):
        replay(**args, progress=False)
    assert list(tmp_path.iterdir()) == []


def test_main_reports_bad_input_in_one_line_with_exit_code_2(tmp_path, capsys):
    for argv in (
        ["spiral", "--cell", CELL, "--scenario", "A", "--out", str(tmp_path / "x.mcap")],
        ["circle", "--cell", "nowhere", "--scenario", "A", "--out", str(tmp_path / "x.mcap")],
    ):
        assert main(argv) == 2
        err = capsys.readouterr().err.strip()
        assert err.startswith("teleop-replay: error: ") and "\n" not in err
    with pytest.raises(SystemExit) as e:
        main(["circle", "--cell", CELL, "--scenario", "E", "--out", str(tmp_path / "x.mcap")])
    assert e.value.code == 2


def _cli() -> list[str]:
    script = Path(sys.executable).parent / "teleop-replay"
    return [str(script)] if script.exists() else [sys.executable, "-m", "services.planner.replay"]


@pytest.mark.slow
def test_cli_as_a_subprocess(short_csv, tmp_path):
    out = tmp_path / "cli.mcap"
    ok = subprocess.run(
        _cli() + [str(short_csv), "--cell", CELL, "--scenario", "B", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert ok.returncode == 0, ok.stderr
    assert "frames" in ok.stderr.strip().splitlines()[-1] and str(out) in ok.stderr
    assert len(read_log(out).by_topic("command")) == 3 * (int(SECONDS * 144) + 1)

    bad = subprocess.run(
        _cli() + ["spiral", "--cell", CELL, "--scenario", "B", "--out", str(tmp_path / "b.mcap")],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=120,
    )
    assert bad.returncode == 2
    assert "Traceback" not in bad.stderr
    assert bad.stderr.strip().splitlines() == [bad.stderr.strip()]
    assert "unknown trajectory 'spiral'" in bad.stderr


def test_warm_start_option_reaches_the_planner_and_the_log(tmp_path, short_csv):
    out = tmp_path / "previous.mcap"
    assert (
        main(
            [
                str(short_csv),
                "--cell",
                CELL,
                "--scenario",
                "C",
                "--out",
                str(out),
                "--warm-start",
                "previous",
                "--no-progress",
            ]
        )
        == 0
    )
    assert read_log(out).run_meta["warm_start"] == "previous"
    with pytest.raises(ReplayError, match="unknown warm start 'guess'; choose one of previous, extrapolate"):
        replay(short_csv, CELL, "C", tmp_path / "x.mcap", warm_start="guess", progress=False)
    assert not (tmp_path / "x.mcap").exists()


def test_a_live_replay_process_loads_no_kinematics_library():
    """Publishing a log's targets needs neither Pinocchio nor numba (nor the offline replay's module)."""
    probe = (
        "import sys, services.planner.live_replay; "
        "print(sorted(m for m in ('pinocchio', 'numba', 'services.planner.replay') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, timeout=60, cwd=REPO)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


def test_limited_commands_stay_within_every_joint_limit_and_say_so(short_csv, tmp_path, ur5_trio):
    """Scenario D through the acceleration- and jerk-limiter: the log says so, every command's backward
    differences (from the settled start, at rest) are within the cell's per-joint limits, and the planner's own
    solutions are what the diagnostics' lag is measured against."""
    from analysis.metrics import backward_derivative

    out = tmp_path / "d_limited.mcap"
    summary = replay(short_csv, CELL, "D", out, progress=False, limit_commands=True)
    log = read_log(out)
    assert log.run_meta["limiter"] == "on" and log.run_meta["scenario"] == "D"
    diags = log.by_topic("planner_diagnostics")
    assert all(d.limiter_lag_rad is not None and d.limiter_lag_rad >= 0 for d in diags)
    v, a, j = ur5_trio.joint_limits()
    q = _command_q(log)
    t = np.array([c.header.stamp_ns for c in log.by_arm("command")[ur5_trio.arms[0].name]]) * 1e-9
    for arm in ur5_trio.arms:
        qa = q[arm.name]
        for order, lim in ((1, v), (2, a), (3, j)):
            d = backward_derivative(qa, t, order)
            assert np.max(np.abs(d) / lim[arm.q_idx]) <= 1.0 + 1e-6, (arm.name, order)
    assert summary["limited_frames"] >= 0


def test_a_cell_without_limits_cannot_limit_commands(short_csv, tmp_path):
    import yaml

    from schemas.cell import CELLS_DIR

    data = yaml.safe_load((CELLS_DIR / "ur5_trio.yaml").read_text())
    for robot in data["robots"]:
        for arm in robot["arms"]:
            arm.pop("limits", None)
    cell_file = tmp_path / "no_limits.yaml"
    cell_file.write_text(yaml.safe_dump(data))
    with pytest.raises(ReplayError, match="limits"):
        replay(short_csv, str(cell_file), "B", tmp_path / "x.mcap", progress=False, limit_commands=True)
    assert not (tmp_path / "x.mcap").exists()


def test_the_pink_peer_replays_into_a_log_of_its_own(short_csv, tmp_path):
    from analysis.pink_peer import PinkPlanner

    out = tmp_path / "pink.mcap"
    summary = replay(short_csv, CELL, "A", out, progress=False, planner_factory=PinkPlanner)
    log = read_log(out)
    assert summary["scenario"] == "pink" and log.run_meta["scenario"] == "pink"
    cmds = log.by_arm("command")
    assert all(c.scenario == "pink" for arm in cmds.values() for c in arm)
    diags = log.by_topic("planner_diagnostics")
    bound = np.deg2rad(45.0)
    assert all(abs(a.free_angle_rad) <= bound + 1e-3 for d in diags for a in d.arms)


_WALL_CLOCK = re.compile(rb'"(frame_time_us|solve_time_us)":[-0-9.eE+]+')


def _messages(path: Path) -> list[tuple]:
    """Every message of every channel (the Foxglove ones too), the diagnostics' wall-clock times masked."""
    with open(path, "rb") as f:
        return [
            (c.topic, m.log_time, m.sequence, _WALL_CLOCK.sub(b"t", m.data))
            for _, c, m in make_reader(f).iter_messages(log_time_order=False)
        ]


def test_the_writer_process_writes_the_log_the_planners_process_would(short_csv, tmp_path):
    separate, local = tmp_path / "separate.mcap", tmp_path / "local.mcap"
    a = replay(short_csv, CELL, "D", separate, progress=False, limit_commands=True)
    b = replay(short_csv, CELL, "D", local, progress=False, limit_commands=True, separate_writer=False)
    assert a["messages"] == b["messages"] == 8 * a["frames"]
    assert _messages(separate) == _messages(local)
    assert read_log(separate).metadata == read_log(local).metadata


class _NaNAt:
    """The planner, except that frame ``k``'s manipulability is NaN: the writer must refuse that frame."""

    def __init__(self, cell: CellModel, k: int):
        self.planner, self.k, self.n = Planner(cell, "B"), k, 0
        self.scenario, self.regularization = "B", self.planner.regularization
        self.manip, self.warm_start = self.planner.manip, self.planner.warm_start

    def start(self):
        return self.planner.start()

    def step(self, payload, dt):
        out = self.planner.step(payload, dt)
        self.n += 1
        if self.n - 1 == self.k:
            out.manipulability = np.full_like(out.manipulability, np.nan)
        return out


@pytest.mark.parametrize("separate", [True, False])
def test_a_frame_the_writer_refuses_ends_the_run_with_its_number_and_no_log(short_csv, tmp_path, separate):
    out = tmp_path / "nan.mcap"
    with pytest.raises(ReplayError, match=r"frame 260: diagnostics of .* not finite"):
        replay(
            short_csv,
            CELL,
            "B",
            out,
            progress=False,
            planner_factory=lambda cell: _NaNAt(cell, 260),
            separate_writer=separate,
        )
    assert not out.exists() and not list(tmp_path.glob(".nan.mcap.*"))
