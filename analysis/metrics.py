"""The paper's metrics (after Rakita et al.) as pure functions on arrays; no logs, no kinematics models here.

Conventions, which the report's "Method" section repeats:
- Derivatives are backward difference quotients over the commands' own time stamps, applied repeatedly:
  v_k = (q_k - q_{k-1}) / (t_k - t_{k-1}), a_k = (v_k - v_{k-1}) / (t_k - t_{k-1}), likewise jerk. Backward,
  because the value at frame k then uses only frames up to k, as a controller would see them; the first
  ``order`` frames of a run have no value and are left out.
- Per arm and frame a derivative is the Euclidean norm of that arm's joint-derivative vector.
- Statistics pool every (frame, arm) sample of a run: mean, population standard deviation (ddof 0), min.
"""

from __future__ import annotations

import numpy as np

from kinematics.manipulability import manipulability as _manipulability

DERIVATIVE_ORDERS = {"vel": 1, "acc": 2, "jerk": 3}


def backward_derivative(x: np.ndarray, t: np.ndarray, order: int) -> np.ndarray:
    """The ``order``-th backward difference quotient of samples x (N, ...) taken at times t (N,) [s].

    Returns (N - order, ...): the value at t[order:]. On a uniform grid this is the textbook backward
    difference, exact for polynomials of degree ``order``.
    """
    x = np.asarray(x, dtype=float)
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or x.shape[0] != t.shape[0]:
        raise ValueError(f"x has {x.shape[0]} samples, t has shape {t.shape}; they must match")
    if order < 0:
        raise ValueError("order must be >= 0")
    if len(t) <= order:
        raise ValueError(f"{len(t)} samples cannot give a derivative of order {order}")
    steps = np.diff(t)
    if np.any(steps <= 0):
        k = int(np.argmax(steps <= 0)) + 1
        raise ValueError(f"time stamps must increase; sample {k} ({t[k]!r} s) does not come after {t[k - 1]!r} s")
    d = x
    for _ in range(order):
        dt = steps[-(len(d) - 1) :]
        d = np.diff(d, axis=0) / dt.reshape((-1,) + (1,) * (d.ndim - 1))
    return d


def derivative_norms(q_arms: list[np.ndarray], t: np.ndarray, order: int) -> np.ndarray:
    """(N - order, A): per frame and arm, the norm of the arm's joint-derivative vector.

    ``q_arms`` holds one (N, n_a) array of commanded joint angles per arm; arms may differ in joint count.
    ``t`` is (N,) shared stamps or (N, A), each arm's commands' own stamps.
    """
    t = np.asarray(t, dtype=float)
    t_of = (lambda i: t[:, i]) if t.ndim == 2 else (lambda i: t)
    return np.stack(
        [np.linalg.norm(backward_derivative(q, t_of(i), order), axis=1) for i, q in enumerate(q_arms)], axis=1
    )


def position_error_mm(tool_xyz: np.ndarray, target_xyz: np.ndarray) -> np.ndarray:
    """Distance [mm] between each end effector (FK of the commanded q) and its handle target, both in m.

    Shapes (..., 3) -> (...).
    """
    tool_xyz, target_xyz = np.asarray(tool_xyz, dtype=float), np.asarray(target_xyz, dtype=float)
    if tool_xyz.shape != target_xyz.shape:
        raise ValueError(f"tool positions {tool_xyz.shape} and targets {target_xyz.shape} differ in shape")
    return 1000.0 * np.linalg.norm(tool_xyz - target_xyz, axis=-1)


def manipulability(jac: np.ndarray) -> np.ndarray:
    """m = sqrt(det(J J^T)) of (..., 6, n) Jacobians restricted to one arm's joints."""
    jac = np.asarray(jac, dtype=float)
    flat = jac.reshape((-1,) + jac.shape[-2:])
    return _manipulability(flat).reshape(jac.shape[:-2])


