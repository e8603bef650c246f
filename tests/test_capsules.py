"""The capsule model of the arms' links (kinematics/capsules.py, robots/capsules/*.yaml, fitted by
scripts/fit_capsules.py) and its compiled distances (kinematics/capsule_kernels.py): conservative (every vertex of
every collision object inside its link's capsules) and the distances coal computes for the same capsules, with
gradients that are the distances' own derivatives."""

import numpy as np
import pinocchio as pin
import pytest

from kinematics.capsule_kernels import CapsuleModel, segment_segment, without_touching_at_rest
from kinematics.capsules import SPHERE, capsule_table, cell_capsules
from kinematics.cell_model import CellModel
from kinematics.robots import urdf_path

coal = pin.coal  # pinocchio's collision library, an implementation of its own (GJK on the capsules' shapes)


def _seg_dist(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    dd = float(d @ d)
    t = np.zeros(len(points)) if dd < 1e-18 else np.clip((points - a) @ d / dd, 0.0, 1.0)
    return np.linalg.norm(points - (a + t[:, None] * d), axis=1)


def _object_points(obj: pin.GeometryObject) -> np.ndarray:
    """The object's extreme points in its parent joint's frame: a mesh's vertices, a box's corners, a cylinder's
    two rims (densely: the capsule must hold the circle, not only the fit's polygon around it)."""
    g = obj.geometry
    kind = type(g).__name__
    if kind.startswith("BVHModel"):
        local = np.array(g.vertices()) * np.asarray(obj.meshScale)
    elif kind == "Box":
        local = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=float) * g.halfSide
    elif kind == "Cylinder":
        a = np.linspace(0, 2 * np.pi, 2048, endpoint=False)
        rim = np.c_[g.radius * np.cos(a), g.radius * np.sin(a)]
        local = np.r_[np.c_[rim, np.full(len(a), -g.halfLength)], np.c_[rim, np.full(len(a), g.halfLength)]]
    else:
        raise AssertionError(f"{obj.name}: geometry {kind} the test does not know")
    M = obj.placement
    return local @ M.rotation.T + M.translation


@pytest.mark.parametrize("kind", ["ur5", "yumi"])
def test_every_vertex_of_every_collision_object_is_inside_its_links_capsules(kind):
    path = urdf_path(kind)
    model = pin.buildModelFromUrdf(str(path))
    geom = pin.buildGeomFromUrdf(
        model, str(path), pin.GeometryType.COLLISION, package_dirs=[str(p) for p in path.resolve().parents]
    )
    table = capsule_table(kind)
    checked = 0
    for obj in geom.geometryObjects:
        link = obj.name.rsplit("_", 1)[0]
        joint = model.names[obj.parentJoint] if obj.parentJoint > 0 else ""
        caps = [c for c in table if c["link"] == link]
        assert caps and all(c["joint"] == joint for c in caps), (obj.name, joint)
        pts = _object_points(obj)
        inside = np.full(len(pts), -np.inf)  # the deepest any capsule holds each point: radius - distance
        for c in caps:
            a, b = np.array(c["a"]), np.array(c["b"])
            inside = np.maximum(inside, c["radius"] - _seg_dist(pts, a, b))
        assert inside.min() >= 0.0, f"{kind} {obj.name}: a vertex {-1e3 * inside.min():.3f} mm outside its capsules"
        checked += len(pts)
    assert checked > 1000


def _coal_capsule(a: np.ndarray, b: np.ndarray, r: float) -> tuple:
    """coal's capsule (centred, along its z axis) placed on the segment a-b."""
    d = b - a
    L = float(np.linalg.norm(d))
    z = d / L if L > 1e-12 else np.array([0.0, 0.0, 1.0])
    x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    R = np.c_[x, np.cross(z, x), z]
    return coal.Capsule(r, L), coal.Transform3s(R, 0.5 * (a + b))


