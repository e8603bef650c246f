import test from 'node:test';
import assert from 'node:assert/strict';
import { basePose } from '../static/js/base.js';

test('base joints place the robot: x, y from the joints, the mount height, yaw about z', () => {
  const mount = { xyz: [0, 0, 0.1], quat_xyzw: [0, 0, 0, 1] };
  const p = basePose(mount, ['base_x', 'base_y', 'base_yaw', 'shoulder_pan_joint'], [1.5, -0.25, Math.PI / 2, 0.3]);
  assert.deepEqual(p.xyz, [1.5, -0.25, 0.1]);
  const [x, y, z, w] = p.quat_xyzw;
  assert.ok(Math.abs(x) < 1e-12 && Math.abs(y) < 1e-12);
  assert.ok(Math.abs(z - Math.SQRT1_2) < 1e-12 && Math.abs(w - Math.SQRT1_2) < 1e-12);
});

test('no base joints, no mount or a value not finite: no pose', () => {
  const mount = { xyz: [0, 0, 0], quat_xyzw: [0, 0, 0, 1] };
  assert.equal(basePose(mount, ['shoulder_pan_joint'], [0]), null);
  assert.equal(basePose(null, ['base_x', 'base_y', 'base_yaw'], [0, 0, 0]), null);
  assert.equal(basePose(mount, ['base_x', 'base_y', 'base_yaw'], [0, NaN, 0]), null);
});
