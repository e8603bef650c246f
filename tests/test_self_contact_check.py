"""An arm against its own links in the command contract and the planner's last check (kinematics/self_contact.py,
the cell's ``arm_contact.self_min_distance_m``): a command bringing a UR5's forearm and wrist_2 under the minimum
and closer is refused (coal's meshes are that close there), one leading them apart passes, in the contract and in
the simulator's inbox over a real zenoh session; the planner steers the command off the pair in its two joints
instead (or holds every arm), counted and logged; every bundled cell starts clear (rest, the start walk, the home
grasp); a bad minimum names its field.

The configurations are the table's: ur5_0's wrist_1 at -270 deg, its wrist_2 at -60 deg leaves the two links
5.7 mm apart, at -55 deg 1.8 mm, from -52 deg on they touch."""

from __future__ import annotations

import logging

import numpy as np
import pinocchio as pin
import pytest
import yaml
from support import free_port, until
from test_consumer_attacks import CELL, Observer, command, service, stop
from test_self_contact import _mesh_model

from kinematics.cell_model import CellModel
from kinematics.command_check import CommandCheck
from kinematics.self_contact import SelfContact
from schemas.cell import CELLS_DIR, CellFileError, load_cell_file
from services.planner.service import PlannerService, PlannerServiceConfig
from services.runtime.bus import BusConfig, HealthWatch, TypedPublisher, open_session

coal = pin.coal
PAIR = "forearm_link-wrist_2_link"
WRIST_1 = np.deg2rad(-270.0)
STEP_NS = round(1e9 / 144)


def _at(cell: CellModel, wrist_2_deg: float, q: np.ndarray | None = None) -> np.ndarray:
    """``q`` (default: rest) with ur5_0's wrist_1 at -270 deg and its wrist_2 at ``wrist_2_deg``."""
    q = (cell.rest_q if q is None else q).copy()
    a = cell.arms[0]
    q[a.q_idx[3]] = WRIST_1
    q[a.q_idx[4]] = np.deg2rad(wrist_2_deg)
    return q


def _mesh_distance(cell: CellModel, q: np.ndarray) -> float:
    """coal's distance between ur5_0's forearm and wrist_2 meshes at the cell's ``q``."""
    model, data, geom, gdata = _mesh_model("ur5")
    pin.updateGeometryPlacements(model, data, geom, gdata, q[cell.arms[0].q_idx])
    objs = geom.geometryObjects
    index = {o.name.rsplit("_", 1)[0]: i for i, o in enumerate(objs)}
    x, y = (index[link] for link in PAIR.split("-"))
    tx = coal.Transform3s(gdata.oMg[x].rotation, gdata.oMg[x].translation)
    ty = coal.Transform3s(gdata.oMg[y].rotation, gdata.oMg[y].translation)
    return coal.distance(objs[x].geometry, tx, objs[y].geometry, ty, coal.DistanceRequest(), coal.DistanceResult())


@pytest.fixture(scope="module")
def ur5() -> CellModel:
    return CellModel.load(CELL)


def test_the_check_refuses_a_command_into_the_arms_own_links_and_passes_one_out(ur5):
    a = ur5.arms[0]
    names = list(a.joint_names)
    near = _at(ur5, -60.0)
    check = CommandCheck(ur5, near)
    assert check.self_contact is not None and check.self_contact.min_distance.tolist() == [0.003] * 15
    into = _at(ur5, -55.0)  # 5 deg: within the velocity bound (9 deg a command)
    assert 0.0 < _mesh_distance(ur5, into) < 0.003 and _mesh_distance(ur5, _at(ur5, -52.0)) == 0.0
    v = check(a.name, names, into[a.q_idx].tolist())
    assert v.reason == "self_contact" and v.q is None, v
    assert "ur5_0" in v.detail and PAIR in v.detail and "5.68 mm" in v.detail and "3.0 mm minimum" in v.detail
    assert check.refused == {"self_contact": 1} and np.array_equal(check.last(a.name), near[a.q_idx])
    assert check(a.name, names, _at(ur5, -65.0)[a.q_idx].tolist()).accepted  # apart: passes
    assert check(a.name, names, _at(ur5, -58.0)[a.q_idx].tolist()).accepted  # closer, 4.2 mm: over the minimum
    assert check(a.name, names, _at(ur5, -56.0)[a.q_idx].tolist()).reason == "self_contact"  # 2.6 mm
    # the other arms' own links are theirs: ur5_1 is not held by ur5_0's
    b = ur5.arms[1]
    assert check(b.name, list(b.joint_names), (b.rest_q + 0.01).tolist()).accepted
    # once under the minimum (a start there): no closer passes, closer does not, apart does
    check = CommandCheck(ur5, into)
    assert check(a.name, names, into[a.q_idx].tolist()).accepted
    assert check(a.name, names, _at(ur5, -54.0)[a.q_idx].tolist()).reason == "self_contact"
    assert check(a.name, names, _at(ur5, -57.0)[a.q_idx].tolist()).accepted
    # off: the same command passes
    unchecked = CommandCheck(ur5, near, self_contact=False)
    assert unchecked.self_contact is None and unchecked(a.name, names, into[a.q_idx].tolist()).accepted


