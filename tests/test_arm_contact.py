"""Arm against arm (kinematics/arm_contact.py): the pairs between different arms' capsules (and an arm and another
robot's base) have coal's distances; the command contract refuses a command bringing two arms under the minimum
and closer, and passes one leading them apart, in the simulator's inbox, where pybullet shows the arms it let
through clear of each other; the cell file's settings are validated and a bad one names its field."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pybullet
import pytest
from test_capsules import _coal_capsule, _world_segments

from kinematics.arm_contact import ArmContact
from kinematics.cell_model import CellModel
from kinematics.command_check import CommandCheck
from schemas.cell import CellFileError, load_cell_file
from schemas.messages import Header, JointCommand
from services.simulator.service import CommandInbox
from services.simulator.world import World

coal = pin.coal


@pytest.mark.parametrize("name", ["ur5_trio", "yumi_pair", "ur5_trio_omni", "yumi_pair_diffdrive"])
def test_inter_arm_distances_are_coals(name):
    cell = CellModel.load(name)
    contact = ArmContact(cell)
    caps = contact.caps
    rng = np.random.default_rng(7)
    lo, hi = cell.model.lowerPositionLimit, cell.model.upperPositionLimit
    compared = 0
    for _ in range(8):
        q = np.clip(cell.rest_q + rng.uniform(-1.0, 1.0, cell.nq), lo, hi)
        d = contact.distances(q)
        a, b = _world_segments(contact.model, q)
        for p, (i, j) in enumerate(contact.pairs_of(None)):
            g1, t1 = _coal_capsule(a[i], b[i], caps.radius[i])
            g2, t2 = _coal_capsule(a[j], b[j], caps.radius[j])
            ref = coal.distance(g1, t1, g2, t2, coal.DistanceRequest(), coal.DistanceResult())
            if ref > 1e-4 or d[p] > 1e-4:  # coal's depth of an overlap is its own estimate: apart only
                assert d[p] == pytest.approx(ref, abs=1e-6), (contact.names[p], q)
                compared += 1
        for arm in cell.arms:  # an arm's own subset: the same distances
            mine = contact.distances(q, arm.name)
            rows = [contact.names.index(f"{caps.names[i]}-{caps.names[j]}") for i, j in contact.pairs_of(arm.name)]
            assert np.array_equal(mine, d[rows])
    assert compared > 1000


def _pair_owners(contact: ArmContact) -> list[tuple[tuple[str, int], tuple[str, int]]]:
    """Each pair's two capsules as (robot, arm index or -1 for a base)."""
    caps = contact.caps
    return [tuple((caps.names[c].split("/", 1)[0], int(caps.arm[c])) for c in p) for p in contact.pairs_of(None)]


def test_the_pairs_are_between_arms_and_other_robots_bases():
    yumi = _pair_owners(ArmContact(CellModel.load("yumi_pair")))
    assert (("yumi_a", 0), ("yumi_a", 1)) in yumi  # two arms of one YuMi
    assert (("yumi_a", -1), ("yumi_b", 2)) in yumi  # an arm against another YuMi's body
    for (r1, a1), (r2, a2) in yumi:
        assert a1 != a2  # never two links of one arm, nor two fixed bodies
        assert r1 != r2 or (a1 >= 0 and a2 >= 0)  # never an arm against its own robot's body
    trio = _pair_owners(ArmContact(CellModel.load("ur5_trio")))
    assert all(r1 != r2 and (a1 >= 0 or a2 >= 0) for (r1, a1), (r2, a2) in trio)
    assert (("ur5_0", -1), ("ur5_1", 1)) in trio  # an arm against another UR5's base
    omni = _pair_owners(ArmContact(CellModel.load("ur5_trio_omni")))  # moving bases: also against each other
    assert (("ur5_0", -1), ("ur5_1", -1)) in omni


def _stretched_towards_ur5_1(cell: CellModel) -> tuple[np.ndarray, float]:
    """ur5_0 and ur5_1 stretched out level (shoulder lift and elbow 0), ur5_1 panned 30 deg: ur5_0's pan walks
    its upper arm into ur5_1's wrist as it goes from -1.9 rad up to -1.4 (the capsules overlap there)."""
    q = cell.rest_q.copy()
    for a in cell.arms[:2]:
        q[a.q_idx[1]] = q[a.q_idx[2]] = 0.0
    q[cell.arms[1].q_idx[0]] = np.pi / 6
    q[cell.arms[0].q_idx[0]] = -1.9
    return q, 0.02  # a pan step [rad]