def mean_std(x: np.ndarray) -> dict[str, float]:
    """Mean and population standard deviation over every sample (all frames and arms)."""
    x = np.asarray(x, dtype=float).ravel()
    if x.size == 0:
        return {"mean": float("nan"), "std": float("nan")}
    return {"mean": float(x.mean()), "std": float(x.std())}


def distribution(x: np.ndarray) -> dict[str, float]:
    """Mean and std, plus median, 99th percentile and max: these metrics are heavy-tailed (a branch jump of the
    IK is one frame of huge jerk), and the mean alone hides whether a run is bad throughout or in a few frames."""
    out = mean_std(x)
    x = np.asarray(x, dtype=float).ravel()
    p50, p99, top = np.percentile(x, [50, 99, 100]) if x.size else (np.nan,) * 3
    return out | {"p50": float(p50), "p99": float(p99), "max": float(top)}


def mean_std_min(x: np.ndarray) -> dict[str, float]:
    out = mean_std(x)
    x = np.asarray(x, dtype=float).ravel()
    out["min"] = float(x.min()) if x.size else float("nan")
    return out


def frame_time_stats_ms(frame_time_us: np.ndarray) -> dict[str, float]:
    """Mean, median and 99th percentile (linear interpolation between order statistics) in ms."""
    ms = np.asarray(frame_time_us, dtype=float).ravel() / 1000.0
    if ms.size == 0:
        return {"mean": float("nan"), "p50": float("nan"), "p99": float("nan")}
    p50, p99 = np.percentile(ms, [50, 99])
    return {"mean": float(ms.mean()), "p50": float(p50), "p99": float(p99)}


def run_metrics(
    t: np.ndarray,
    q_arms: list[np.ndarray],
    tool_xyz: np.ndarray,
    target_xyz: np.ndarray,
    m: np.ndarray,
    frame_time_us: np.ndarray,
) -> dict:
    """Every aggregate the report prints for one run.

    t (N,) or (N, A) command stamps [s]; q_arms per arm (N, n_a) commanded q; tool_xyz and target_xyz (N, A, 3) [m];
    m (N, A) manipulability at the commanded q; frame_time_us (N,) the planner's wall time per step.
    """
    out = {"pos_err_mm": distribution(position_error_mm(tool_xyz, target_xyz))}
    for key, order in DERIVATIVE_ORDERS.items():
        out[key] = distribution(derivative_norms(q_arms, t, order) if len(t) > order else np.empty(0))
    out["manipulability"] = mean_std_min(m) | {"p50": float(np.median(m)) if np.size(m) else float("nan")}
    out["frame_time_ms"] = frame_time_stats_ms(frame_time_us)
    return out


def payload_drift_mm(tool_xyz: np.ndarray, target_xyz: np.ndarray) -> np.ndarray:
    """(N,): per frame, how far the tools' arrangement departs from the targets' [mm]: the largest over the arms
    of |(p_a - c) - (p*_a - c*)| with c, c* the centroids of the tools and of the targets. A common offset of
    all tools (the payload lagging as a whole) is not drift; one tool moving against the others is: that is what
    strains a payload held by several arms."""
    tool_xyz, target_xyz = np.asarray(tool_xyz, dtype=float), np.asarray(target_xyz, dtype=float)
    rel = (tool_xyz - tool_xyz.mean(axis=1, keepdims=True)) - (target_xyz - target_xyz.mean(axis=1, keepdims=True))
    return 1000.0 * np.linalg.norm(rel, axis=-1).max(axis=1)


