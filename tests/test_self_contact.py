"""The tabulated self-contact distances (kinematics/self_contact.py, robots/self_contact/*.npz from
scripts/fit_self_contact.py): the exact mesh distance coal computes between the same two links, at configurations
of every joint (not only the pair's two), with derivatives that are the interpolant's own."""

import numpy as np
import pinocchio as pin
import pytest

from kinematics import self_contact as sc
from kinematics.cell_model import CellModel
from kinematics.robots import urdf_path

coal = pin.coal

# the interpolant's largest error over 300 random configurations [m], per pair: the 2-degree grid's cubic against
# the mesh distance, largest where a pair's surfaces pass each other at a steep angle (shoulder and forearm)
TOLERANCE = {"forearm_link-wrist_2_link": 5e-4, "wrist_1_link-wrist_3_link": 2e-4}
DEFAULT_TOLERANCE = 2e-3


def _mesh_model(kind: str):
    path = urdf_path(kind)
    model = pin.buildModelFromUrdf(str(path))
    geom = pin.buildGeomFromUrdf(
        model, str(path), pin.GeometryType.COLLISION, package_dirs=[str(p) for p in path.resolve().parents]
    )
    return model, model.createData(), geom, geom.createData()


def test_the_ur5_tables_give_coals_mesh_distance_whatever_the_other_joints_do():
    cell = CellModel.load("ur5_trio")
    pairs = sc.cell_self_pairs(cell)
    assert pairs.n_pairs == 5 * len(cell.arms)
    assert "ur5_0/forearm_link-wrist_2_link" in pairs.names
    model, data, geom, gdata = _mesh_model("ur5")
    objs = geom.geometryObjects
    index = {o.name.rsplit("_", 1)[0]: i for i, o in enumerate(objs)}
    arm = cell.arms[1]
    rng = np.random.default_rng(7)
    req = coal.DistanceRequest()
    worst: dict[str, float] = {}
    touching = 0
    for _ in range(300):
        q = cell.rest_q.copy()
        q[arm.q_idx] = rng.uniform(-np.pi, np.pi, arm.nq)
        pin.updateGeometryPlacements(model, data, geom, gdata, q[arm.q_idx])
        d = sc.distances(pairs, q)
        for p in np.flatnonzero(pairs.arm == 1):
            link_a, link_b = pairs.names[p].split("/")[1].split("-")
            x, y = index[link_a], index[link_b]
            tx = coal.Transform3s(gdata.oMg[x].rotation, gdata.oMg[x].translation)
            ty = coal.Transform3s(gdata.oMg[y].rotation, gdata.oMg[y].translation)
            exact = coal.distance(objs[x].geometry, tx, objs[y].geometry, ty, req, coal.DistanceResult())
            touching += exact <= 0.0
            key = f"{link_a}-{link_b}"
            worst[key] = max(worst.get(key, 0.0), abs(d[p] - exact))
    assert touching > 0  # the random configurations do reach contact, so the zeros are checked too
    for key, err in worst.items():
        assert err <= TOLERANCE.get(key, DEFAULT_TOLERANCE), (key, err)


def test_the_derivatives_are_the_interpolants_own():
    cell = CellModel.load("ur5_trio")
    pairs = sc.cell_self_pairs(cell)
    rng = np.random.default_rng(3)
    d, ga, gb = (np.empty(pairs.n_pairs) for _ in range(3))
    h = 1e-7
    for _ in range(20):
        q = rng.uniform(-2 * np.pi, 2 * np.pi, cell.nq)
        sc.pair_distances(q, pairs.qa, pairs.qb, pairs.table, pairs.tables, pairs.start, pairs.step, d, ga, gb)
        for p in range(pairs.n_pairs):
            for joint, grad in ((pairs.qa[p], ga[p]), (pairs.qb[p], gb[p])):
                up, down = q.copy(), q.copy()
                up[joint] += h
                down[joint] -= h
                fd = (sc.distances(pairs, up)[p] - sc.distances(pairs, down)[p]) / (2 * h)
                assert grad == pytest.approx(fd, abs=1e-6)


def test_the_table_is_periodic_in_both_angles():
    cell = CellModel.load("ur5_trio")
    pairs = sc.cell_self_pairs(cell)
    q = np.random.default_rng(5).uniform(-np.pi, np.pi, cell.nq)
    wrapped = q + 2 * np.pi * np.random.default_rng(6).integers(-2, 3, cell.nq)
    np.testing.assert_allclose(sc.distances(pairs, wrapped), sc.distances(pairs, q), atol=1e-12)


def test_a_kind_without_a_table_has_no_pairs():
    assert sc.robot_table("yumi") is None
    assert sc.cell_self_pairs(CellModel.load("yumi_pair")).n_pairs == 0


def test_a_table_whose_joints_are_not_the_arms_is_refused(monkeypatch):
    table = sc.robot_table("ur5")
    assert table is not None
    wrong = sc.SelfContactTable(
        kind="ur5",
        links=table.links,
        joint_names=(("elbow_joint", "wrist_3_joint"),) + table.joint_names[1:],
        joints=table.joints,
        tables=table.tables,
        start=table.start,
        step=table.step,
    )
    monkeypatch.setattr(sc, "robot_table", lambda kind: wrong)
    with pytest.raises(ValueError, match="shoulder_pan_joint"):
        sc.cell_self_pairs(CellModel.load("ur5_trio"))


def test_the_band_summary_counts_blocked_ways_pockets_and_onsets():
    from analysis.self_band import summary

    angles = np.array([-45.0, 0.0, 45.0])
    clear, band = [0.014, 0.014, 0.014], [0.014, 0.0, 0.014]  # band: the middle angle in contact
    frames = [clear] * 4 + [[0.014, 0.004, 0.014]] + [band] * 3 + [clear] * 2  # clear, closing, blocked, clear
    dmap = np.array(frames)[:, :, None]
    phi_d = np.full((len(frames), 1), 45.0)
    phi_d[5:8] = 0.0  # D in the band's middle while it lasts
    s = summary({"map": dmap, "angles": angles, "phi": {"D": phi_d, "B": -phi_d}, "arms": ["a"]})["a"]
    assert s["way_blocked_share"] == pytest.approx(4 / 10)
    assert s["pocket_share"] == pytest.approx(4 / 10)  # +45 itself stayed clear while the way was blocked
    assert s["d_frames_touching"] == 3
    assert s["onsets"] == 1 and s["onset_frames_median"] == 2  # clear at frame 3, touching at frame 5
