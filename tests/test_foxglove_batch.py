"""The 3D channels a block at a time (foxglove_scene/frame_kernel.py, the ``*_many`` paths): the same doubles as
pinocchio and the same bytes as a step at a time."""

from __future__ import annotations

import json

import numpy as np
import pinocchio as pin
import pytest

from foxglove_scene.channels import ROBOTS_TF, TARGETS_TF
from foxglove_scene.frame_kernel import rotation_quaternions
from foxglove_scene.frames import _TS, CellFrames, pose_transforms_json, pose_transforms_json_many, timestamp_json
from foxglove_scene.json_kernel import IntTemplate
from foxglove_scene.stream import FoxgloveStream
from kinematics.cell_model import CellModel

CELLS = ["ur5_trio", "yumi_pair", "ur5_trio_omni", "yumi_pair_diffdrive", "ur5_ring8"]


def _configurations(cell: CellModel, rng, n: int) -> np.ndarray:
    lo, hi = np.maximum(cell.lower, -np.pi), np.minimum(cell.upper, np.pi)
    lo, hi = np.where(np.isfinite(lo), lo, -3.0), np.where(np.isfinite(hi), hi, 3.0)
    return rng.uniform(lo, hi, size=(n, cell.nq))


@pytest.mark.parametrize("cell_name", CELLS)
def test_the_compiled_frames_are_pinocchios_bit_for_bit(cell_name, rng):
    cell = CellModel.load(cell_name)
    frames = CellFrames(cell)
    assert frames._kernel_args is not None  # every cell's joints are ones joint_kernels compiles
    qs = _configurations(cell, rng, 200)
    data = cell.model.createData()
    expected = []
    for q in qs:
        pin.forwardKinematics(cell.model, data, q)
        pin.updateFramePlacements(cell.model, data)
        expected.append(np.concatenate([pin.SE3ToXYZQUAT(data.oMf[i]) for i in frames._moving]))
    assert np.array_equal(frames.poses(qs), np.array(expected))
    frames._kernel_args = None  # pinocchio's own pass: where a cell has a joint the kernel does not cover
    assert np.array_equal(frames.poses(qs), np.array(expected))


def test_quaternions_are_eigens_on_every_branch(rng):
    rotations = [pin.SE3.Random().rotation for _ in range(3000)]
    # half turns about each axis and near them: the trace <= 0 branch, each diagonal entry the largest
    for axis in np.eye(3):
        for angle in (np.pi, np.pi - 1e-9, 2.5, -2.9):
            rotations.append(pin.AngleAxis(angle, axis).toRotationMatrix())
    rotations.append(np.eye(3))
    R = np.ascontiguousarray(rotations)
    out = np.empty((len(R), 4))
    rotation_quaternions(R, out)
    assert np.array_equal(out, np.array([pin.Quaternion(r).coeffs() for r in R]))


@pytest.mark.parametrize("cell_name", ["ur5_trio", "yumi_pair"])
def test_a_block_of_transforms_is_the_same_bytes_as_one_at_a_time(cell_name, rng):
    cell = CellModel.load(cell_name)
    block, single = CellFrames(cell), CellFrames(cell)
    qs = _configurations(cell, rng, 20)
    qs[7, 0] = np.nan  # a configuration whose forward kinematics is not finite: None, as transforms_json's
    stamps = [1_000_000_123 * k for k in range(len(qs))]
    expected = []
    for q, stamp in zip(qs, stamps):
        for a in cell.arms:
            single.set_arm(a.name, q[a.q_idx])
        expected.append(single.transforms_json(stamp))
    assert expected[7] is None and expected[6] is not None
    assert block.transforms_json_many(qs, stamps) == expected


def test_a_block_of_poses_is_the_same_bytes_as_one_at_a_time(rng):
    frames = [("world", "payload"), ("world", "target/a")]
    poses = rng.normal(size=(12, 2, 7))
    poses[3, 1, 2] = np.inf
    poses[5, 0, 3:] = 0.0  # a zero quaternion
    poses[8, 1, 4] = np.nan
    stamps = list(range(0, 12_000_000_000, 1_000_000_000))
    expected = [
        pose_transforms_json([(p, c, list(v)) for (p, c), v in zip(frames, row)], s) for row, s in zip(poses, stamps)
    ]
    assert [expected[k] is None for k in (3, 5, 8)] == [True] * 3 and expected[0] is not None
    assert pose_transforms_json_many(frames, poses, stamps) == expected


def test_steps_fed_a_block_at_a_time_give_what_feed_step_gives(rng):
    cell = CellModel.load("ur5_trio")
    by_step, by_block = FoxgloveStream(cell), FoxgloveStream(cell)
    n = 30
    qs = _configurations(cell, rng, n)
    payloads = np.hstack((rng.normal(size=(n, 3)), rng.normal(size=(n, 4))))
    targets = np.concatenate((rng.normal(size=(n, 3, 3)), rng.normal(size=(n, 3, 4))), axis=2)
    stamps = [7_000_000 * k for k in range(n)]
    expected = []
    for k in range(n):
        arm_qs = [qs[k][a.q_idx] for a in cell.arms]
        expected.append(by_step.feed_step(k, stamps[k], payloads[k].tolist(), targets[k].tolist(), arm_qs, stamps[k]))
    got = by_block.feed_steps(list(range(20)), stamps[:20], payloads[:20], targets[:20], qs[:20], stamps[:20])
    got += by_block.feed_steps(list(range(20, n)), stamps[20:], payloads[20:], targets[20:], qs[20:], stamps[20:])
    assert got == expected
    assert [t for t, _, _ in got[0]] == [TARGETS_TF, TARGETS_TF, ROBOTS_TF]
    assert by_block.steps == by_step.steps == n
    assert np.array_equal(by_block.frames.q, by_step.frames.q)  # where a later step fed message by message starts
    assert json.loads(got[-1][2][1])["transforms"][0]["timestamp"] == {"sec": 0, "nsec": stamps[-1]}


def test_an_int_template_is_filled_as_percent_formatting_fills_it(rng):
    template = '{"a":%de-6,"b%%":[%d,%d]}, "\u00e9": %d'
    ints = rng.integers(-(10**12), 10**12, size=(40, 4))
    ints[0] = [0, -1, 9, 10]
    ints[1] = [np.iinfo(np.int64).min, np.iinfo(np.int64).max, -(10**18), 10**18]
    assert IntTemplate(template).fill_many(ints) == [(template % tuple(row)).encode() for row in ints.tolist()]
    assert IntTemplate("no holes").fill_many(np.zeros((3, 0), dtype=np.int64)) == [b"no holes"] * 3
    with pytest.raises(ValueError, match="%s"):
        IntTemplate("%s")


@pytest.mark.parametrize("cell_name", ["ur5_trio", "yumi_pair"])
def test_the_moving_frames_message_is_the_percent_formatted_one(cell_name, rng):
    """The compiled filling against the string formatting it replaced, on the cell's own template."""
    cell = CellModel.load(cell_name)
    frames = CellFrames(cell)
    qs = _configurations(cell, rng, 30)
    stamps = [0, 999_999_999, 1_000_000_000] + [int(s) for s in rng.integers(0, 2**62, size=27)]
    expected = []
    for row, stamp in zip(np.rint(frames.poses(qs) * 1e6).astype(np.int64).tolist(), stamps):
        body = frames._template % tuple(row)
        expected.append(('{"transforms":[' + body.replace(_TS, timestamp_json(stamp)) + "]}").encode())
    assert frames.transforms_json_many(qs, stamps) == expected