def _sweep(put, q: np.ndarray, arm, step: float, n: int) -> tuple[np.ndarray, int]:
    """Pan ``arm`` by ``step`` a command until one is refused; the last accepted arm q, the commands accepted."""
    mine = q[arm.q_idx].copy()
    for k in range(n):
        nxt = mine.copy()
        nxt[0] += step
        if not put(nxt):
            return mine, k
        mine = nxt
    raise AssertionError("never refused")


def test_the_check_refuses_a_command_bringing_two_arms_too_close_and_passes_one_leading_them_apart():
    cell = CellModel.load("ur5_trio")
    q0, step = _stretched_towards_ur5_1(cell)
    check = CommandCheck(cell, q0)
    a0 = cell.arms[0]
    names = list(a0.joint_names)
    last, k = _sweep(lambda q: check(a0.name, names, q.tolist()).accepted, q0, a0, step, 40)
    assert k > 5 and check.refused == {"too_close": 1}
    q = q0.copy()
    q[a0.q_idx] = last
    d = check.contact.distances(q)
    assert d.min() >= check.contact.min_distance  # it stopped before the minimum, not after
    nxt = last.copy()
    nxt[0] += step
    v = check(a0.name, names, nxt.tolist())
    assert v.reason == "too_close" and "ur5_0" in v.detail and "ur5_1" in v.detail and "mm" in v.detail
    back = last.copy()
    back[0] -= step
    assert check(a0.name, names, back.tolist()).accepted  # apart: always passes
    # once under the minimum (a start there), no closer is fine and closer is not
    under = q0.copy()
    under[a0.q_idx[0]] = -1.45
    assert ArmContact(cell).distances(under).min() < 0.02
    check = CommandCheck(cell, under)
    same = under[a0.q_idx].copy()
    assert check(a0.name, names, same.tolist()).accepted
    same[0] += 0.01
    assert check(a0.name, names, same.tolist()).reason == "too_close"
    same[0] -= 0.03
    assert check(a0.name, names, same.tolist()).accepted
    assert not CommandCheck(cell, under, arm_contact=False)(a0.name, names, (same + 0.03).tolist()).reason


def test_the_simulators_inbox_refuses_ur5_0_driven_into_ur5_1_and_pybullet_shows_them_apart():
    cell = CellModel.load("ur5_trio")
    q0, step = _stretched_towards_ur5_1(cell)
    inbox = CommandInbox(cell, q0)
    seq = iter(range(1, 10_000))
    now = iter(np.arange(1, 10_000) * 0.01)

    def put(arm, q) -> bool:
        h = Header(seq=next(seq), stamp_ns=1)
        msg = JointCommand(header=h, arm=arm.name, names=list(arm.joint_names), q=list(q), dq=[0.0] * arm.nq,
                           scenario="A", step=1)  # fmt: skip
        return inbox.put(msg, arm.name, now=next(now))

    a0, a1 = cell.arms[0], cell.arms[1]
    last, _ = _sweep(lambda q: put(a0, q), q0, a0, step, 40)
    assert inbox.rejected == {"too_close": 1} and "too_close" in (inbox.last_refusal or "")
    assert np.array_equal(inbox.get(a0.name), last)  # it holds the last applied
    # ur5_1 driven into ur5_0 (its pan back towards it) is refused too; leading ur5_0 away passes
    _sweep(lambda q: put(a1, q), q0, a1, step, 40)
    assert inbox.rejected == {"too_close": 2}
    back = last.copy()
    back[0] -= step
    assert put(a0, back)
    q = q0.copy()
    q[a0.q_idx] = last
    q[a1.q_idx] = inbox.get(a1.name) if inbox.get(a1.name) is not None else q0[a1.q_idx]
    with World(cell, gravity=False) as world:  # the arms the inbox let through, as pybullet's meshes
        world.reset(q)
        b0, b1 = world.arms[0].body, world.arms[1].body
        pybullet.performCollisionDetection(physicsClientId=world.client)
        assert not pybullet.getContactPoints(b0, b1, physicsClientId=world.client)
        gap = min(p[8] for p in pybullet.getClosestPoints(b0, b1, 0.5, physicsClientId=world.client))
        assert gap > 0.0
        world.reset(np.where(np.isin(np.arange(cell.nq), a0.q_idx[:1]), -1.25, q))  # where it was kept from
        pybullet.performCollisionDetection(physicsClientId=world.client)
        assert pybullet.getContactPoints(b0, b1, physicsClientId=world.client)  # the meshes do touch there


