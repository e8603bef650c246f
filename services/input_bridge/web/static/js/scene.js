// The cell in three.js: robots from the same URDFs the planner loads (urdf-loader), the payload and its handles,
// all under one group in cell coordinates (z up) whose pose in the XR reference space (y up) is the operator
// placement's inverse, so what the page draws is where the bridge's frame conversion puts it.
import * as THREE from 'three';
import URDFLoader from 'urdf-loader';
import { cellFrameInXr } from './xrinput.js';
import { manipulabilityColor } from './manip.js';
import { basePose } from './base.js';

const v3 = (a) => new THREE.Vector3(a[0], a[1], a[2]);
const quat = (q) => new THREE.Quaternion(q[0], q[1], q[2], q[3]);

export function createWorld() {
  const scene = new THREE.Scene();
  scene.background = new THREE.Color(0x20242b);
  scene.add(new THREE.HemisphereLight(0xffffff, 0x404050, 2.2));
  const sun = new THREE.DirectionalLight(0xffffff, 1.6);
  sun.position.set(2, 4, 3);
  scene.add(sun);
  return scene;
}

/** A URDF mesh loader that parses each file once and hands every robot its own clone. */
function cachedMeshLoader(loader) {
  const cache = new Map();
  return (url, manager, material, done) => {
    if (!cache.has(url)) {
      cache.set(url, new Promise((resolve) => loader.defaultMeshLoader(url, manager, material, (obj, err) => {
        if (err) console.warn('mesh failed', url, err);
        resolve(obj ?? null);
      })));
    }
    cache.get(url).then((obj) => done(obj ? obj.clone(true) : null));
  };
}

export class CellView {
  constructor(scene, cell) {
    this.cell = cell;
    this.root = new THREE.Group();
    this.root.name = 'cell';
    const inXr = cellFrameInXr(cell.operator);
    this.root.position.copy(v3(inXr.position));
    this.root.quaternion.copy(quat(inXr.orientation));
    scene.add(this.root);
    this.robots = new Map();
    this.arms = new Map(cell.arms.map((a) => [a.name, a]));
    this.meshesPending = 0;
    this._tint = new Map();
    this.floor = this._floor();
    this.payload = this._payload();
    this.root.add(this._workspace());
  }

  _floor() {
    const grid = new THREE.GridHelper(4, 40, 0x667788, 0x394049);
    grid.rotation.x = Math.PI / 2; // GridHelper lies in x-z; the cell's floor is x-y
    this.root.add(grid);
    return grid;
  }

  _workspace() {
    const { min, max } = this.cell.workspace;
    const box = new THREE.Box3(v3(min), v3(max));
    return new THREE.Box3Helper(box, 0x5a7fa8);
  }

  _payload() {
    const p = this.cell.payload;
    const group = new THREE.Group();
    group.name = 'payload';
    const r = p.diameter / 2;
    const sphere = new THREE.Mesh(new THREE.SphereGeometry(r, 32, 16),
      new THREE.MeshStandardMaterial({ color: 0xd9a441, roughness: 0.5, transparent: true, opacity: 0.85 }));
    group.add(sphere);
    this.payloadMaterial = sphere.material;
    const barMat = new THREE.MeshStandardMaterial({ color: 0x303030, roughness: 0.4 });
    for (const arm of this.cell.arms) {
      const h = arm.handle_in_payload;
      // the handle bar runs along the end effector's local x; a cylinder's axis is its y
      const bar = new THREE.Mesh(new THREE.CylinderGeometry(0.012, 0.012, 0.12, 12), barMat);
      bar.quaternion.setFromAxisAngle(new THREE.Vector3(0, 0, 1), Math.PI / 2);
      const handle = new THREE.Group();
      handle.position.copy(v3(h.xyz));
      handle.quaternion.copy(quat(h.quat_xyzw));
      handle.add(bar);
      group.add(handle);
    }
    const home = p.home;
    group.position.copy(v3(home.xyz));
    group.quaternion.copy(quat(home.quat_xyzw));
    this.root.add(group);
    return group;
  }

