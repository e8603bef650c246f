// A robot on a mobile base: its arm's commands and states carry the base's x, y and yaw as joints named
// base_x, base_y, base_yaw (kinematics/cell_model.py); they place the whole robot, on top of its mount (the
// height, roll and pitch the cell gives the robot on its base). Pure: the scene applies the pose.

export const BASE_JOINTS = ['base_x', 'base_y', 'base_yaw'];

/** The robot's pose {xyz, quat_xyzw} from a message's names and values, or null without base joints. */
export function basePose(mount, names, q) {
  const at = BASE_JOINTS.map((n) => names.indexOf(n));
  if (!mount || at.some((i) => i < 0)) return null;
  const [x, y, yaw] = at.map((i) => q[i]);
  if (![x, y, yaw].every(Number.isFinite)) return null;
  const [mx, my, mz, mw] = mount.quat_xyzw;
  const s = Math.sin(yaw / 2), c = Math.cos(yaw / 2);
  // Rz(yaw) * mount, as quaternions (x, y, z, w)
  const quat = [c * mx - s * my, c * my + s * mx, c * mz + s * mw, c * mw - s * mz];
  return { xyz: [x, y, mount.xyz[2]], quat_xyzw: quat };
}