def test_a_bad_arm_contact_setting_names_its_field(tmp_path):
    base = load_cell_file("ur5_trio").model_dump(mode="json")
    for bad, words in [
        ({"min_distance_m": 0}, ["arm_contact.min_distance_m", "greater than 0"]),
        ({"min_distance_m": 2.0}, ["arm_contact.min_distance_m", "less than or equal to 0.5"]),
        ({"links": {"ur5": ["forearm_link", "elbow_link"]}}, ["arm_contact", "'elbow_link'", "links"]),
        ({"links": {"abb": []}}, ["arm_contact.links.abb"]),
        ({"colour": "red"}, ["arm_contact.colour", "Extra inputs"]),
    ]:
        path = tmp_path / "bad.yaml"
        path.write_text(__import__("yaml").safe_dump({**base, "arm_contact": {**base["arm_contact"], **bad}}))
        with pytest.raises(CellFileError) as err:
            load_cell_file(path)
        assert all(w in str(err.value) for w in words), (bad, str(err.value))
    cfg = load_cell_file("ur5_trio")
    cfg = cfg.model_copy(update={"arm_contact": cfg.arm_contact.model_copy(update={"exclude": [("ur5_0/x", "y")]})})
    with pytest.raises(ValueError, match=r"arm_contact.exclude: no watched capsule 'ur5_0/x'"):
        ArmContact(CellModel(cfg))


def test_an_excluded_pair_is_left_out_and_only_it():
    cfg = load_cell_file("yumi_pair")
    pair = ("yumi_a/gripper_l_base", "yumi_a/gripper_r_base")
    full = ArmContact(CellModel(cfg))
    cfg = cfg.model_copy(update={"arm_contact": cfg.arm_contact.model_copy(update={"exclude": [pair]})})
    fewer = ArmContact(CellModel(cfg))
    assert set(full.names) - set(fewer.names) == {"-".join(pair)}


@pytest.mark.slow
def test_no_pair_of_any_cell_is_under_its_minimum_at_rest_or_at_the_home_grasp():
    """The rule for pairs in contact by design: none is left out silently. Every bundled cell starts clear (at
    rest, where the simulator starts, and at the settled grasp), so ``arm_contact.exclude`` is empty in all."""
    from schemas.cell import CELLS_DIR
    from services.planner.core.planner import Planner

    for path in sorted(CELLS_DIR.glob("*.yaml")):
        cell = CellModel.load(path.stem)
        contact = ArmContact(cell)
        assert not cell.config.arm_contact.exclude
        for where, q in (("rest", cell.rest_q), ("home grasp", Planner(cell, "D").start())):
            d = contact.distances(q)
            k = int(np.argmin(d))
            assert d[k] > contact.min_distance, (path.stem, where, contact.names[k], d[k])


def test_what_the_planners_check_lets_through_every_consumer_takes_in_any_order():
    """The planner checks every arm's next command together and each arm's alone against the others at either
    command, so a consumer applying them one at a time, in either order, refuses none (a refused arm would lag
    the others and the planner). Random steps of both arms about the stretched pose near contact."""
    cell = CellModel.load("ur5_trio")
    contact = ArmContact(cell)
    q, _ = _stretched_towards_ur5_1(cell)
    q[cell.arms[0].q_idx[0]] = -1.52  # capsules ~31 mm apart: the minimum's edge
    rng = np.random.default_rng(2)
    passed = held = 0
    for _ in range(300):
        nxt = q.copy()
        for a in cell.arms[:2]:  # the pans drift towards each other
            nxt[a.q_idx[:3]] += rng.normal(0.0, 0.01, 3) + [0.004, 0.0, 0.0]
        if contact.too_close(q, nxt) is not None:
            held += 1
            continue
        for order in (cell.arms, cell.arms[::-1]):
            check = CommandCheck(cell, q)
            for a in order:
                v = check(a.name, a.joint_names, nxt[a.q_idx].tolist())
                assert v.accepted, (v.reason, v.detail)
        passed += 1
        q = nxt
    assert passed > 50 and held > 10, (passed, held)


def test_a_step_blocked_by_a_pair_is_steered_along_or_off_it_within_the_bound():
    """Arms at the minimum whose straight step closes a pair: ``steer`` gives a step the check lets through, that
    pair no closer, every joint within the bound; straight into each other it still moves them apart."""
    cell = CellModel.load("ur5_trio")
    contact = ArmContact(cell)
    q, _ = _stretched_towards_ur5_1(cell)
    a0 = cell.arms[0]
    q[a0.q_idx[0]] = -1.5  # capsules 31 mm apart
    bound = np.full(cell.nq, 0.02)
    for push in ([0.01, 0.0, 0.01], [0.02, 0.0, 0.0]):  # along the arm and sideways, then straight at ur5_1
        nxt = q.copy()
        nxt[a0.q_idx[:3]] += push
        nxt[a0.q_idx[0]] += 0.03
        assert contact.too_close(q, nxt) is not None
        out = contact.steer(q, nxt, bound)
        assert out is not None and contact.too_close(q, out) is None
        assert np.all(np.abs(out - q) <= bound * (1 + 1e-9))
        assert contact.distances(out).min() >= min(contact.distances(q).min(), contact.min_distance)
        assert not np.array_equal(out, q)


