"""The heading planner of differential-drive bases (services/planner/core/heading.py): what it makes the bases do
on their own (turn towards the motion, drive backwards rather than turn round, hold still for a millimetre,
stay on arcs and within their bounds), and the planner with the bases it drives on square2m and carry."""

import itertools

import numpy as np
import pytest

from bench.common import payload_poses
from kinematics.cell_model import CellModel
from services.planner.core.heading import CARRY_S, WIND_RAD, BaseBounds, HeadingPlanner
from services.planner.core.ik import CellIK
from services.planner.core.planner import Planner

DT = 1.0 / 144.0
# ur5_trio_diffdrive's bounds: 1.5 m/s, 2 rad/s; 1.5 m/s^2, 3 rad/s^2; jerk: those reached in 50 ms
BOUNDS = BaseBounds(*(np.array([x]) for x in (1.5, 2.0, 1.5, 3.0, 30.0, 60.0)))
LIMITS = {"velocity": np.array([1.5, 1.5, 2.0]), "acceleration": np.array([1.5, 1.5, 3.0]), "jerk": [30, 30, 60]}


def _drive(planner: HeadingPlanner, refs: np.ndarray) -> np.ndarray:
    """The base poses (N + 1, k, 3) while the handles follow ``refs`` (N, k, 2), from the planner's pose."""
    out = [planner.pose.copy()]
    for r in refs:
        out.append(planner.step(r + planner.offsets, DT))
    return np.array(out)


def _sideways(poses: np.ndarray) -> np.ndarray:
    d = np.diff(poses, axis=0)
    mid = poses[:-1, :, 2] + 0.5 * d[:, :, 2]
    return np.abs(np.cos(mid) * d[:, :, 1] - np.sin(mid) * d[:, :, 0])


def _use(poses: np.ndarray, order: int, bound) -> float:
    """The largest backward difference of ``order`` at the frame rate over its bound, per x, y, yaw."""
    d = np.diff(poses, order, axis=0) / DT**order
    return float(np.max(np.abs(d) / np.asarray(bound, dtype=float)))


def _square(side=2.0, speed=0.3, ramp=1.5) -> np.ndarray:
    """Each side from rest to rest (minimum-jerk speed ramps), as scripts/make_trajectories.py's square2m."""
    t = np.arange(int((side / speed + ramp) * 144) + 1) * DT
    tau = np.clip(t / ramp, 0, 1)
    up = speed * ramp * tau**4 * (2.5 - 3 * tau + tau**2)
    s = np.where(t < ramp, up, speed * ramp / 2 + speed * (t - ramp))
    s = np.minimum(s, side - up[::-1])
    corners = side * np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=float)
    legs = [c0 + np.outer(s / side, c1 - c0) for c0, c1 in itertools.pairwise(corners)]
    still = np.zeros((144, 2))
    return np.concatenate([still, *legs, still])[:, None, :]


def test_a_base_turns_towards_the_motion_drives_on_arcs_and_keeps_its_bounds():
    hp = HeadingPlanner(np.zeros((1, 2)), BOUNDS)
    hp.reset(np.zeros((1, 3)))
    refs = _square()
    poses = _drive(hp, refs)
    lag = np.linalg.norm(poses[1:, :, :2] - refs, axis=2)
    assert lag.max() < 0.15  # what the arm takes up while the base turns at a corner (measured 0.13 m)
    assert lag[-1].max() < 1e-3  # and caught up once the square is done
    assert _sideways(poses).max() < 1e-12  # exactly on arcs: no sideways motion at all
    assert _use(poses, 1, LIMITS["velocity"]) <= 1.0
    assert _use(poses, 2, LIMITS["acceleration"]) <= 1.0
    assert _use(poses, 3, LIMITS["jerk"]) <= 1.0
    yaw = poses[:, 0, 2]
    # each corner a quarter turn (overshooting by what it drifted while turning), the way back towards the start
    # heading where both ways are as far: never more than a quarter turn from it
    assert np.pi / 2 - 0.05 < np.abs(yaw).max() < np.pi / 2 + 0.4
    for corner in (1, 2, 3):
        mid = 144 + int((corner + 0.5) * (refs.shape[0] - 288) / 4)
        assert abs(abs(yaw[mid]) - (np.pi / 2 if corner % 2 else 0.0)) < 0.02


