import importlib.util
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from kinematics.trajectory import (
    HEADER,
    TRAJECTORY_DIR,
    Trajectory,
    TrajectoryError,
    load_trajectory,
    save_trajectory,
)

REPO = Path(__file__).resolve().parents[1]
NAMES = ["circle", "square", "teleop"]
RATE = 144.0
LOOP_START = 4.0  # circle and square: 0.5 s still, 3 s approach, 0.5 s still


def _generator():
    spec = importlib.util.spec_from_file_location("make_trajectories", REPO / "scripts" / "make_trajectories.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


gen = _generator()


@pytest.fixture(scope="module")
def bundled():
    return {n: load_trajectory(n) for n in NAMES}


def _speed(tr):
    return gen.smoothed_speed(tr)


def _angular_speed_deg(tr, half_window_s=0.1):
    k = round(half_window_s * RATE)
    q = tr.quat_xyzw
    dots = np.abs(np.einsum("ij,ij->i", q[2 * k :], q[: -2 * k]))
    angle = 2 * np.arccos(np.clip(dots, -1, 1))
    return np.degrees(np.pad(angle, (k, k), mode="edge")) / (2 * k / RATE)


def _runs(mask):
    """(start, length) of every run of True in mask."""
    edges = np.diff(np.r_[0, mask.astype(int), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return list(zip(starts, ends - starts))


@pytest.mark.parametrize("name", NAMES)
def test_bundled_file_is_144hz_unit_quaternions_from_identity(bundled, name):
    tr = bundled[name]
    assert tr.name == name and len(tr) > 1000
    assert tr.t[0] == 0.0
    np.testing.assert_allclose(tr.t, np.arange(len(tr)) / RATE, atol=1e-11)
    assert tr.rate_hz == pytest.approx(RATE, rel=1e-9)
    np.testing.assert_allclose(np.linalg.norm(tr.quat_xyzw, axis=1), 1.0, atol=1e-12)
    assert (np.einsum("ij,ij->i", tr.quat_xyzw[1:], tr.quat_xyzw[:-1]) > 0).all()
    assert tr.position[0].tolist() == [0.0, 0.0, 0.0]
    assert tr.quat_xyzw[0].tolist() == [0.0, 0.0, 0.0, 1.0]
    assert (np.abs(tr.position) <= [0.2 + 1e-9, 0.2 + 1e-9, 0.1]).all()


@pytest.mark.parametrize("name", ["circle", "square"])
def test_geometric_approach_goes_02_in_x_with_constant_orientation(bundled, name):
    tr = bundled[name]
    approach = tr.t <= LOOP_START
    np.testing.assert_allclose(tr.position[approach, 1:], 0.0)
    assert np.all(np.diff(tr.position[approach, 0]) >= 0)
    assert tr.position[np.searchsorted(tr.t, LOOP_START), 0] == pytest.approx(0.2)
    np.testing.assert_array_equal(tr.quat_xyzw, np.tile([0, 0, 0, 1.0], (len(tr), 1)))
    np.testing.assert_allclose(tr.position[-1], [0.2, 0, 0], atol=1e-7)
    assert _speed(tr).max() < 0.15


def test_circle_loops_twice_with_radius_02_at_constant_speed(bundled):
    tr = bundled["circle"]
    loop = tr.t >= LOOP_START
    xy = tr.position[loop, :2]
    np.testing.assert_allclose(np.linalg.norm(xy, axis=1), 0.2, atol=2e-7)
    np.testing.assert_allclose(tr.position[:, 2], 0.0)
    turned = np.unwrap(np.arctan2(xy[:, 1], xy[:, 0]))
    assert turned[-1] - turned[0] == pytest.approx(2 * 2 * np.pi, abs=1e-5)
    steps = np.linalg.norm(np.diff(xy, axis=0), axis=1) * RATE
    cruising = steps[int(2 * RATE) : -int(2 * RATE)]
    np.testing.assert_allclose(cruising, 0.1, rtol=1e-3)


def test_square_has_corners_at_02_and_abrupt_turns(bundled):
    tr = bundled["square"]
    xy = tr.position[tr.t >= LOOP_START, :2]
    np.testing.assert_allclose(np.abs(xy).max(axis=1), 0.2, atol=2e-7)  # always on the square's edge
    for corner in [(0.2, 0.2), (-0.2, 0.2), (-0.2, -0.2), (0.2, -0.2)]:
        assert np.linalg.norm(xy - corner, axis=1).min() < 1e-3
    v = np.diff(xy, axis=0)
    moving = np.linalg.norm(v, axis=1) > 1e-5
    v = v[moving] / np.linalg.norm(v[moving], axis=1)[:, None]
    # a 90 degree turn within two samples at each of 4 corners, 2 loops
    turns = np.einsum("ij,ij->i", v[2:], v[:-2]) < 0.1
    assert len(_runs(turns)) == 8
    speed = np.linalg.norm(np.diff(xy, axis=0), axis=1) * RATE
    assert np.median(speed) == pytest.approx(0.1, rel=1e-3)


def test_teleop_looks_like_a_person(bundled):
    tr = bundled["teleop"]
    assert tr.duration >= 60.0
    v = _speed(tr)
    assert 0.1 <= v.max() <= 0.8
    pauses = [n for s, n in _runs(v < 0.01) if n >= 0.5 * RATE]
    assert len(pauses) >= 8
    assert (v[: int(1.0 * RATE)] < 0.01).all()  # the still start

    ypr = np.degrees(gen.quat_to_euler_zyx(tr.quat_xyzw))
    assert np.abs(ypr[:, 0]).max() <= 30 and np.ptp(ypr[:, 0]) >= 30
    assert np.abs(ypr[:, 1:]).max() <= 10 and np.abs(ypr[:, 1:]).max() >= 4
    w = _angular_speed_deg(tr)
    assert ((w > 10) & (v < 0.01)).sum() > 0.5 * RATE  # turning in place
    assert ((w > 10) & (v > 0.05)).sum() > 0.5 * RATE  # turning while carrying

    # tremor and tracker noise while holding still: present, sub-millimetre
    k = int(0.05 * RATE)
    kernel = np.ones(2 * k + 1) / (2 * k + 1)
    smooth = np.column_stack([np.convolve(tr.position[:, i], kernel, mode="same") for i in range(3)])
    still = (v < 0.01) & (np.arange(len(tr)) >= k) & (np.arange(len(tr)) < len(tr) - k)
    jitter = (tr.position - smooth)[still]
    assert 5e-6 < jitter.std() < 5e-4 and np.abs(jitter).max() < 1e-3


def test_in_cell_frame_matches_pinocchio_composition(bundled):
    tr = bundled["teleop"]
    home_p = np.array([0.1, -0.3, 0.28])
    home_q = pin.Quaternion(pin.rpy.rpyToMatrix(0.2, -0.4, 1.1)).coeffs()  # x, y, z, w
    pos, quat = tr.in_cell_frame(home_p, home_q)
    home = pin.XYZQUATToSE3(np.r_[home_p, home_q])
    for i in np.linspace(0, len(tr) - 1, 40).astype(int):
        expected = home * pin.XYZQUATToSE3(np.r_[tr.position[i], tr.quat_xyzw[i]])
        np.testing.assert_allclose(pos[i], expected.translation, atol=1e-12)
        got = pin.Quaternion(quat[i, 3], *quat[i, :3]).toRotationMatrix()
        np.testing.assert_allclose(got, expected.rotation, atol=1e-12)


def test_save_load_round_trip_for_20k_samples(tmp_path):
    n = 20_000
    t = np.arange(n) / RATE
    ang = np.linspace(0, 0.5, n)
    quat = np.column_stack([np.zeros(n), np.zeros(n), np.sin(ang / 2), np.cos(ang / 2)])
    tr = Trajectory("big", t, np.column_stack([np.sin(t), np.cos(t), 0.01 * t]) * 0.1, quat)
    path = save_trajectory(tr, tmp_path / "big.csv")
    back = load_trajectory(path)
    assert back.name == "big" and len(back) == n
    np.testing.assert_allclose(back.position, tr.position, atol=1e-7)
    np.testing.assert_allclose(back.quat_xyzw, tr.quat_xyzw, atol=1e-8)
    positions, _ = back.in_cell_frame([0, 0, 0.3], [0, 0, 0.7071068, 0.7071068])
    assert positions.shape == (n, 3)


def test_external_csv_with_spaces_crlf_sign_flips_and_rounding_loads(tmp_path):
    path = tmp_path / "mine.csv"
    path.write_bytes(
        b"t, x, y, z, qx, qy, qz, qw\r\n"
        b"0.0, 0, 0, 0, 0, 0, 0, 1\r\n"
        b"0.1, 0.01, 0, 0, 0, 0, 0, -1.003\r\n"
        b"0.2, 0.02, 0, 0, 0, 0, 0.0998, 0.995\r\n\r\n"
    )
    tr = load_trajectory(str(path))
    assert tr.name == "mine" and len(tr) == 3 and tr.rate_hz == pytest.approx(10.0)
    np.testing.assert_allclose(np.linalg.norm(tr.quat_xyzw, axis=1), 1.0)
    assert tr.quat_xyzw[1].tolist() == [0.0, 0.0, 0.0, 1.0]  # sign made continuous, norm fixed


GOOD = ["0.0,0,0,0,0,0,0,1", "0.1,0.01,0,0,0,0,0,1", "0.2,0.02,0,0,0,0,0,1", "0.3,0.03,0,0,0,0,0,1"]


def _with_row(i, row):
    rows = list(GOOD)
    rows[i] = row
    return rows


@pytest.mark.parametrize(
    "header, rows, line, words",
    [
        ("t,x,y,z,qw,qx,qy,qz", GOOD, 1, "header"),
        (None, _with_row(1, "0.1,0.01,0,0,0,0,1"), 3, "7 columns"),
        (None, _with_row(2, "0.2,0.02,0,abc,0,0,0,1"), 4, "'abc', not a number"),
        (None, _with_row(2, "0.2,nan,0,0,0,0,0,1"), 4, "finite"),
        (None, _with_row(3, "0.3,inf,0,0,0,0,0,1"), 5, "finite"),
        (None, _with_row(2, "0.1,0.02,0,0,0,0,0,1"), 4, "does not come after"),
        (None, _with_row(3, "0.15,0.03,0,0,0,0,0,1"), 5, "does not come after"),
        (None, _with_row(1, "0.1,0.01,0,0,0,0,0,0.5"), 3, "quaternion norm"),
        (None, _with_row(2, ""), 4, "empty line"),
    ],
)
def test_bad_csv_names_file_and_line(tmp_path, header, rows, line, words):
    path = tmp_path / "bad.csv"
    path.write_text("\n".join([header or ",".join(HEADER)] + rows) + "\n")
    with pytest.raises(TrajectoryError) as err:
        load_trajectory(path)
    msg = str(err.value)
    assert str(path) in msg and f"line {line}:" in msg and words in msg, msg


@pytest.mark.parametrize(
    "text, words",
    [
        ("", "empty file"),
        (",".join(HEADER) + "\n", "0 data row(s)"),
        (",".join(HEADER) + "\n" + GOOD[0] + "\n", "1 data row(s)"),
    ],
)
def test_too_short_csv(tmp_path, text, words):
    path = tmp_path / "short.csv"
    path.write_text(text)
    with pytest.raises(TrajectoryError, match=r"short\.csv") as err:
        load_trajectory(path)
    assert words in str(err.value)


def test_unknown_name_lists_known_ones_and_missing_path_says_so(tmp_path):
    with pytest.raises(TrajectoryError, match="carry, circle, square, square2m, teleop"):
        load_trajectory("figure_eight")
    with pytest.raises(TrajectoryError, match="no such file"):
        load_trajectory(tmp_path / "nowhere.csv")
    assert isinstance(TrajectoryError("x"), ValueError)


def test_generator_reproduces_committed_files(tmp_path, capsys):
    gen.main(["--out", str(tmp_path)])
    for name in NAMES:
        assert (tmp_path / f"{name}.csv").read_bytes() == (TRAJECTORY_DIR / f"{name}.csv").read_bytes(), name
