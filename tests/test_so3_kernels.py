"""The compiled log3 / Jlog3 / pose error against pinocchio's own functions, at random rotations and at the
edges of their formulas (near 0 and near pi)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from kinematics import so3_kernels

RNG = np.random.default_rng(7)


def _rotations():
    axes = RNG.normal(size=(60, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate(
        [
            RNG.uniform(0, np.pi, 30),
            [0.0, 1e-9, 1e-6, 2e-5, 1e-3, 0.5],
            np.pi - np.array([0.0, 1e-9, 1e-6, 1e-4, 5e-4, 2e-3, 0.1]),
            RNG.uniform(np.pi - 1e-2, np.pi, 17),
        ]
    )
    return [pin.exp3(a * ax) for a, ax in zip(angles, axes)]


@pytest.mark.parametrize("R", _rotations())
def test_log3_matches_pinocchio(R):
    out = np.empty(3)
    so3_kernels.log3(R, out)
    want = pin.log3(R)
    if np.linalg.norm(want) > np.pi - 1e-6:  # at pi, w and -w are the same rotation
        assert pin.exp3(out) == pytest.approx(R, abs=1e-9)
    else:
        assert out == pytest.approx(want, abs=1e-9)


@pytest.mark.parametrize("R", [r for r in _rotations() if np.linalg.norm(pin.log3(r)) < np.pi - 1e-2])
def test_jlog3_matches_pinocchio(R):
    w = pin.log3(R)
    out = np.empty((3, 3))
    so3_kernels.jlog3(w, out)
    assert out == pytest.approx(pin.Jlog3(R), rel=1e-9, abs=1e-9)


def test_pose_errors_match_the_pinocchio_expression():
    model = pin.buildSampleModelManipulator()
    data = model.createData()
    fid = model.nframes - 1
    q = pin.randomConfiguration(model)
    pin.computeJointJacobians(model, data, q)
    pin.updateFramePlacements(model, data)
    M = data.oMf[fid]
    target = pin.SE3(pin.exp3(RNG.normal(size=3)), RNG.normal(size=3))
    jl = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL)
    err, jac, jinv = np.empty((1, 6)), np.empty((6, model.nv)), np.empty((1, 3, 3))
    c = np.ascontiguousarray  # the layout the IK passes: numba compiles one version for it
    so3_kernels.pose_errors(
        c(M.rotation)[None],
        M.translation[None],
        jl[None],
        c(target.rotation.T)[None],
        target.translation[None],
        err,
        jac,
        jinv,
    )
    Rerr = target.rotation.T @ M.rotation
    assert jinv[0] == pytest.approx(pin.Jlog3(Rerr), abs=1e-12)
    assert err[0] == pytest.approx(np.r_[M.translation - target.translation, pin.log3(Rerr)], abs=1e-12)
    lwa = pin.getFrameJacobian(model, data, fid, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
    assert jac[:3] == pytest.approx(lwa[:3], abs=1e-12)
    assert jac[3:] == pytest.approx(pin.Jlog3(Rerr) @ jl[3:], abs=1e-10)