@pytest.mark.parametrize("advances", [0, 1, 3])
def test_advancing_between_references_leaves_the_path_as_without(advances):
    """The live service's catch-up commands between targets: the bases driven on (``advance``) for part of each
    frame. A reference's time is the time the bases drove since the one before, so the fit sees the handle's
    speed and the path is the one stepped frame by frame. (Timed by the last part alone, the fit saw the frame's
    motion over a fraction of it: the bases overshot and wove, live.)"""
    refs = _square()[: 144 + int((2.0 / 0.3 + 1.5) * 144) + 300]  # the first side, the corner, the second side
    plain = HeadingPlanner(np.zeros((1, 2)), BOUNDS)
    plain.reset(np.zeros((1, 3)))
    expected = _drive(plain, refs)
    hp = HeadingPlanner(np.zeros((1, 2)), BOUNDS)
    hp.reset(np.zeros((1, 3)))
    every, part = [hp.pose.copy()], DT / (advances + 1)
    for r in refs:
        every.append(hp.step(r + hp.offsets, part))
        every += [hp.advance(part) for _ in range(advances)]
    assert _sideways(np.array(every)).max() < 1e-12
    poses = np.array(every[:: advances + 1])  # where each frame ends
    gap = np.linalg.norm(poses[:, :, :2] - expected[:, :, :2], axis=2)
    # the same path but for where the bases stand within a frame (one frame at 0.3 m/s: 2.1 mm)
    assert gap.max() < 0.005, gap.max()
    assert np.abs(poses[:, 0, 2] - expected[:, 0, 2]).max() < 0.02


def test_a_base_drives_backwards_rather_than_turn_round():
    hp = HeadingPlanner(np.zeros((1, 2)), BOUNDS)
    hp.reset(np.zeros((1, 3)))
    refs = np.zeros((600, 1, 2))
    refs[:, 0, 0] = -0.2 * np.arange(600) * DT  # behind it, at 0.2 m/s
    poses = _drive(hp, refs)
    assert np.abs(poses[:, 0, 2]).max() < 1e-12
    assert poses[-1, 0, 0] == pytest.approx(refs[-1, 0, 0], abs=0.05)
    assert np.diff(poses[-100:, 0, 0]).max() < 0


@pytest.mark.parametrize("wind", [WIND_RAD, np.deg2rad(113.0)])
def test_a_base_following_a_circle_turns_back_rather_than_wind_past_its_bound(wind):
    """A reference circling its start (the bench's circle: 0.2 m radius at 0.1 m/s, three laps) would turn the base
    with it for ever; past its bound from its start heading (WIND_RAD, or a cell file's ``wind_deg``: a YuMi's)
    it turns the other way round and drives backwards."""
    hp = HeadingPlanner(np.zeros((1, 2)), BOUNDS, winds=np.array([wind]))
    hp.reset(np.zeros((1, 3)))
    t = np.arange(int(3 * 2 * np.pi * 0.2 / 0.1 * 144)) * DT
    refs = 0.2 * np.column_stack([np.cos(0.5 * t) - 1.0, np.sin(0.5 * t)])[:, None, :]
    poses = _drive(hp, refs)
    yaw = poses[:, 0, 2]
    assert np.abs(yaw).max() <= wind + 0.05  # where it turned back (unbounded: 17.3 rad after the three laps)
    assert yaw.max() - yaw.min() > np.pi  # it did follow the circle round, both ways
    assert _sideways(poses).max() < 1e-12
    assert _use(poses, 1, LIMITS["velocity"]) <= 1.0 and _use(poses, 2, LIMITS["acceleration"]) <= 1.0
    # the arm takes up the lag while the base turns back (measured 0.068 m; 0.063 m unbounded)
    assert np.linalg.norm(poses[1:, :, :2] - refs, axis=2).max() < 0.1


def test_a_base_at_rest_holds_its_heading_for_a_small_gap():
    hp = HeadingPlanner(np.zeros((1, 2)), BOUNDS)
    hp.reset(np.zeros((1, 3)))
    refs = np.tile([[[0.0, 0.005]]], (300, 1, 1))  # 5 mm to its left: the arm takes that, the base stays
    poses = _drive(hp, refs)
    np.testing.assert_array_equal(poses[-1], np.zeros((1, 3)))


