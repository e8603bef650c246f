"""Generate the bundled payload trajectories (trajectories/{circle,square,teleop,teleop_heldout}.csv),
deterministically.

All three are sampled at 144 Hz (t = k/144, from 0) and give the payload pose relative to the cell's home
payload pose, starting at the identity.

circle (the paper's): 0.5 s still; +0.2 m in x with a minimum-jerk profile over 3.0 s (peak 0.125 m/s);
    0.5 s still; 2 counter-clockwise loops of radius 0.2 m about home in the horizontal plane at 0.1 m/s
    (12.6 s a loop), speeding up from and slowing down to rest over 1.0 s each (minimum-jerk velocity
    ramps); 1.0 s still. Orientation constant. 31.1 s.
square (the paper's): the same approach to (0.2, 0), the middle of the right edge, then 2 counter-clockwise
    loops of the 0.4 m square centred at home (corners (+-0.2, +-0.2)) at 0.1 m/s (16 s a loop), with
    0.5 s ramps only where it starts and stops; the direction turns by 90 degrees between two samples at
    every corner, as the paper stresses. Orientation constant. 37.5 s.
teleop: 89.6 s of a simulated operator carrying the payload in VR, built from minimum-jerk
    submovements (Flash & Hogan) with skewed velocity peaks: reaches of 1-30 cm at 0.05-0.5 m/s peak,
    some carrying a rotation, in-place rotations (yaw within +-30 deg, pitch and roll within +-10 deg),
    reaches that stop short and correct, reaches that overshoot and settle, pauses of 0.5-3 s and reaches
    that blend into the next. On top: slow drift (< 0.25 Hz, ~1.5 mm rms), physiological tremor
    (8-12 Hz, ~0.06 mm rms) and tracker noise (below 20 Hz, 0.02 mm / 0.005 deg rms). Like a real
    recording it is expressed relative to its first sample, so it starts at exactly the identity, then
    holds still for 1.5 s. trajectories/README.md lists the actions and the resulting figures.
teleop_heldout: teleop's operator with another seed (HELDOUT_SEED): scenario D's held-out check, never tuned on.
carry (for mobile cells): 1.0 s still; 3 m straight along +x at 0.3 m/s with 1.5 s minimum-jerk speed ramps; on
    the way the payload turns +90 degrees about the vertical over x = 0.5..1.5 m and back to 0 over x = 2..2.8 m
    (minimum-jerk in x); 1.0 s still. 13.5 s.
square2m (for mobile cells): 1.0 s still; one counter-clockwise loop of the 2 m square with a corner at home
    ((0, 0), (2, 0), (2, 2), (0, 2)), each side from rest to rest at 0.3 m/s with 1.5 s ramps; 1.0 s still.
    Orientation constant. 34.7 s.

Usage: python scripts/make_trajectories.py [--out DIR] [--plot PNG]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
# lets the script run from a clean checkout that has not been pip-installed
sys.path.insert(0, str(REPO))

from kinematics.rotations import quat_multiply, quat_to_matrix, sign_continuous  # noqa: E402
from kinematics.trajectory import Trajectory, save_trajectory  # noqa: E402

RATE_HZ = 144.0
SEED = 5_20_2022
# teleop_heldout: the same simulated operator with another seed, generated once scenario D's parameters were
# fixed on the other three and never used to choose them (docs/results.md)
HELDOUT_SEED = 9_11_2025

APPROACH_DIST, APPROACH_TIME = 0.2, 3.0
HOLD_START, SETTLE, HOLD_END = 0.5, 0.5, 1.0
RADIUS, SIDE, LOOPS = 0.2, 0.4, 2
CIRCLE_SPEED, CIRCLE_RAMP = 0.1, 1.0
SQUARE_SPEED, SQUARE_RAMP = 0.1, 0.5

# Teleop targets stay inside this box so overshoot, drift and tremor stay inside the cells' clamp
# (+-0.2 m in x and y, +-0.1 m in z).
TELEOP_BOX = np.array([0.16, 0.16, 0.07])
YAW_MAX, TILT_MAX = np.radians(27.0), np.radians(8.0)
TELEOP_MIN_DURATION, TELEOP_START_STILL = 76.0, 1.5
# Headset trackers filter their output; white noise at 144 Hz instead would dominate any
# finite-difference jerk metric (~400 m/s^3 against ~10-30 m/s^3 from the motion itself).
TRACKER_BAND_HZ = 20.0


def samples(duration: float) -> np.ndarray:
    return np.arange(int(np.floor(duration * RATE_HZ + 1e-9)) + 1) / RATE_HZ


def min_jerk(tau):
    tau = np.clip(tau, 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)


def skewed_min_jerk(tau, skew):
    """Minimum-jerk 0->1 through a time warp that moves the velocity peak earlier (skew > 0), as in
    human reaches, while keeping zero velocity and acceleration at both ends."""
    tau = np.clip(tau, 0.0, 1.0)
    return min_jerk(tau + skew * tau * (1 - tau))


def ramp_distance(tau):
    """Distance covered, in units of speed*ramp, while the speed rises along a minimum-jerk shape."""
    tau = np.clip(tau, 0.0, 1.0)
    return tau**4 * (2.5 - 3 * tau + tau**2)


def cruise(t, length, speed, ramp):
    """Arc length at time t for a run from rest to rest at constant speed, with smooth speed ramps."""
    total = length / speed + ramp
    t = np.clip(t, 0.0, total)
    return np.where(
        t < ramp,
        speed * ramp * ramp_distance(t / ramp),
        np.where(
            t < total - ramp,
            speed * ramp / 2 + speed * (t - ramp),
            length - speed * ramp * ramp_distance((total - t) / ramp),
        ),
    )


def geometric(name: str, path_of_s, length: float, speed: float, ramp: float) -> Trajectory:
    loop_start = HOLD_START + APPROACH_TIME + SETTLE
    loop_time = length / speed + ramp
    t = samples(loop_start + loop_time + HOLD_END)
    pos = np.zeros((len(t), 3))
    pos[:, 0] = APPROACH_DIST * min_jerk((t - HOLD_START) / APPROACH_TIME)
    on_loop = t > loop_start
    pos[on_loop, :2] = path_of_s(cruise(t[on_loop] - loop_start, length, speed, ramp))
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    return Trajectory(name, t, pos, quat)


CARRY_LENGTH, CARRY_SPEED, CARRY_RAMP, CARRY_STILL = 3.0, 0.3, 1.5, 1.0
CARRY_TURNS = ((0.5, 1.5, 90.0), (2.0, 2.8, -90.0))  # (from x, to x, yaw change in degrees)
SQUARE2M_SIDE = 2.0


def carry() -> Trajectory:
    move = CARRY_LENGTH / CARRY_SPEED + CARRY_RAMP
    t = samples(CARRY_STILL + move + CARRY_STILL)
    x = cruise(t - CARRY_STILL, CARRY_LENGTH, CARRY_SPEED, CARRY_RAMP)
    yaw = sum(np.radians(d) * min_jerk((x - a) / (b - a)) for a, b, d in CARRY_TURNS)
    pos = np.column_stack([x, np.zeros_like(x), np.zeros_like(x)])
    quat = np.column_stack([np.zeros_like(x), np.zeros_like(x), np.sin(yaw / 2), np.cos(yaw / 2)])
    return Trajectory("carry", t, pos, quat)


def square2m() -> Trajectory:
    corners = SQUARE2M_SIDE * np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], dtype=float)
    side = SQUARE2M_SIDE / CARRY_SPEED + CARRY_RAMP
    t = samples(CARRY_STILL + 4 * side + CARRY_STILL)
    pos = np.zeros((len(t), 3))
    for k in range(4):
        frac = cruise(t - CARRY_STILL - k * side, SQUARE2M_SIDE, CARRY_SPEED, CARRY_RAMP) / SQUARE2M_SIDE
        pos[:, :2] += np.outer(frac, corners[k + 1] - corners[k])
    quat = np.tile([0.0, 0.0, 0.0, 1.0], (len(t), 1))
    return Trajectory("square2m", t, pos, quat)


def circle_path(s):
    a = s / RADIUS
    return RADIUS * np.column_stack([np.cos(a), np.sin(a)])


def square_path(s):
    h = SIDE / 2
    corners = np.array([[h, 0], [h, h], [-h, h], [-h, -h], [h, -h], [h, 0]])
    at = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(corners, axis=0), axis=1))])
    s = np.mod(s, at[-1])
    return np.column_stack([np.interp(s, at, corners[:, 0]), np.interp(s, at, corners[:, 1])])


class Operator:
    """Plans a person's payload motion as a list of minimum-jerk submovements of (x, y, z, yaw, pitch,
    roll); overlapping submovements add, which gives blended reaches and corrections for free."""

    def __init__(self, rng: np.random.Generator, t0: float):
        self.rng, self.t = rng, t0
        self.goal = np.zeros(6)  # where all submovements planned so far come to rest
        self.moves: list[tuple[float, float, np.ndarray, float]] = []

    def _add(self, start, duration, delta, skew=None):
        if skew is None:
            skew = self.rng.uniform(0.05, 0.3)
        self.moves.append((start, duration, np.asarray(delta, float), skew))
        self.goal = self.goal + delta

    def _duration(self, dist, v_peak, shortest=0.35):
        # an unskewed minimum-jerk move of length D in time T peaks at 1.875 D / T
        return max(shortest, 1.875 * dist / v_peak)

    def _target(self, lo, hi):
        for _ in range(100):
            dist = self.rng.uniform(lo, hi)
            az, el = self.rng.uniform(-np.pi, np.pi), self.rng.normal(0, np.radians(20))
            step = dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            target = self.goal[:3] + step
            if np.all(np.abs(target) <= TELEOP_BOX):
                return target
        return self.rng.uniform(-TELEOP_BOX, TELEOP_BOX)

    def _rotation(self, yaw_lo, yaw_hi, tilt=True):
        yaw, new = self.goal[3], self.goal[3:].copy()
        for _ in range(100):
            new[0] = self.rng.uniform(-YAW_MAX, YAW_MAX)
            if yaw_lo <= abs(new[0] - yaw) <= yaw_hi:
                break
        if tilt:
            new[1:] = self.rng.uniform(-TILT_MAX, TILT_MAX, 2)
        return new - self.goal[3:]

    def reach(self, lo, hi, v_lo, v_hi, rotate=False):
        target = self._target(lo, hi)
        step = target - self.goal[:3]
        duration = self._duration(np.linalg.norm(step), self.rng.uniform(v_lo, v_hi))
        if rotate:
            # people turn the object on the way, starting a little late and finishing about together
            start = self.t + self.rng.uniform(0.0, 0.3) * duration
            turn = self._rotation(np.radians(8), np.radians(25), tilt=self.rng.random() < 0.5)
            self._add(start, self.rng.uniform(0.7, 1.0) * duration, np.r_[0, 0, 0, turn])
        self._add(self.t, duration, np.r_[step, 0, 0, 0])
        self.t += duration

    def hesitant_reach(self):
        """Stops short and slightly off the line, hesitates, then corrects slowly."""
        target = self._target(0.12, 0.28)
        step = target - self.goal[:3]
        dist = np.linalg.norm(step)
        side = np.cross(step, [0, 0, 1])
        side = side / (np.linalg.norm(side) + 1e-12)
        first = self.rng.uniform(0.65, 0.85) * step + self.rng.uniform(-0.1, 0.1) * dist * side
        v_peak = self.rng.uniform(0.2, 0.4)
        duration = self._duration(np.linalg.norm(first), v_peak)
        self._add(self.t, duration, np.r_[first, 0, 0, 0])
        self.t += duration + self.rng.uniform(0.2, 0.45)
        rest = target - self.goal[:3]
        duration = self._duration(np.linalg.norm(rest), v_peak * self.rng.uniform(0.3, 0.5), 0.5)
        self._add(self.t, duration, np.r_[rest, 0, 0, 0], skew=self.rng.uniform(-0.1, 0.1))
        self.t += duration

    def overshoot_reach(self):
        """A fast reach past the target and a correction that starts before the reach has ended."""
        target = self._target(0.12, 0.3)
        step = target - self.goal[:3]
        dist = np.linalg.norm(step)
        over = max(0.004, self.rng.uniform(0.03, 0.07) * dist) * step / dist
        duration = self._duration(dist, self.rng.uniform(0.35, 0.5))
        self._add(self.t, duration, np.r_[step + over, 0, 0, 0], skew=self.rng.uniform(0.2, 0.35))
        start = self.t + self.rng.uniform(0.8, 0.95) * duration
        back = self.rng.uniform(0.3, 0.5)
        self._add(start, back, np.r_[-over, 0, 0, 0])
        self.t = start + back

    def rotate(self):
        """Turns the object in place, with the small translation a wrist rotation drags along and
        sometimes a few degrees of overshoot that settle."""
        turn = self._rotation(np.radians(12), np.radians(35))
        duration = self._duration(np.abs(turn).max(), np.radians(self.rng.uniform(40, 90)), 0.6)
        drag = self.rng.normal(0, 0.002, 3)
        if self.rng.random() < 0.4 and abs(self.goal[3] + turn[0] * 1.12) < np.radians(30):
            over = turn * self.rng.uniform(0.06, 0.12)
            self._add(self.t, duration, np.r_[drag, turn + over])
            start = self.t + 0.85 * duration
            self._add(start, 0.5, np.r_[0, 0, 0, -over])
            self.t = start + 0.5
        else:
            self._add(self.t, duration, np.r_[drag, turn])
            self.t += duration

    def hold(self):
        """A pause after a move; sometimes none, sometimes the next move already starts (blending)."""
        r = self.rng.random()
        if r < 0.5:
            self.t += float(np.clip(self.rng.lognormal(np.log(0.9), 0.5), 0.5, 3.0))
        elif r < 0.8:
            self.t += self.rng.uniform(0.05, 0.35)
        else:
            self.t -= self.rng.uniform(0.1, 0.2)

    def evaluate(self, t: np.ndarray) -> np.ndarray:
        out = np.zeros((len(t), 6))
        for start, duration, delta, skew in self.moves:
            out += skewed_min_jerk((t - start) / duration, skew)[:, None] * delta
        return out


def band_noise(rng, n, lo_hz, hi_hz, rms, dims=3):
    spec = np.fft.rfft(rng.standard_normal((n, dims)), axis=0)
    f = np.fft.rfftfreq(n, 1.0 / RATE_HZ)
    spec[(f < lo_hz) | (f > hi_hz)] = 0.0
    x = np.fft.irfft(spec, n=n, axis=0)
    return x * (np.asarray(rms) / x.std(axis=0))


def euler_zyx_to_quat(ang: np.ndarray) -> np.ndarray:
    """Quaternions x-y-z-w of R = Rz(yaw) Ry(pitch) Rx(roll) for rows (yaw, pitch, roll)."""
    h = ang / 2
    cz, cy, cx = np.cos(h).T
    sz, sy, sx = np.sin(h).T
    return np.column_stack(
        [
            sx * cy * cz - cx * sy * sz,
            cx * sy * cz + sx * cy * sz,
            cx * cy * sz - sx * sy * cz,
            cx * cy * cz + sx * sy * sz,
        ]
    )


def quat_to_euler_zyx(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q.T
    yaw = np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    pitch = np.arcsin(np.clip(2 * (w * y - z * x), -1, 1))
    roll = np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    return np.column_stack([yaw, pitch, roll])


def teleop(seed: int = SEED, name: str = "teleop") -> Trajectory:
    rng = np.random.default_rng(seed)
    op = Operator(rng, TELEOP_START_STILL)
    actions = {
        "reach": lambda: op.reach(0.06, 0.3, 0.15, 0.5),
        "carry_turning": lambda: op.reach(0.1, 0.3, 0.15, 0.35, rotate=True),
        "adjust": lambda: op.reach(0.01, 0.04, 0.05, 0.1),
        "hesitant": op.hesitant_reach,
        "overshoot": op.overshoot_reach,
        "rotate": op.rotate,
    }
    deck = ["reach", "reach", "carry_turning", "carry_turning", "adjust", "hesitant", "overshoot", "rotate", "rotate"]
    while op.t < TELEOP_MIN_DURATION:
        for kind in rng.permutation(deck):
            actions[kind]()
            op.hold()
    # put it back roughly where it was picked up, level, and hold it there
    back = np.r_[rng.normal(0, 0.01, 3), 0, 0, 0] - op.goal
    duration = op._duration(np.linalg.norm(back[:3]), 0.25, 1.0)
    op._add(op.t, duration, back)
    t = samples(op.t + duration + 2.0)

    n = len(t)
    motion = op.evaluate(t)
    pos = (
        motion[:, :3]
        + band_noise(rng, n, 0.02, 0.25, [0.0015, 0.0015, 0.001])
        + band_noise(rng, n, 8.0, 12.0, 0.00006)
        + band_noise(rng, n, 0.25, TRACKER_BAND_HZ, 0.00002)
    )
    ang = (
        motion[:, 3:]
        + band_noise(rng, n, 0.02, 0.25, np.radians(0.3))
        + band_noise(rng, n, 8.0, 12.0, np.radians(0.02))
        + band_noise(rng, n, 0.25, TRACKER_BAND_HZ, np.radians(0.005))
    )
    quat = euler_zyx_to_quat(ang)
    # a recording is relative to the moment of the grab, i.e. to its own first sample
    q0_conj = quat[0] * [-1, -1, -1, 1]
    rel_pos = (pos - pos[0]) @ quat_to_matrix(quat[0])
    rel_quat = sign_continuous(quat_multiply(q0_conj, quat))
    rel_pos[0], rel_quat[0] = 0.0, [0.0, 0.0, 0.0, 1.0]

    ypr = np.degrees(quat_to_euler_zyx(rel_quat))
    if np.any(np.abs(rel_pos) > [0.2, 0.2, 0.1]) or np.abs(ypr[:, 0]).max() > 30 or np.abs(ypr[:, 1:]).max() > 10:
        raise RuntimeError("teleop trajectory leaves the workspace; change the seed or the limits")
    return Trajectory(name, t, rel_pos, rel_quat)


def build_all() -> list[Trajectory]:
    return [
        geometric("circle", circle_path, LOOPS * 2 * np.pi * RADIUS, CIRCLE_SPEED, CIRCLE_RAMP),
        geometric("square", square_path, LOOPS * 4 * SIDE, SQUARE_SPEED, SQUARE_RAMP),
        teleop(),
        teleop(HELDOUT_SEED, "teleop_heldout"),
        carry(),
        square2m(),
    ]


def smoothed_speed(traj: Trajectory, half_window_s: float = 0.1) -> np.ndarray:
    k = max(1, round(half_window_s * traj.rate_hz))
    p = np.pad(traj.position, ((k, k), (0, 0)), mode="edge")
    return np.linalg.norm(p[2 * k :] - p[: -2 * k], axis=1) / (2 * k / traj.rate_hz)


def plot(trajs: list[Trajectory], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        4, len(trajs), figsize=(5 * len(trajs), 13), squeeze=False, gridspec_kw={"height_ratios": [1.6, 1, 1, 1]}
    )
    for col, tr in zip(axes.T, trajs):
        ax = col[0]
        sc = ax.scatter(tr.position[:, 0], tr.position[:, 1], c=tr.t, s=1, cmap="viridis")
        ax.plot(0, 0, "k+", ms=10)
        ax.set(
            title=f"{tr.name}: {tr.duration:.1f} s, {len(tr)} samples",
            xlabel="x [m]",
            ylabel="y [m]",
            xlim=(min(-0.25, tr.position[:, 0].min() - 0.1), max(0.25, tr.position[:, 0].max() + 0.1)),
            ylim=(min(-0.25, tr.position[:, 1].min() - 0.1), max(0.25, tr.position[:, 1].max() + 0.1)),
            aspect="equal",
        )
        fig.colorbar(sc, ax=ax, label="t [s]", shrink=0.8)
        for i, axis in enumerate("xyz"):
            col[1].plot(tr.t, tr.position[:, i], lw=0.8, label=axis)
        col[1].set(ylabel="position [m]")
        col[1].legend(loc="upper right", fontsize=8)
        col[2].plot(tr.t, smoothed_speed(tr), lw=0.8, color="k")
        col[2].set(ylabel="speed [m/s] (0.2 s window)")
        ypr = np.degrees(quat_to_euler_zyx(tr.quat_xyzw))
        for i, axis in enumerate(["yaw", "pitch", "roll"]):
            col[3].plot(tr.t, ypr[:, i], lw=0.8, label=axis)
        col[3].set(ylabel="orientation [deg]", xlabel="t [s]", ylim=(-35, 35))
        col[3].legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv: list[str] | None = None) -> list[Path]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=REPO / "trajectories", help="directory for the CSV files")
    ap.add_argument("--plot", type=Path, help="also write a PNG of the three trajectories here")
    args = ap.parse_args(argv)
    trajs = build_all()
    written = [save_trajectory(tr, args.out / f"{tr.name}.csv") for tr in trajs]
    for tr, p in zip(trajs, written):
        print(f"{p}: {len(tr)} samples, {tr.duration:.2f} s, peak speed {smoothed_speed(tr).max():.3f} m/s")
    if args.plot:
        plot(trajs, args.plot)
        print(f"{args.plot}: plot")
    return written


if __name__ == "__main__":
    main()
