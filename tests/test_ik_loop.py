"""The compiled solve (core/ik_loop.py, kinematics/joint_kernels.py) changes no result: pinocchio's joint pass
compiled gives its placements and Jacobian to the bit on every cell, and the planner with the compiled Newton loop
gives the Python reference loop's solutions, iterations and errors to the bit over the committed trajectories, in
every scenario, on fixed and mobile cells (the paper's A/B/C results must not move)."""

import numpy as np
import pinocchio as pin
import pytest

from kinematics.cell_model import CellModel
from kinematics.joint_kernels import JointTables, joint_jacobians
from kinematics.tool_frames import ToolFrames
from kinematics.trajectory import load_trajectory
from services.planner.core.ik import CellIK, FreeAngleTerms
from services.planner.core.planner import Planner

ALL_CELLS = ("ur5_trio", "yumi_pair", "ur5_ring8", "ur5_trio_omni", "yumi_pair_omni", "ur5_trio_diffdrive")
DT = 1.0 / 144.0


@pytest.mark.parametrize("name", ALL_CELLS)
def test_the_compiled_joint_pass_is_pinocchios_to_the_bit(name):
    cell = CellModel.load(name)
    model, data = cell.model, cell.model.createData()
    t = JointTables.of(model)
    assert t is not None, "every cell's joints are ones the compiled pass covers"
    rng = np.random.default_rng(7)
    lo, hi = np.maximum(cell.lower, -10.0), np.minimum(cell.upper, 10.0)
    n = model.njoints
    for k in range(300):
        # within the limits, and far outside them (a trial point before its clip, a seed's noise)
        q = rng.uniform(lo, hi) if k % 2 else rng.uniform(-7.0, 7.0, model.nq)
        o_rot, o_trans, J = np.zeros((n, 3, 3)), np.zeros((n, 3)), np.zeros((6, model.nv))
        joint_jacobians(q, t.parent, t.kind, t.idx_q, t.rot, t.trans, o_rot, o_trans, J)
        pin.computeJointJacobians(model, data, q)
        for i in range(1, n):
            assert np.array_equal(o_rot[i], data.oMi[i].rotation)
            assert np.array_equal(o_trans[i], data.oMi[i].translation)
        assert np.array_equal(J, data.J)


def test_a_joint_the_pass_does_not_cover_keeps_pinocchio(cell, rng):
    """A model with a joint the pass does not compile has no tables (its tools and IK keep pinocchio's pass and
    the Python loop); on a covered model the compiled tool frames are pinocchio's pass's, bit for bit."""
    model = pin.Model()
    model.addJoint(0, pin.JointModelSpherical(), pin.SE3.Identity(), "ball")
    assert JointTables.of(model) is None
    # and the tool frames on a covered model give what pinocchio's own pass gives, bit for bit
    ik = CellIK(cell)
    compiled = ToolFrames(cell.model, ik.frames, ik.arm_start, ik.arm_stop, list(ik.blocks.columns))
    plain = ToolFrames(cell.model, ik.frames, ik.arm_start, ik.arm_stop, list(ik.blocks.columns))
    plain.joints = None
    for _ in range(50):
        q = rng.uniform(np.maximum(cell.lower, -np.pi), np.minimum(cell.upper, np.pi))
        for x, y in zip(compiled.compute(q), plain.compute(q)):
            assert np.array_equal(x, y)


def _run(name: str, scenario: str, trajectory: str, frames: int, compiled: bool) -> dict[str, np.ndarray]:
    cell = CellModel.load(name)
    traj = load_trajectory(trajectory)
    p, quat = traj.in_cell_frame(cell.home.translation, pin.Quaternion(cell.home.rotation).coeffs())
    planner = Planner(cell, scenario, reseed_after=14)
    assert planner.ik.compiled
    if not compiled:  # the code as it was: pinocchio's pass and the Python loop
        planner.ik.compiled = False
        planner.ik.tools.joints = None
    out: dict[str, list] = {k: [] for k in ("q", "iterations", "pos_err", "rot_err", "free_angle", "m", "choice")}
    out["q"].append(planner.start().copy())
    for pos, qu in list(zip(p, quat))[:frames]:
        s = planner.step(pin.XYZQUATToSE3(np.concatenate([pos, qu])), DT)
        for key, x in (
            ("q", s.q),
            ("iterations", s.iterations),
            ("pos_err", s.pos_err),
            ("rot_err", s.rot_err),
            ("free_angle", s.free_angle),
            ("m", s.manipulability),
            ("choice", s.manip_choice),
        ):
            out[key].append(np.array(x, copy=True))
    return {k: np.array(v) for k, v in out.items()}


CASES = (
    [("ur5_trio", s, "teleop", 300) for s in "ABCD"]
    + [("yumi_pair", s, "teleop", 300) for s in "ABCD"]
    + [
        ("ur5_trio", "D", "circle", 200),
        ("yumi_pair", "B", "square", 200),
        ("ur5_trio_omni", "D", "teleop", 120),
        ("yumi_pair_omni", "B", "teleop", 120),
        ("ur5_trio_diffdrive", "C", "teleop", 120),
        # a coupled block with its base held: the curvature and the Newton system skip the held columns
        ("yumi_pair_diffdrive", "B", "teleop", 120),
        ("yumi_pair_diffdrive", "D", "teleop", 120),  # D leaves the curvature out of a held base's block
    ]
)


@pytest.mark.parametrize(("name", "scenario", "trajectory", "frames"), CASES)
def test_the_compiled_loop_gives_the_reference_loops_results_to_the_bit(name, scenario, trajectory, frames):
    fast = _run(name, scenario, trajectory, frames, compiled=True)
    ref = _run(name, scenario, trajectory, frames, compiled=False)
    for key in ref:
        assert np.array_equal(fast[key], ref[key]), f"{key} differs"


def test_the_compiled_loop_is_used_where_it_covers_the_objective():
    """An objective with log m evaluated at every trial point (D's linearize: false candidate) is the reference
    loop's; the compiled one takes every other solve, and both agree there too (given the same terms)."""
    cell = CellModel.load("yumi_pair")
    ik = CellIK(cell)
    assert ik.compiled
    planner = Planner(cell, "B")
    q = planner.start()
    targets = cell.handle_targets(cell.home)
    A = len(cell.arms)
    terms = FreeAngleTerms(np.full(A, 0.5), np.full(A, 0.1), 0.01, tangent=(q, np.linspace(-1, 1, cell.nq)))
    r_fast = ik.solve(targets, q + 0.01, q, True, terms=terms)
    ref = CellIK(cell, compiled=False)
    r_ref = ref.solve(targets, q + 0.01, q, True, terms=terms)
    assert np.array_equal(r_fast.q, r_ref.q) and np.array_equal(r_fast.iterations, r_ref.iterations)
    per_point = FreeAngleTerms(np.full(A, 0.5), np.full(A, 0.1), 0.01)
    r1 = ik.solve(targets, q + 0.01, q, True, terms=per_point)
    r2 = ref.solve(targets, q + 0.01, q, True, terms=per_point)
    assert r1.evaluation.logm is not None  # the reference loop's evaluation, with log m at the solution
    assert np.array_equal(r1.q, r2.q)
