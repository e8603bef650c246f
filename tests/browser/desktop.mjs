// Desktop scenario: the page loads from the bridge alone, shows the robots moving with the live states,
// a gizmo drag moves the payload (targets on zenoh, checked by the pytest driver) and the arms follow; a client
// with the wrong code is refused.
import { emit, foreignRequests, openBrowser, waitFor } from './harness.mjs';

const base = process.env.TELEOP_URL; // e.g. https://127.0.0.1:PORT
const code = process.env.TELEOP_CODE;
const shot = process.env.TELEOP_SCREENSHOT;
const result = {};
const browser = await openBrowser();
try {
  // 1. default page (visual meshes): load time, no foreign request, a screenshot of the robots
  let page = await browser.context.newPage();
  await page.goto(`${base}/#pair=${code}`);
  await waitFor(page, () => window.teleop?.stats.firstMotionMs !== null && window.teleop?.stats.firstMotionMs !== undefined,
    null, 60000, 'first robot motion');
  await waitFor(page, () => window.teleop.stats.meshesDoneMs !== null, null, 60000, 'meshes loaded');
  await page.waitForTimeout(1500); // let the state rate settle over a few HUD periods
  result.load = await page.evaluate(() => ({ ...window.teleop.stats, hud: document.getElementById('rate').textContent,
    joints: document.getElementById('joints').textContent, hashLeft: location.hash }));
  await page.screenshot({ path: shot });
  await page.close();

  // 2. the gizmo drag, on the light collision meshes so software rendering keeps up with the mouse
  page = await browser.context.newPage();
  await page.goto(`${base}/?meshes=collision#pair=${code}`);
  await waitFor(page, () => window.teleop?.ready && window.teleop.stats.firstStateMs !== null && window.teleop.link.paired,
    null, 60000, 'collision page ready');
  await page.waitForTimeout(2000);
  result.rate = await page.evaluate(() => window.teleop.stats);
  const before = await page.evaluate(() => ({ payload: window.teleop.payloadCell(), q: window.teleop.view.jointValues(window.teleop.cell.arms[0].name) }));
  const c = await page.evaluate(() => window.teleop.screenOf());
  await page.mouse.move(c.x, c.y);
  await page.mouse.down();
  for (let i = 1; i <= 12; i += 1) {
    await page.mouse.move(c.x + 6 * i, c.y - 2 * i);
    await page.waitForTimeout(40);
  }
  await page.mouse.up();
  await waitFor(page, () => window.teleop.stats.motionAfterDragMs !== null, null, 60000, 'arms moving after the drag');
  await page.waitForTimeout(1500);
  result.drag = await page.evaluate((b) => ({
    before: b, after: { payload: window.teleop.payloadCell(), q: window.teleop.view.jointValues(window.teleop.cell.arms[0].name) },
    stats: window.teleop.stats, tint: window.teleop.view.lastTint ?? null,
  }), before);
  await page.close();

  // 3. a page with the wrong code is refused, and so is a raw socket that skips the hello and sends a packet
  page = await browser.context.newPage();
  await page.goto(`${base}/#pair=2222-2222`);
  await waitFor(page, () => window.teleop?.stats.refused === true, null, 60000, 'wrong code refused');
  result.refused = await page.evaluate(() => ({ stats: window.teleop.stats, status: document.getElementById('status').textContent }));
  result.rawSocket = await page.evaluate((url) => new Promise((resolve) => {
    const ws = new WebSocket(url);
    ws.binaryType = 'arraybuffer';
    let messages = 0;
    ws.onopen = () => ws.send(new Uint8Array(56).fill(1).buffer);
    ws.onmessage = () => { messages += 1; };
    ws.onclose = (ev) => resolve({ code: ev.code, reason: ev.reason, messages });
  }), `${base.replace(/^http/, 'ws')}/ws`);
  await page.close();

  result.foreign = foreignRequests(browser.requests, new URL(base).origin);
  result.requests = browser.requests.length;
  result.errors = browser.errors;
} finally {
  await browser.close();
}
emit(result);
