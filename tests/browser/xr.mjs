// The real XR path on an emulated Quest 3 (IWER): enter the immersive session, squeeze the right grip, move the
// controller right, up and forward, release; grab again, yaw it left, release. The pytest driver checks the
// payload targets on zenoh (cell frame, handedness) against the marks printed here, and that the arms followed.
import { emit, foreignRequests, openBrowser, waitFor } from './harness.mjs';

const base = process.env.TELEOP_URL;
const code = process.env.TELEOP_CODE;
const browser = await openBrowser({ width: 800, height: 500 });
const result = { marks: {} };
const frames = async (page, n) => {
  const start = await page.evaluate(() => window.teleop.stats.xrFrames);
  await waitFor(page, ([s, k]) => window.teleop.stats.xrFrames >= s + k, [start, n], 60000, `${n} XR frames`);
};
try {
  const page = await browser.context.newPage();
  await page.goto(`${base}/?emulate=quest3&meshes=collision#pair=${code}`);
  await waitFor(page, () => window.teleop?.ready && window.teleop.link.paired && window.teleop.xrDevice,
    null, 60000, 'emulated page ready');
  await page.waitForSelector('#enter-vr:not([hidden])', { timeout: 60000 });
  await page.click('#enter-vr');
  await waitFor(page, () => window.teleop.stats.session === 'immersive-vr', null, 60000, 'immersive session');
  const set = (fn, arg) => page.evaluate(fn, arg);
  await set(() => {
    const c = window.teleop.xrDevice.controllers.right;
    c.position.set(0.2, 1.0, -0.4);
    c.quaternion.set(0, 0, 0, 1);
  });
  await frames(page, 5);
  const mark = async (name) => {
    result.marks[name] = await page.evaluate(() => ({
      wallNs: String(BigInt(Date.now()) * 1000000n), xr: window.teleop.stats.lastXr.right,
      payload: window.teleop.payloadCell(), packets: window.teleop.stats.packetsSent,
    }));
  };
  const squeeze = (v) => set((value) => window.teleop.xrDevice.controllers.right.updateButtonValue('squeeze', value), v);
  // The page shows the payload of the last target the bus echoed to it. While the grip is held every XR frame's
  // packet comes back as a target: once one sent after this call has, the page shows the pose as it now is
  // (a fixed wait for the echo was too short on a busy machine).
  await set(() => window.teleop.link.addEventListener('target', (ev) => {
    window.lastTargetOriginNs = Number(ev.detail.msg.origin_stamp_ns ?? 0);
  }));
  const echoed = async (what) => {
    const since = await page.evaluate(() => (performance.timeOrigin + performance.now()) * 1e6);
    await waitFor(page, (t) => (window.lastTargetOriginNs ?? 0) >= t, since, 60000, what);
  };

  // translation: +x (right), +y (up), -z (forward) in the headset's space, 10 cm each
  await mark('before_grab');
  await squeeze(1);
  await frames(page, 4);
  await mark('grabbed');
  for (let i = 1; i <= 10; i += 1) {
    await set((k) => window.teleop.xrDevice.controllers.right.position.set(0.2 + 0.01 * k, 1.0 + 0.01 * k, -0.4 - 0.01 * k), i);
    await frames(page, 1);
  }
  await frames(page, 6);
  await echoed('the echo of the moved pose');
  await mark('moved');
  await squeeze(0);
  await frames(page, 4);
  await mark('released');

  // rotation: grab again and yaw the controller 30 degrees to the left (about +y, right-handed)
  await squeeze(1);
  await frames(page, 4);
  await mark('grabbed_rot');
  for (let i = 1; i <= 6; i += 1) {
    await set((k) => {
      const a = (k * 5 * Math.PI) / 180;
      window.teleop.xrDevice.controllers.right.quaternion.set(0, Math.sin(a / 2), 0, Math.cos(a / 2));
    }, i);
    await frames(page, 1);
  }
  await frames(page, 6);
  await echoed('the echo of the turned pose');
  await mark('rotated');
  await squeeze(0);
  await frames(page, 4);
  await mark('released_rot');
  await waitFor(page, () => window.teleop.stats.motionAfterDragMs !== null, null, 60000, 'arms following the grab');
  await page.waitForTimeout(1000);
  result.stats = await page.evaluate(() => window.teleop.stats);
  await page.screenshot({ path: process.env.TELEOP_SCREENSHOT });
  result.foreign = foreignRequests(browser.requests, new URL(base).origin);
  result.errors = browser.errors;
} finally {
  await browser.close();
}
emit(result);