def _world_segments(model: CapsuleModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every capsule's segment ends in the world, by pinocchio (not the kernels' own kinematics)."""
    cell, caps = model.cell, model.caps
    data = cell.model.createData()
    pin.forwardKinematics(cell.model, data, q)
    oM = [data.oMi[int(j)] for j in caps.joint]
    a = np.array([M.act(p) for M, p in zip(oM, caps.a)])
    b = np.array([M.act(p) for M, p in zip(oM, caps.b)])
    return a, b


UR5_LINKS = ["shoulder_link", "upper_arm_link", "forearm_link", "wrist_1_link", "wrist_2_link", "wrist_3_link"]
ALL_LINKS = {
    "ur5_trio": [*UR5_LINKS, "ee_link"],
    "yumi_pair": [f"yumi_link_{i}_{s}" for i in range(1, 8) for s in "lr"] + ["gripper_l_base", "gripper_r_base"],
}


@pytest.mark.parametrize("name", ["ur5_trio", "yumi_pair"])
def test_capsule_distances_and_gradients_are_coals_and_the_derivatives(name):
    cell = CellModel.load(name)
    model = CapsuleModel(cell, cell_capsules(cell, ALL_LINKS[name]))
    caps = model.caps
    assert caps.n_pairs > 50 and caps.pair_self.any() and (~caps.pair_self).any()
    sphere = coal.Sphere(model.sphere_r)
    rng = np.random.default_rng(3)
    lo, hi = cell.model.lowerPositionLimit, cell.model.upperPositionLimit
    compared = 0
    for k in range(12):
        q = cell.rest_q + rng.uniform(-0.8, 0.8, cell.nq)
        q = np.clip(q, lo, hi)
        centre = cell.home.translation + rng.uniform(-0.15, 0.15, 3)
        dist, grad = model.distances(q, centre, grad=True)
        a, b = _world_segments(model, q)
        for p, (i, j) in enumerate(zip(caps.pair_i, caps.pair_j)):
            g1, t1 = _coal_capsule(a[i], b[i], caps.radius[i])
            if j == SPHERE:
                g2, t2 = sphere, coal.Transform3s(np.eye(3), centre)
            else:
                g2, t2 = _coal_capsule(a[j], b[j], caps.radius[j])
            ref = coal.distance(g1, t1, g2, t2, coal.DistanceRequest(), coal.DistanceResult())
            if ref > 1e-4 or dist[p] > 1e-4:  # coal's depth of an overlap is its own estimate: apart only
                assert dist[p] == pytest.approx(ref, abs=1e-6), (caps.names[i], j, k)
                compared += 1
        # the gradient: central differences of the kernel's own distance, where the closest points are unique
        within = (dist > 0.005) & (dist < 0.3)
        h = 1e-6
        fd = np.empty((caps.n_pairs, cell.nq))
        for c in range(cell.nq):
            dq = np.zeros(cell.nq)
            dq[c] = h
            up, _ = model.distances(pin.integrate(cell.model, q, dq), centre)
            down, _ = model.distances(pin.integrate(cell.model, q, -dq), centre)
            fd[:, c] = (up - down) / (2 * h)
        np.testing.assert_allclose(grad[within], fd[within], atol=2e-5)
        # the bounding-sphere cut gives a lower bound, never more than the distance
        model.fill(q, centre, -np.inf, 0.05)
        assert np.all(model.dist <= dist + 1e-12) and np.all(model.dist[dist < 0.05] == dist[dist < 0.05])
    assert compared > 500


def test_segment_closest_points_are_the_nearest_of_dense_samples():
    rng = np.random.default_rng(5)
    s_grid = np.linspace(0.0, 1.0, 801)
    for k in range(300):
        P = rng.normal(size=(2, 6))
        if k % 10 == 0:  # parallel, and a point-like segment
            P[1, 3:] = P[1, :3] + (P[0, 3:] - P[0, :3]) * rng.uniform(0.2, 2.0)
        if k % 10 == 1:
            P[1, 3:] = P[1, :3]
        s, t = segment_segment(P, 0, 1)
        d = np.linalg.norm(P[0, :3] + s * (P[0, 3:] - P[0, :3]) - P[1, :3] - t * (P[1, 3:] - P[1, :3]))
        x = P[0, :3] + s_grid[:, None] * (P[0, 3:] - P[0, :3])
        y = P[1, :3] + s_grid[:, None] * (P[1, 3:] - P[1, :3])
        brute = np.linalg.norm(x[:, None, :] - y[None, :, :], axis=2).min()
        assert d <= brute + 1e-12 and d >= brute - 1e-4 * np.linalg.norm(P[0, 3:] - P[0, :3]) - 1e-4


def test_a_link_no_capsule_covers_is_named():
    cell = CellModel.load("ur5_trio")
    with pytest.raises(ValueError, match=r"links: robot kind 'ur5' has no capsules for \['elbow_link'\]"):
        cell_capsules(cell, ["forearm_link", "elbow_link"])


def test_pairs_touching_at_rest_are_left_out_and_only_those():
    cell = CellModel.load("ur5_trio")
    caps = cell_capsules(cell, ALL_LINKS["ur5_trio"])
    d, _ = CapsuleModel(cell, caps).distances(cell.rest_q, cell.home.translation)
    kept = without_touching_at_rest(cell, caps, 0.011)
    touching = caps.pair_self & (d <= 0.011)  # wrist_1 and wrist_3 are 9.8 mm apart at rest
    assert touching.any() and kept.n_pairs == caps.n_pairs - int(touching.sum())
    assert (~kept.pair_self).sum() == (~caps.pair_self).sum()  # every payload pair stays
