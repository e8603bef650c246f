"""An arm against its own links three or more joints apart, and against its own base (kinematics/arm_contact.py's
``own_link_capsules``, inside kinematics/self_contact.py's check): the tables see only links two joints apart, so
before this a UR5 could fold its wrist_3 into its own forearm or base and every check passed. Checked here against
coal's exact meshes (an independent measure): a walk into such a fold is refused before the meshes touch, in the
contract a consumer follows; the planner turns a solution whose straight way goes through the arm's own links by
whole turns of its joints where the way round is clear (the upside-down attack's flipped arm); every bundled UR5
cell starts clear; a YuMi has no such pairs (its capsules overlap its body's where it works)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest
from test_self_contact import _mesh_model

from kinematics.arm_contact import OWN_JOINTS_APART, own_link_capsules
from kinematics.cell_model import CellModel
from kinematics.command_check import CommandCheck
from kinematics.self_contact import SelfContact
from schemas.cell import CELLS_DIR
from services.planner.core.planner import Planner
from services.planner.service import PlannerService, PlannerServiceConfig

coal = pin.coal
CELL = "ur5_trio"
STEP_NS = round(1e9 / 144)
# ur5_0 folded: its wrist_3 in its forearm (coal: 0 mm), every tabulated pair 11.7 mm or more apart all the way
FOLD = np.array([-1.2, -3.14, -2.57, 1.01, -2.53, 2.16])
# ur5_0 as the upside-down attack left it live (flipped: pan and lift near a turn), its grasp's solution then with
# wrist_2 at -4.87 rad: the straight way there takes wrist_3 through the forearm
FLIPPED = np.array([6.05, -5.99, -1.81, 2.33, -2.42, -3.07])


@pytest.fixture(scope="module")
def ur5() -> CellModel:
    return CellModel.load(CELL)


@pytest.fixture(scope="module")
def meshes():
    """coal's distance between two of a UR5's links' meshes at the arm's own q."""
    model, data, geom, gdata = _mesh_model("ur5")
    objs = geom.geometryObjects
    index = {o.name.rsplit("_", 1)[0]: i for i, o in enumerate(objs)}

    def distance(q_arm: np.ndarray, x: str, y: str) -> float:
        pin.updateGeometryPlacements(model, data, geom, gdata, q_arm)
        a, b = index[x], index[y]
        ta = coal.Transform3s(gdata.oMg[a].rotation, gdata.oMg[a].translation)
        tb = coal.Transform3s(gdata.oMg[b].rotation, gdata.oMg[b].translation)
        return coal.distance(objs[a].geometry, ta, objs[b].geometry, tb, coal.DistanceRequest(), coal.DistanceResult())

    return distance


def test_a_ur5s_links_three_joints_apart_and_its_base_are_watched_and_a_yumis_are_not(ur5):
    caps = own_link_capsules(ur5)
    joints = {a.name: list(a.joint_names) for a in ur5.arms}
    assert caps.n_pairs == 201 and caps.pair_self.all()
    for i, j, arm in zip(caps.pair_i, caps.pair_j, caps.pair_arm):
        name = ur5.arms[arm].name
        assert {int(caps.arm[i]), int(caps.arm[j])} - {-1} == {arm}  # one arm's, or that arm and its own base
        assert caps.names[i].split("/")[0] == caps.names[j].split("/")[0] == name
        depth = [0 if caps.arm[c] < 0 else joints[name].index(ur5.model.names[int(caps.joint[c])].split("/")[1]) + 1
                 for c in (i, j)]  # fmt: skip
        assert abs(depth[0] - depth[1]) >= OWN_JOINTS_APART
    own = SelfContact(ur5)
    assert own.watched and own.n_pairs == 15 and own.capsules is not None and own.capsules.min_distance == 0.003
    yumi = SelfContact(CellModel.load("yumi_pair"))
    assert yumi.capsules is None and not yumi.watched


def test_every_ur5_cell_starts_clear_of_its_far_own_links():
    checked = 0
    for path in sorted(CELLS_DIR.glob("*.yaml")):
        cell = CellModel.load(path.stem)
        far = SelfContact(cell).capsules
        if far is None:
            assert all(a.kind == "yumi" for a in cell.arms), path.stem
            continue
        planner = Planner(cell, "B")
        planner.start()
        for q in (cell.rest_q, planner.q):
            assert far.distances(q).min() > 0.02, path.stem  # 27 mm or more: forearm and wrist_3
        checked += 1
    assert checked == 4


def test_a_walk_folding_the_wrist_into_the_forearm_is_refused_before_the_meshes_touch(ur5, meshes):
    """ur5_0 walked from rest straight to FOLD, 0.02 rad a command: the tables' pairs stay 11 mm or more apart all
    the way (before, every command passed), the meshes of forearm and wrist_3 touch at its end; the consumer's
    check refuses the walk where it would bring their capsules under 3 mm, naming the pair; every command it
    accepted keeps the meshes 3 mm or more apart."""
    a = ur5.arms[0]
    check = CommandCheck(ur5, ur5.rest_q)
    own = SelfContact(ur5)
    start = ur5.rest_q[a.q_idx]
    assert meshes(FOLD, "forearm_link", "wrist_3_link") == 0.0
    n = int(np.ceil(np.abs(FOLD - start).max() / 0.02))
    refused = None
    for k in range(1, n + 1):
        q_arm = start + (FOLD - start) * k / n
        q = ur5.rest_q.copy()
        q[a.q_idx] = q_arm
        assert own.distances(q)[:5].min() > 0.011  # ur5_0's tabulated pairs: nothing for them to refuse
        v = check(a.name, a.joint_names, q_arm.tolist())
        if not v.accepted:
            refused = (k, v)
            break
        assert meshes(q_arm, "forearm_link", "wrist_3_link") >= 0.003
    assert refused is not None, "the fold passed"
    k, v = refused
    assert v.reason == "self_contact" and "ur5_0's own forearm_link_" in v.detail and "wrist_3_link_" in v.detail
    assert 0.6 * n < k < n and check.refused == {"self_contact": 1}, (k, n, v.detail)


def test_the_planner_turns_a_solution_whose_way_goes_through_the_arms_own_links(ur5, meshes):
    """From FLIPPED with home targets: the grasp's solution turns wrist_2 -2.4 -> -4.9 rad, a way through the
    forearm (coal: 0 mm over half of it); the planner holds the arm off its own links once, turns the solution by
    a whole turn of wrist_2 (the same grasp) and the commands get there round the other side, every one passing
    the consumer's check, the meshes apart all the way."""
    q0 = ur5.rest_q.copy()
    q0[ur5.arms[0].q_idx] = FLIPPED
    for arm in ur5.arms[1:]:
        q0[arm.q_idx] = np.array([-0.22, -1.37, 1.95, -2.92, -1.41, -0.16])  # on their grasp
    svc = PlannerService(PlannerServiceConfig(cell=CELL, scenario="D"), cell=ur5)
    svc.settle(q0, payload=ur5.home, stamp_ns=0)
    check = CommandCheck(ur5, q0)
    a = ur5.arms[0]
    way = [FLIPPED + (svc.planner.q[a.q_idx] - FLIPPED) * t for t in np.linspace(0.0, 1.0, 21)]
    straight = [meshes(q, "forearm_link", "wrist_3_link") for q in way]
    assert sum(d == 0.0 for d in straight) >= 8, straight  # where the commands went before the capsule pairs
    commands = []
    for k in range(1, 144 * 5 + 1):
        svc.planner.step(ur5.home, 1 / 144, svc._base_dt(k * STEP_NS))
        q, _, _ = svc.next_command(k * STEP_NS)
        commands.append(q)
        for arm in ur5.arms:
            v = check(arm.name, arm.joint_names, q[arm.q_idx].tolist())
            assert v.accepted, (k, arm.name, v.reason, v.detail)
    assert svc.commands.turns == 1 and svc.self_contact_holds <= 3
    assert np.abs(commands[-1] - svc.planner.q).max() < 2e-3  # back on the solution within 5 s (D moves on)
    assert abs(svc.planner.q[a.q_idx[4]] - (-4.87 + 2 * np.pi)) < 0.05  # wrist_2 turned: 1.41 rad
    clear = min(meshes(q[a.q_idx], "forearm_link", "wrist_3_link") for q in commands[::4])
    assert clear > 0.003, clear


def test_a_turn_of_the_solution_must_be_whole_turns(ur5):
    planner = Planner(ur5, "B")
    planner.start()
    q = planner.q.copy()
    for bad in (np.full(ur5.nq, 0.5), np.full(ur5.nq, np.nan), np.zeros(3)):
        with pytest.raises(ValueError, match="whole turns"):
            planner.turned(bad)
    far = np.zeros(ur5.nq)
    far[0] = 4 * np.pi  # two turns take the pan past its 2 pi
    with pytest.raises(ValueError, match="within their limits"):
        planner.turned(far)
    shift = np.zeros(ur5.nq)
    shift[4] = -2 * np.pi if q[4] > 0 else 2 * np.pi  # within its +-2 pi
    planner.turned(shift)
    np.testing.assert_array_equal(planner.q, q + shift)
