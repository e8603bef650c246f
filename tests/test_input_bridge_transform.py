"""The bridge's rigid transforms in plain floats against the same arithmetic on rotation matrices."""

from __future__ import annotations

import numpy as np
import pytest

from services.input_bridge.transform import Transform, quat_mul, quat_rotate, unit_quat


def _random(rng) -> Transform:
    q = rng.normal(size=4)
    return Transform.from_quat(q, rng.uniform(-2, 2, size=3))


def test_composition_inverse_and_rotation_agree_with_matrices():
    rng = np.random.default_rng(3)
    for _ in range(200):
        a, b = _random(rng), _random(rng)
        ab = a @ b
        assert np.allclose(ab.rotation, a.rotation @ b.rotation, atol=1e-14)
        assert np.allclose(ab.translation, a.rotation @ b.translation + a.translation, atol=1e-14)
        inv = a.inverse()
        assert np.allclose(inv.rotation, a.rotation.T, atol=1e-14)
        assert np.allclose((a @ inv).translation, 0.0, atol=1e-14)
        v = rng.normal(size=3)
        assert np.allclose(quat_rotate(a.q, tuple(v)), a.rotation @ v, atol=1e-14)


def test_quaternions_are_unit_with_w_non_negative_and_matrices_round_trip():
    rng = np.random.default_rng(4)
    for _ in range(200):
        t = _random(rng)
        for q in (t.q, (t @ _random(rng)).q, t.inverse().q):
            assert q[3] >= 0.0 and np.linalg.norm(q) == pytest.approx(1.0, abs=1e-14)
        again = Transform(t.rotation, t.translation)
        assert np.allclose(again.q, t.q, atol=1e-14) and again.t == t.t
    assert unit_quat((0.0, 0.0, 0.0, -2.0)) == (-0.0, -0.0, -0.0, 1.0)
    assert quat_mul((0.0, 0.0, 0.0, 1.0), (0.1, 0.2, 0.3, 0.9)) == (0.1, 0.2, 0.3, 0.9)


def test_to_pose_keeps_the_hemisphere_and_the_transform_is_immutable():
    t = Transform.from_quat((0.0, 0.0, 0.6, 0.8), (1.0, 2.0, 3.0))
    assert t.to_pose().orientation.as_list() == pytest.approx([0.0, 0.0, 0.6, 0.8])
    flipped = t.to_pose(like_quat=[0.0, 0.0, -0.6, -0.8]).orientation.as_list()
    assert flipped == pytest.approx([0.0, 0.0, -0.6, -0.8])
    assert t.to_pose().position.as_list() == [1.0, 2.0, 3.0]
    with pytest.raises(AttributeError):
        t.q = (0.0, 0.0, 0.0, 1.0)