def test_the_bases_follow_their_handles_one_by_one():
    offsets = np.array([[0.0, -0.55], [0.5, 0.3]])
    hp = HeadingPlanner(offsets, BaseBounds(*(np.repeat(getattr(BOUNDS, f), 2) for f in BOUNDS.__dataclass_fields__)))
    start = np.array([[0.0, 0.75, 0.0], [-0.6, -0.4, 0.5]])
    hp.reset(start)
    handles = start[:, :2] + offsets
    for k in range(1200):  # the first handle goes 0.3 m along y, the second stays
        h = handles.copy()
        h[0, 1] += 0.3 * min(k * DT / 3.0, 1.0)
        pose = hp.step(h, DT)
    # along y to 2 mm; across, what it drifted while turning (below MIN_SPEED * CATCH_UP_S: the arm's)
    assert abs(pose[0, 0] - start[0, 0]) < 1e-2 and abs(pose[0, 1] - (start[0, 1] + 0.3)) < 2e-3
    np.testing.assert_array_equal(pose[1], start[1])
    assert abs(abs(pose[0, 2]) - np.pi / 2) < 0.2  # it turned to drive along y (and held once at rest)


def test_for_cell_takes_the_rest_geometry_and_the_cell_files_bounds():
    cell = CellModel.load("ur5_trio_diffdrive")
    hp = HeadingPlanner.for_cell(cell)
    np.testing.assert_array_equal(hp.arms, [0, 1, 2])
    assert hp.carried == [(0,), (1,), (2,)]
    home = cell.handle_targets(cell.home)
    for i, a in enumerate(cell.arms):
        np.testing.assert_allclose(hp.offsets[i] + cell.rest_q[a.base_idx[:2]], home[i].translation[:2])
    assert hp.speed == pytest.approx(0.95 * 1.5) and hp.yaw_accel == pytest.approx(0.9 * 3.0)
    with pytest.raises(ValueError, match="no differential-drive base"):
        HeadingPlanner.for_cell(CellModel.load("ur5_trio_omni"))
    with pytest.raises(ValueError, match="positive, finite"):
        HeadingPlanner(np.zeros((1, 2)), BaseBounds(*(np.array([x]) for x in (1.5, 0.0, 1.5, 3.0, 30.0, 60.0))))
    with pytest.raises(ValueError, match="dt must be"):
        hp.step(np.zeros((3, 2)), float("nan"))
    with pytest.raises(ValueError, match="finite"):
        hp.reset(np.full((3, 3), np.inf))


@pytest.mark.parametrize("free", [False, True])
@pytest.mark.parametrize("name", ["ur5_trio_diffdrive", "yumi_pair_diffdrive"])  # one-arm blocks; a coupled one
def test_held_joints_get_no_step_and_the_compiled_system_matches_the_reference(rng, free, name):
    cell = CellModel.load(name)
    ik = CellIK(cell)
    ik.hold = cell.rest_q[ik.diff_q] + rng.normal(0, 0.1, ik.diff_q.shape)
    q = cell.rest_q + rng.normal(0, 0.05, cell.nq)
    q[ik.diff_q] = ik.hold
    poses = cell.tool_poses(q + rng.normal(0, 0.02, cell.nq))
    ev = ik.evaluate(q, np.array([p.rotation.T for p in poses]), np.array([p.translation for p in poses]))
    cost, _, step = ik.newton(ev, cell.rest_q, free)
    ik.objective_reference(ev, cell.rest_q, free)
    np.testing.assert_allclose(cost, ev.cost, rtol=1e-10)
    np.testing.assert_allclose(step, np.linalg.solve(ev.hess, -ev.grad), rtol=1e-5, atol=1e-10)
    assert np.all(step[ik.diff_q] == 0.0) and np.abs(step).max() > 1e-3
    r = ik.solve(poses, cell.rest_q, cell.rest_q, free)
    np.testing.assert_array_equal(r.q[ik.diff_q], ik.hold)  # a solve starts them at the hold and keeps them