# ur5_trio: a step of the velocity bound over 50 ms (the guard's longest credit) whose ends keep every pair at or
# over the minimum, while on the way ur5_0's wrist_3 passes 25.3 mm from ur5_1's wrist_1 (31.8 mm now, 38.7 at the
# end): found by random search; at its ends alone the check let it through
# fmt: off
TUNNEL_NOW = [-0.41169, -0.519036, 0.492587, -1.962201, -2.124564, -0.851916, -0.307673, -1.392228, 2.120718,
              -1.444114, -2.26937, 0.539829, 1.851309, -1.778602, 2.334422, -3.238925, -2.020158, -0.655805]
TUNNEL_NEXT = [-0.405282, -0.504163, 0.372037, -1.81164, -1.984487, -0.886137, -0.406826, -1.537296, 1.968495,
               -1.600955, -2.425174, 0.480168, 1.984146, -1.661997, 2.312276, -3.162462, -2.175384, -0.556105]
# fmt: on


def _way_hits(contact: ArmContact, q_now: np.ndarray, q_next: np.ndarray, points: int = 40) -> list[tuple]:
    """(t, pair, mm) where a pair is under the minimum and closer than at ``q_now`` on the joints' straight way."""
    d_now = contact.distances(q_now)
    hits = []
    for t in np.linspace(0.0, 1.0, points + 2)[1:-1]:
        d = contact.distances(q_now + (q_next - q_now) * t)
        for p in np.flatnonzero((d < contact.min_distance) & (d < d_now)):
            hits.append((round(float(t), 3), contact.names[p], round(float(d[p]) * 1e3, 1)))
    return hits


def test_a_step_that_passes_a_pair_under_the_minimum_on_the_way_is_refused():
    """Checked at its ends alone, a long step (a command after a pause) could take a link under the minimum, or
    through another arm's, between them; the check follows the joints' straight way in moves of at most the
    minimum's worth of closing, and refuses it, naming the pair."""
    cell = CellModel.load("ur5_trio")
    contact = ArmContact(cell)
    q_now, q_next = np.array(TUNNEL_NOW), np.array(TUNNEL_NEXT)
    ends = contact.distances(q_now), contact.distances(q_next)
    assert ((ends[1] >= contact.min_distance) | (ends[1] >= ends[0])).all()  # the ends alone pass
    assert any(pair == "ur5_0/wrist_3_link_2-ur5_1/wrist_1_link" for _, pair, _ in _way_hits(contact, q_now, q_next))
    hit = contact.too_close(q_now, q_next)
    assert hit is not None and hit.then < contact.min_distance <= hit.now, hit
    assert set(hit.arms) <= {"ur5_0", "ur5_1"}
    assert contact.steer(q_now, q_next, np.full(cell.nq, 0.2)) is None or not _way_hits(
        contact, q_now, contact.steer(q_now, q_next, np.full(cell.nq, 0.2))
    )


@pytest.mark.parametrize("name", ["ur5_trio", "yumi_pair"])
def test_what_the_check_lets_through_keeps_every_pair_out_on_the_way_too(name):
    """Random steps of the velocity bound over 50 ms from configurations with a pair within 0.25 m: every one the
    check lets through keeps every pair at or over the minimum, or no closer than now, at 40 points on its way
    (checked at the ends alone, 2 of 1204 such ur5_trio steps and 5 of 1321 yumi_pair ones did not)."""
    cell = CellModel.load(name)
    contact = ArmContact(cell)
    v = np.empty(cell.nq)
    for a in cell.arms:
        v[a.q_idx] = a.velocity
    rng = np.random.default_rng(7)
    checked = refused = 0
    while checked < 800:
        q = np.clip(cell.rest_q + rng.normal(0.0, 0.8, cell.nq), cell.lower, cell.upper)
        d = contact.distances(q)
        if d.min() < contact.min_distance or d.min() > 0.25:
            continue
        nxt = np.clip(q + rng.uniform(-1.0, 1.0, cell.nq) * v * 0.05, cell.lower, cell.upper)
        checked += 1
        if contact.too_close(q, nxt) is not None:
            refused += 1
            continue
        assert not _way_hits(contact, q, nxt), (q.tolist(), nxt.tolist())
    assert 0 < refused < checked