def payload_deformation_mm(tool_xyz: np.ndarray, target_xyz: np.ndarray) -> np.ndarray:
    """(N,): per frame, how far the tools' arrangement is from a rigid copy of the targets' [mm]: the largest over
    the arms of |R (p*_a - c*) - (p_a - c)| with R the rotation that fits the targets' arrangement best onto the
    tools' (Kabsch), c, c* the centroids. The payload lagging as a whole, in position or in orientation, moves the
    arrangement rigidly and is not deformation; what is left would crush or stretch a rigid payload."""
    tool_xyz, target_xyz = np.asarray(tool_xyz, dtype=float), np.asarray(target_xyz, dtype=float)
    p = tool_xyz - tool_xyz.mean(axis=1, keepdims=True)
    r = target_xyz - target_xyz.mean(axis=1, keepdims=True)
    h = np.einsum("nai,naj->nij", r, p)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", vt, u)))  # det(V U^T): no reflection
    fix = np.ones((len(h), 3))
    fix[:, 2] = np.where(d == 0, 1.0, d)
    rot = np.einsum("nji,nj,nkj->nik", vt, fix, u)  # V diag(1, 1, d) U^T
    rel = np.einsum("nij,naj->nai", rot, r) - p
    return 1000.0 * np.linalg.norm(rel, axis=-1).max(axis=1)


def limit_use(
    q_arms: list[np.ndarray],
    t: np.ndarray,
    limits: list[tuple[np.ndarray, ...]],
    bounds: list[tuple[np.ndarray, np.ndarray]] | None = None,
) -> dict[str, float]:
    """The largest |derivative| / limit over every joint and frame, for velocity, acceleration and jerk (the
    report's backward differences, per joint rather than per arm norm): above 1 a command broke a limit. With
    ``bounds`` (per arm (lower, upper), each (n_a,)) also ``position``: the largest excursion past [lower, upper]
    of any joint in any frame [rad], 0 when every command is within its joint's limits.

    ``limits`` holds per arm (v_max, a_max, j_max), each (n_a,)."""
    t = np.asarray(t, dtype=float)
    t_of = (lambda i: t[:, i]) if t.ndim == 2 else (lambda i: t)
    out = {}
    for key, order in DERIVATIVE_ORDERS.items():
        worst = float("nan")
        for i, (q, lim) in enumerate(zip(q_arms, limits)):
            if len(q) <= order:
                continue
            ratio = float(np.max(np.abs(backward_derivative(q, t_of(i), order)) / lim[order - 1]))
            worst = ratio if not worst >= ratio else worst
        out[key] = worst
    if bounds is not None:
        past = [np.max(np.maximum(lo - q, q - hi), initial=0.0) for q, (lo, hi) in zip(q_arms, bounds) if len(q)]
        out["position"] = float(max(past, default=float("nan")))
    return out


def base_motion(t: np.ndarray, arms, q_arms: list[np.ndarray]) -> dict:
    """Per mobile base (by robot name, which is the arm's on a one-arm robot; a base under two arms from the
    first one's commands): its path length [m], largest speed [m/s] and yaw rate [rad/s] between commands, and
    its largest sideways speed [m/s] across the halfway heading (a differential drive's is 0)."""
    out = {}
    stamps = t if t.ndim == 1 else t[:, 0]
    dt = np.diff(stamps)
    for arm, q in zip(arms, q_arms):
        if arm.n_base == 0 or len(q) < 2 or arm.robot in out:
            continue
        x, y, yaw = q[:, 0], q[:, 1], q[:, 2]
        dx, dy, dyaw = np.diff(x), np.diff(y), np.diff(yaw)
        mid = 0.5 * (yaw[1:] + yaw[:-1])
        sideways = np.cos(mid) * dy - np.sin(mid) * dx
        ok = dt > 0
        out[arm.robot] = {
            "kind": arm.mobile_base.kind,
            "path_m": float(np.hypot(dx, dy).sum()),
            "max_speed_m_s": float(np.max(np.hypot(dx, dy)[ok] / dt[ok], initial=0.0)),
            "max_yaw_rate_rad_s": float(np.max(np.abs(dyaw)[ok] / dt[ok], initial=0.0)),
            "max_sideways_m_s": float(np.max(np.abs(sideways)[ok] / dt[ok], initial=0.0)),
        }
    return out