  /** Loads every robot; resolves when the kinematic trees exist (meshes keep streaming in after that). */
  async loadRobots({ collisionMeshes = false, onMeshesDone = () => {} } = {}) {
    const manager = new THREE.LoadingManager();
    manager.onLoad = onMeshesDone;
    const loader = new URDFLoader(manager);
    loader.packages = this.cell.packages;
    loader.parseVisual = !collisionMeshes;
    loader.parseCollision = collisionMeshes;
    loader.loadMeshCb = cachedMeshLoader(loader);
    const robots = await Promise.all(this.cell.robots.map((r) => loader.loadAsync(r.urdf)));
    this.cell.robots.forEach((r, i) => {
      const robot = robots[i];
      robot.name = r.name;
      robot.position.copy(v3(r.base.xyz));
      robot.quaternion.copy(quat(r.base.quat_xyzw));
      if (collisionMeshes) robot.traverse((o) => { if (o.isURDFCollider) o.visible = true; });
      this.root.add(robot);
      this.robots.set(r.name, robot);
    });
    for (const arm of this.cell.arms) this.setJoints(arm.name, arm.joint_names, arm.rest_q);
    if (this.cell.robots.length === 0) onMeshesDone();
    return this.robots;
  }

  /** Applies one arm's joint values; returns the largest change of any joint [rad]. */
  setJoints(armName, names, q) {
    const arm = this.arms.get(armName);
    const robot = arm && this.robots.get(arm.robot);
    if (!robot) return 0;
    let moved = 0;
    const mount = this.cell.robots.find((r) => r.name === arm.robot)?.mount;
    const pose = basePose(mount, names, q);
    if (pose) {
      moved = robot.position.distanceTo(v3(pose.xyz));
      robot.position.copy(v3(pose.xyz));
      robot.quaternion.copy(quat(pose.quat_xyzw));
    }
    names.forEach((name, i) => {
      const joint = robot.joints[name];
      if (!joint) return;
      moved = Math.max(moved, Math.abs((joint.angle ?? 0) - q[i]));
      joint.setJointValue(q[i]);
    });
    return moved;
  }

  jointValues(armName) {
    const arm = this.arms.get(armName);
    const robot = arm && this.robots.get(arm.robot);
    return robot ? arm.joint_names.map((n) => robot.joints[n]?.angle ?? NaN) : [];
  }

  setPayloadPose(pose) {
    const p = pose.position; const o = pose.orientation;
    this.payload.position.set(p.x, p.y, p.z);
    this.payload.quaternion.set(o.x, o.y, o.z, o.w);
  }

  /** Tints the links downstream of the arm's first joint with its manipulability colour. */
  tintArm(armName, m, mRef) {
    const arm = this.arms.get(armName);
    const robot = arm && this.robots.get(arm.robot);
    const first = robot?.joints[arm.joint_names[0]];
    if (!first) return;
    const [r, g, b] = manipulabilityColor(m, mRef);
    let mats = this._tint.get(armName);
    if (!mats || mats.stale) {
      mats = [];
      first.traverse((o) => {
        if (!o.isMesh) return;
        if (!o.userData.tintClone) {
          o.material = Array.isArray(o.material) ? o.material.map((x) => x.clone()) : o.material.clone();
          o.userData.tintClone = true;
        }
        for (const mat of [].concat(o.material)) if (mat.emissive) mats.push(mat);
      });
      // meshes stream in after the tree exists: look again until the count stops changing
      mats.stale = mats.length !== (this._tint.get(armName)?.length ?? -1);
      this._tint.set(armName, mats);
    }
    for (const mat of mats) {
      mat.emissive.setRGB(r, g, b);
      mat.emissiveIntensity = 0.45;
    }
    this.lastTint = this.lastTint ?? {};
    this.lastTint[armName] = [r, g, b];
  }
}