def _replay(cell: CellModel, scenario: str, trajectory: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    planner = Planner(cell, scenario)
    planner.start()
    qs, errs, iterations = [planner.q.copy()], [], []
    for p in payload_poses(cell, trajectory):
        out = planner.step(p)
        qs.append(out.q.copy())
        errs.append(out.pos_err)
        iterations.append(out.iterations.max())
    return np.array(qs), np.array(errs), np.array(iterations)


@pytest.mark.parametrize("trajectory", ["square2m", "carry", "circle"])
def test_the_differential_drive_cell_tracks_the_long_paths_without_a_sideways_motion(trajectory):
    """circle (make bench's step-time path, 4484 frames): its bases follow the circle round, turning back at
    WIND_RAD; unbounded, each UR5's pan turned against its base to its limit and the arms lost the payload
    (145 mm mean)."""
    cell = CellModel.load("ur5_trio_diffdrive")
    qs, errs, iterations = _replay(cell, "B", trajectory)
    assert errs.mean() <= 1e-3 and np.percentile(errs, 99) <= 5e-3
    if trajectory == "circle":
        # the arms' warm start carries on their motion's change (planner.py, _start_point): measured 0.98 Newton
        # iterations a frame (ur5_trio's 0.93), 1.41 with their motion alone carried on
        assert iterations.mean() < 1.2
    for a in cell.arms:
        b = qs[:, None, a.base_idx]
        assert (_sideways(b) / DT).max() <= 1e-6  # m/s, the bound (measured 3e-14: rounding)
        assert _use(b, 1, a.velocity[:3]) <= 1.0
        assert _use(b, 2, a.acceleration[:3]) <= 1.0
        assert np.linalg.norm(b[-1, 0, :2] - b[0, 0, :2]) > (1.0 if trajectory == "carry" else -1.0)
    if trajectory == "square2m":  # round the square and back where they started, each on its own arm's side
        np.testing.assert_allclose(qs[-1][CellIK(cell).diff_q][:, :2], qs[0][CellIK(cell).diff_q][:, :2], atol=2e-3)


def test_a_base_under_two_arms_follows_the_mean_of_their_handles():
    import pinocchio as pin

    hp = HeadingPlanner(np.zeros((1, 2)), BOUNDS, arms=np.array([0]), carried=[(0, 2)])
    hp.reset(np.zeros((1, 3)))
    handles = [pin.SE3(np.eye(3), np.array(p)) for p in ([0.4, 0.2, 0.3], [9.0, 9.0, 0.0], [0.4, -0.2, 0.3])]
    for _ in range(1000):
        pose = hp.step_targets(handles, DT)
    np.testing.assert_allclose(pose[0, :2], [0.4, 0.0], atol=1e-3)  # arm 1's handle is not its
    with pytest.raises(ValueError, match="the arms of each"):
        HeadingPlanner(np.zeros((1, 2)), BOUNDS, carried=[()])


def test_the_handle_positions_drive_the_bases_as_the_targets_do():
    """``step_positions`` (the planner's: the targets' positions it solves for) takes the bases where
    ``step_targets`` does, to the bit, one-arm bases and a base under two arms alike; a non-finite or short
    positions array is refused with nothing changed."""
    import pinocchio as pin

    rng = np.random.default_rng(3)
    for arms, carried in ((np.array([0, 1]), None), (np.array([0]), [(0, 2)])):
        k = len(arms)
        a, b = (
            HeadingPlanner(
                np.zeros((k, 2)),
                BaseBounds(*(np.full(k, x) for x in (1.5, 2.0, 1.5, 3.0, 30.0, 60.0))),
                arms=arms,
                carried=carried,
            )
            for _ in range(2)
        )
        for hp in (a, b):
            hp.reset(np.zeros((k, 3)))
        for step in range(300):
            pos = np.array([[0.3, 0.1, 0.3], [0.2, -0.2, 0.3], [0.5, 0.4, 0.2]]) * (1 + 0.002 * step)
            pos += rng.normal(0, 1e-4, pos.shape)
            targets = [pin.SE3(np.eye(3), p) for p in pos]
            np.testing.assert_array_equal(a.step_targets(targets, DT), b.step_positions(pos, DT))
        before = b.pose
        bad = pos.copy()
        bad[0, 1] = np.nan
        with pytest.raises(ValueError, match="finite"):
            b.step_positions(bad, DT)
        with pytest.raises(ValueError, match="handle positions"):
            b.step_positions(pos[:1], DT)
        with pytest.raises(ValueError, match="dt must be"):
            b.step_positions(pos, float("nan"))
        np.testing.assert_array_equal(b.pose, before)


def _corner(towards: bool) -> tuple[np.ndarray, int]:
    """A base facing its handle 0.4 m ahead (+x) round square2m's first corner (along +x, then +y): the poses and
    the corner's frame."""
    hp = HeadingPlanner(np.array([[0.4, 0.0]]), BOUNDS, towards=np.array([towards]))
    hp.reset(np.zeros((1, 3)))
    refs = _square()
    leg = (len(refs) - 288) // 4
    return _drive(hp, refs[: 144 + 2 * leg]), 144 + leg


def test_a_base_facing_its_handles_turns_the_way_its_arc_drives_towards_them():
    """At the corner a quarter turn either way is as far from the start heading: by default the tie goes as rounding
    has it (clockwise, to drive backwards: the arc backs off from the handle); ``towards`` turns counter-clockwise
    to drive forwards, its arc towards the handle."""
    ahead, corner = _corner(towards=True)
    back, _ = _corner(towards=False)
    assert ahead[-1, 0, 2] == pytest.approx(np.pi / 2, abs=0.05)
    assert back[-1, 0, 2] == pytest.approx(-np.pi / 2, abs=0.05)
    x_corner = ahead[corner, 0, 0]
    assert ahead[corner:, 0, 0].min() >= x_corner - 0.01 and ahead[corner:, 0, 0].max() > x_corner + 0.05
    assert back[corner:, 0, 0].min() < x_corner - 0.05  # backing off from the handle while it turns
    for poses in (ahead, back):
        assert (_sideways(poses) / DT).max() <= 1e-6
        assert _use(poses, 1, LIMITS["velocity"]) <= 1.0
    with pytest.raises(ValueError, match="towards must say"):
        HeadingPlanner(np.zeros((1, 2)), BOUNDS, towards=np.array([True, False]))


def test_turn_tie_is_a_differential_drive_option_read_from_the_cell_file():
    from schemas.cell import MobileBaseConfig

    with pytest.raises(ValueError, match="diff_drive bases only"):
        MobileBaseConfig(kind="omni", velocity=(1, 1), acceleration=(1, 1), weight=1, turn_tie="towards_handles")
    hp = HeadingPlanner.for_cell(CellModel.load("yumi_pair_diffdrive"))
    assert hp._towards.tolist() == [True, True]
    assert HeadingPlanner.for_cell(CellModel.load("ur5_trio_diffdrive"))._towards.tolist() == [False] * 3


def test_wind_deg_is_a_differential_drive_option_read_from_the_cell_file():
    from schemas.cell import MobileBaseConfig

    with pytest.raises(ValueError, match="diff_drive bases only"):
        MobileBaseConfig(kind="omni", velocity=(1, 1), acceleration=(1, 1), weight=1, wind_deg=113)
    with pytest.raises(ValueError):  # at a quarter turn or less, the other way round may be past it too
        MobileBaseConfig(kind="diff_drive", velocity=(1, 1), acceleration=(1, 1), weight=1, wind_deg=90)
    with pytest.raises(ValueError, match="winds must be"):
        HeadingPlanner(np.zeros((1, 2)), BOUNDS, winds=np.array([0.5 * np.pi]))
    np.testing.assert_allclose(HeadingPlanner.for_cell(CellModel.load("yumi_pair_diffdrive"))._winds, np.deg2rad(113))
    np.testing.assert_array_equal(HeadingPlanner.for_cell(CellModel.load("ur5_trio_diffdrive"))._winds, WIND_RAD)


def test_a_stream_that_stops_mid_motion_leaves_the_bases_near_its_last_reference():
    """Targets that stop while the payload moves (the live planner starved of them under load, the operator's
    stream gone): the catch-up commands carry the last reference on along its fitted speed for CARRY_S at most,
    so the bases stop near it instead of driving on at the payload's last speed for as long as nothing comes
    (before: 1.50 m past it after 5 s, now 0.03 m; live, once: a base 1.38 m past the payload's end)."""
    hp = HeadingPlanner(np.zeros((1, 2)), BOUNDS)
    hp.reset(np.zeros((1, 3)))
    refs = _square()[: 144 + 600]  # still, then 600 frames along the first side: at speed (0.3 m/s)
    _drive(hp, refs)
    for _ in range(5 * 144):  # 5 s of catch-up commands, no target
        pose = hp.advance(DT)
    past = pose[0, 0] - refs[-1, 0, 0]
    assert abs(pose[0, 1]) < 1e-9
    assert 0 < past <= 0.3 * CARRY_S + 0.02, past  # what the carried reference and the base's stop take