def test_a_yumi_cell_has_no_own_link_check():
    assert CommandCheck(CellModel.load("yumi_pair"), CellModel.load("yumi_pair").rest_q).self_contact is None


def test_the_planner_steers_a_command_off_the_arms_own_links_and_leads_it_out(ur5, caplog):
    """The planner's solution taken to ur5_0's forearm in its wrist_2 (and ur5_1 a little along): the commands walk
    towards it until the next would bring the pair under the minimum, then go on steered off it in the pair's two
    joints (the other arms as commanded: ur5_1 gets where its solution is), counted and logged once, never under
    the minimum; a solution out of it is reached, not waited for. Every command passes the consumer's contract."""
    near = _at(ur5, -62.0)
    svc = PlannerService(PlannerServiceConfig(cell=CELL, scenario="B"), cell=ur5)
    svc.settle(near, stamp_ns=0)
    check = CommandCheck(ur5, near)
    own = SelfContact(ur5)
    pair = own.names.index(f"ur5_0/{PAIR}")
    a, b = ur5.arms[0], ur5.arms[1]
    into = _at(ur5, -50.0, near)
    into[b.q_idx[0]] += 0.02
    out = _at(ur5, -75.0, near)
    commands: list[np.ndarray] = []
    caplog.set_level(logging.WARNING, logger="planner")

    def walk(solution: np.ndarray, steps: int) -> None:
        for _ in range(steps):
            svc.planner.q = solution.copy()  # the planner's current solution, as a step would leave it
            q, _, _ = svc.next_command((len(commands) + 1) * STEP_NS)
            commands.append(q.copy())
            for arm in ur5.arms:
                v = check(arm.name, arm.joint_names, q[arm.q_idx].tolist())
                assert v.accepted, (arm.name, v.reason, v.detail)

    walk(into, 300)
    held = svc.self_contact_holds
    assert held > 10
    d = np.array([own.distances(q)[pair] for q in commands])
    assert d.min() >= 0.003 and d[0] > 0.006  # it closed in from 7 mm and stopped at the minimum
    assert np.abs(own.distances(commands[-1]) - own.distances(near)).max() > 1e-3
    # ur5_1 went on, and ur5_0's other joints (slower: the limiter starts from rest after each steered command)
    others = np.r_[b.q_idx, np.setdiff1d(a.q_idx, a.q_idx[3:5])]
    assert np.abs(commands[-1][others] - into[others]).max() < 1e-3
    assert abs(commands[-1][b.q_idx[0]] - near[b.q_idx[0]]) > 0.019
    assert svc.contact_holds == 0
    logged = [r.message for r in caplog.records if "own links too close" in r.message]
    assert len(logged) == 1 and f"ur5_0's own {PAIR}" in logged[0], logged
    walk(out, 300)
    assert svc.self_contact_holds <= held + 3  # the first steps out may still be steered
    np.testing.assert_allclose(commands[-1], out, atol=1e-6)


@pytest.mark.slow
def test_every_cell_starts_and_walks_to_its_grasp_clear_of_its_own_links():
    """Every bundled cell with a table: its pairs clear the minimum at rest, along the live planner's start walk
    (the service's commands from the rest pose to the home grasp, no bus) and at the grasp; none held."""
    checked = 0
    for path in sorted(CELLS_DIR.glob("*.yaml")):
        cell = CellModel.load(path.stem)
        own = SelfContact(cell)
        if not own.n_pairs:
            assert all(a.kind == "yumi" for a in cell.arms)
            continue
        svc = PlannerService(PlannerServiceConfig(cell=path.stem, scenario="D"), cell=cell)
        svc.settle(cell.rest_q, stamp_ns=0)
        smallest = own.distances(cell.rest_q) - own.min_distance
        for k in range(1, 144 * 6):  # the walk: 1.7 s on ur5_trio (on the omni cell D goes on moving at home)
            svc.planner.step(cell.home, 1 / 144, svc._base_dt(k * STEP_NS))
            q, _, _ = svc.next_command(k * STEP_NS)
            smallest = np.minimum(smallest, own.distances(q) - own.min_distance)
            if not svc.behind:
                break
        assert np.abs(q - svc.planner.q).max() < 1e-3, path.stem  # on the grasp
        assert svc.self_contact_holds == 0, path.stem
        i = int(np.argmin(smallest))
        assert smallest[i] > 0.008, (path.stem, own.names[i], smallest[i])  # >= 11 mm apart
        checked += 1
    assert checked == 4


def test_a_bad_self_contact_minimum_names_its_field(tmp_path):
    base = load_cell_file(CELL).model_dump(mode="json")
    for bad, words in [
        (0, ["arm_contact.self_min_distance_m", "greater than 0"]),
        (0.2, ["arm_contact.self_min_distance_m", "less than or equal to 0.1"]),
        ("near", ["arm_contact.self_min_distance_m", "valid number"]),
    ]:
        path = tmp_path / "bad.yaml"
        path.write_text(yaml.safe_dump({**base, "arm_contact": {**base["arm_contact"], "self_min_distance_m": bad}}))
        with pytest.raises(CellFileError) as err:
            load_cell_file(path)
        assert all(w in str(err.value) for w in words), (bad, str(err.value))
    cfg = load_cell_file(CELL)
    cfg = cfg.model_copy(update={"arm_contact": cfg.arm_contact.model_copy(update={"self_min_distance_m": 0.006})})
    assert set(SelfContact(CellModel(cfg)).min_distance.tolist()) == {0.006}


@pytest.mark.slow
def test_the_simulators_inbox_refuses_an_arm_driven_into_its_own_links(tmp_path, ur5):
    """Over a real zenoh session to a real simulator process: ur5_0 walked (commands within the bounds) to its
    wrist_2 5.7 mm from its forearm, then a command into them is refused and counted (``self_contact``) and the
    arm holds; leading it out is followed."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    arm = ur5.arms[0]
    with (
        service(tmp_path, "services.simulator.service", "--cell", CELL, "--bus-rendezvous", endpoint) as sim,
        open_session(BusConfig(rendezvous=endpoint)) as session,
    ):
        obs = Observer(session, ur5)
        pub = TypedPublisher(session, "command", CELL, arm.name)
        with HealthWatch(session, CELL) as health:
            assert health.wait_for(lambda alive: "simulator" in alive, timeout=60), sim.err()
        assert until(lambda: len(obs.states) == len(ur5.arms), timeout=60)
        q0 = obs.measured()
        near = _at(ur5, -60.0, q0)[arm.q_idx]
        start = q0[arm.q_idx]
        turned = start.copy()
        turned[3] = near[3]
        # wrist_1 first, then wrist_2: 5.7 mm apart at the closest (the straight way dips to 0.3 mm, under the
        # minimum: the check, which follows each command's way since session 17, refuses it)
        for a, b in ((start, turned), (turned, near)):
            n = int(np.ceil(np.max(np.abs(b - a)) / 0.02))  # 0.02 rad a command: an eighth of the bound
            for k in range(1, n + 1):
                pub.put(command(pub, arm, a + (b - a) * k / n))
                until(lambda: False, timeout=0.01)
        assert until(lambda: np.abs(obs.measured()[arm.q_idx] - near).max() < 2e-3, timeout=30), obs.measured()
        assert obs.simulator and not obs.simulator[-1].refused
        into = _at(ur5, -55.0, q0)[arm.q_idx]
        seen = len(obs.history)

        def refused() -> bool:
            pub.put(command(pub, arm, into))
            return bool(obs.simulator) and obs.simulator[-1].refused.get("self_contact", 0) > 0

        assert until(refused, timeout=30, poll=0.1), obs.simulator[-1:] or sim.err()
        assert until(lambda: len(obs.history) >= seen + 100)
        moved = max(float(np.abs(q[arm.q_idx] - near).max()) for q in obs.history[seen:])
        assert moved < 2e-3, moved  # held where it was
        out = _at(ur5, -65.0, q0)[arm.q_idx]
        assert until(
            lambda: (pub.put(command(pub, arm, out)) or True) and np.abs(obs.measured()[arm.q_idx] - out).max() < 2e-3,
            timeout=30,
            poll=0.05,
        )
        diag = obs.simulator[-1]
        err = stop(sim)
    assert set(diag.refused) == {"self_contact"}, diag.refused
    assert "self_contact" in err and PAIR in err and "ur5_0" in err
    print(f"\nrefused {diag.refused}, largest joint motion while refused {moved:.2e} rad; {diag.last_refusal}")


def test_a_step_whose_way_passes_the_pair_under_the_minimum_is_refused_though_its_ends_are_clear(ur5):
    """ur5_0's straight way from rest to wrist_1 -270 deg, wrist_2 -60 deg takes its wrist_2 0.3 mm from its
    forearm: a step over that dip whose ends are both over the 3 mm minimum is refused (checked at its ends alone
    it passed)."""
    check = SelfContact(ur5)
    k = check.names.index("ur5_0/" + PAIR)
    rest, near = ur5.rest_q.copy(), _at(ur5, -60.0)
    a, b = rest + (near - rest) * 0.84, rest + (near - rest) * 0.99
    way = [check.distances(a + (b - a) * t)[k] for t in np.linspace(0.0, 1.0, 201)]
    assert min(check.distances(a)[k], check.distances(b)[k]) > 3e-3 > min(way)
    hit = check.too_close(a, b)
    assert hit is not None and hit.pair == PAIR and hit.then < 3e-3, hit
