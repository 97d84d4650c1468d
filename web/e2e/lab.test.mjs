// The lab view in a real browser: a real nats-server (JetStream, WebSocket
// listener) with the shipped users and permissions (config/nats/auth.conf), three
// bench daemons publishing to it as `bench`, `motorlab lab` serving the page, and
// Debian's Chromium reading the benches through the NATS server alone, as the
// read-only `viewer`.
// Screenshots go to $MOTORLAB_SCREENSHOTS (default target/dashboard-screenshots).
//
//   node --test web/e2e/lab.test.mjs      (MOTORLAB_BIN=path/to/motorlab)
import assert from 'node:assert/strict';
import { readFileSync, rmSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';
import { after, before, test } from 'node:test';
import { REPO, launchBrowser, screenshotDir, startDaemon, startLab, startNats, tempDir } from './lib.mjs';

const SHOTS = screenshotDir();
const BENCHES = ['bench-1', 'bench-2', 'bench-3'];
let browser;
let nats;

before(async () => {
  browser = await launchBrowser();
  nats = await startNats({
    include: join(REPO, 'config/nats/auth.conf'),
    env: {
      MOTORLAB_NATS_BENCH_PASSWORD: 'bench-secret',
      MOTORLAB_NATS_VIEWER_PASSWORD: 'viewer-secret',
      MOTORLAB_NATS_CONTROLLER_PASSWORD: 'controller-secret',
    },
  });
});
after(async () => {
  await browser?.close();
  await nats?.stop();
  nats?.remove();
});

/** A bench daemon on the shipped configuration with `[nats]` for `bench` on
 * `server` (the shipped users' one unless given), signed in with `auth`;
 * `loop` are lines for its `[loop]` section. */
async function bench(t, name, { loop = '', server = nats, auth = 'user = "bench"\npassword = "bench-secret"' } = {}) {
  const dir = tempDir();
  const config = join(dir, 'motorlab.toml');
  const shipped = readFileSync(join(REPO, 'config/default.toml'), 'utf8').replace('[loop]', `[loop]\n${loop}`);
  writeFileSync(config, `${shipped}\n[nats]\nurl = "${server.url}"\nbench = "${name}"\nstatus_interval_s = 0.5\n${auth}\n`);
  const d = await startDaemon({ config, storage: join(dir, 'data') });
  t.after(async () => {
    await d.stop().catch(() => {});
    rmSync(dir, { recursive: true, force: true });
  });
  return { ...d, name };
}

async function until(page, fn, arg, timeout = 30_000) {
  const h = await page.waitForFunction(fn, arg, { timeout, polling: 100 });
  return h.jsonValue();
}

async function open(t, base) {
  const page = await browser.context.newPage();
  const errors = [];
  page.on('console', (m) => {
    if (m.type() === 'error') errors.push(m.text());
  });
  page.on('pageerror', (e) => errors.push(`uncaught: ${e.message}`));
  t.after(() => page.close().catch(() => {}));
  await page.goto(`${base}/`);
  await page.waitForSelector('[data-testid=bus-state][data-state=connected]', { timeout: 30_000 });
  await page.waitForSelector('body[data-ready=true]', { timeout: 30_000 });
  await noNotice(page);
  return { page, errors };
}

/** The page read the bucket and the stream without an error to show. */
async function noNotice(page) {
  const notice = await page.$eval('[data-testid=lab-notice]', (el) => (el.hidden ? '' : el.textContent));
  assert.equal(notice, '', 'the page shows an error');
}

/** The tiles as the page shows them: name, state, alarm line, link. */
function tiles(page) {
  return page.$$eval('[data-testid=tile]', (els) =>
    els.map((el) => ({
      bench: el.dataset.bench,
      state: el.dataset.state,
      alarm: el.querySelector('[data-testid=tile-alarm]').textContent,
      facts: el.querySelector('[data-testid=tile-facts]').textContent,
      link: el.querySelector('[data-testid=tile-link]').href,
    })),
  );
}

test('three benches: tiles, an alarm in colour, the feed, its history after a reload, a bench going stale', async (t) => {
  const daemons = [];
  for (const name of BENCHES) daemons.push(await bench(t, name));
  const lab = await startLab({ nats: nats.ws, extra: ['--user', 'viewer', '--password', 'viewer-secret'] });
  t.after(() => lab.stop());

  const { page, errors } = await open(t, lab.base);
  await until(page, (n) => document.querySelectorAll('[data-testid=tile][data-state=ok]').length === n, BENCHES.length);
  let shown = await tiles(page);
  assert.deepEqual(shown.map((x) => x.bench), BENCHES, 'a tile per bench, in name order');
  for (const [i, x] of shown.entries()) {
    assert.equal(x.link, `${daemons[i].base}/`, "each tile links to its bench's dashboard");
    assert.match(x.facts, /^monitoring · loop 5 ms, p99 \d+ µs, \d+ overruns$/);
    assert.equal(x.alarm, '');
  }
  // The residual's sparkline draws (min/max buckets at 20 Hz).
  await until(page, () => {
    const c = document.querySelector('[data-bench=bench-1] [data-testid=sparkline]');
    const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
    let dark = 0;
    for (let i = 0; i < d.length; i += 4) if (d[i + 3] > 0 && d[i] < 80) dark += 1;
    return dark > 20;
  });
  await page.screenshot({ path: join(SHOTS, 'lab-1-three-benches.png'), fullPage: true });

  // A sensor step on bench-2: its tile turns to alarm, the feed shows its raise.
  const res = await fetch(`${daemons[1].base}/api/experiments`, {
    method: 'POST',
    headers: { 'content-type': 'application/json' },
    body: JSON.stringify({ duration_s: 6, faults: [{ kind: 'abrupt', target: 'sensor', start_s: 1, magnitude: 0.5 }] }),
  });
  assert.equal(res.status, 201, await res.text());
  await until(page, () => document.querySelector('[data-bench=bench-2]').dataset.state === 'alarm');
  shown = await tiles(page);
  assert.match(shown[1].alarm, /^⚠ .*band upper/, shown[1].alarm);
  assert.deepEqual(shown.map((x) => x.state), ['ok', 'alarm', 'ok']);
  // The tile's state comes with the status, the feed's items with the alarm
  // subject: wait for the items themselves (an empty list is no answer).
  const raised = await until(page, () => {
    const items = [...document.querySelectorAll('[data-testid=feed-item][data-event="alarm.raised"]')].map((li) => ({
      bench: li.dataset.bench,
      id: li.dataset.msgId,
      text: li.textContent,
    }));
    return items.length > 0 && items;
  });
  assert.ok(raised.length >= 1 && raised.every((r) => r.bench === 'bench-2'), JSON.stringify(raised));
  assert.ok(raised.every((r) => /^msg_[0-9a-f]{32}$/.test(r.id)), 'each item is the event of its Nats-Msg-Id');
  assert.ok(raised.some((r) => /raised: alarm \d+ band upper/.test(r.text)), JSON.stringify(raised));
  // Each residual raise is diagnosed 1.5 s later, in the dashboard's words.
  const diagnosed = await until(page, () =>
    [...document.querySelectorAll('[data-testid=feed-item][data-event="alarm.diagnosed"]')].map((li) => li.textContent).find((t) => /band/.test(t)),
  );
  assert.match(diagnosed, /diagnosed: alarm \d+ band upper → abrupt on the sensor, [\d.]+ rad\/s/, diagnosed);
  await page.screenshot({ path: join(SHOTS, 'lab-2-bench-2-in-alarm.png'), fullPage: true });

  // After a reload, the feed's history comes from the stream: the same events, once.
  await page.reload();
  await page.waitForSelector('body[data-ready=true]', { timeout: 30_000 });
  await noNotice(page);
  const again = await until(
    page,
    (ids) => {
      const now = [...document.querySelectorAll('[data-testid=feed-item]')].map((li) => li.dataset.msgId);
      return ids.every((id) => now.includes(id)) && now;
    },
    raised.map((r) => r.id),
  );
  assert.equal(new Set(again).size, again.length, 'no event twice in the feed');

  // bench-3 stops: its tile goes stale by itself (no heartbeat for 3 × 0.5 s).
  await daemons[2].stop();
  await until(page, () => document.querySelector('[data-bench=bench-3]').dataset.state === 'stale');
  const stale = await page.textContent('[data-bench=bench-3] [data-testid=tile-state]');
  assert.match(stale, /^no heartbeat for \d+ s$/);
  assert.equal(await page.textContent('[data-testid=stale-benches]'), '1');
  await page.screenshot({ path: join(SHOTS, 'lab-3-bench-3-stale.png'), fullPage: true });
  assert.deepEqual(errors, [], 'no console errors');
});

// A bench whose loop tripped (an over-speed limit below the motor's speed at the
// monitoring voltage) runs on and says why: its tile is red, labelled LOOP
// STOPPED, with the loop's own reason.
test('a bench whose loop stopped shows LOOP STOPPED and the reason', async (t) => {
  await bench(t, 'bench-tripped', { loop: 'max_speed_rad_s = 1.0' });
  const lab = await startLab({ nats: nats.ws, extra: ['--user', 'viewer', '--password', 'viewer-secret'] });
  t.after(() => lab.stop());
  const { page, errors } = await open(t, lab.base);
  await until(page, () => document.querySelector('[data-bench=bench-tripped]')?.dataset.state === 'alarm');
  const [x] = (await tiles(page)).filter((x) => x.bench === 'bench-tripped');
  assert.equal(await page.textContent('[data-bench=bench-tripped] [data-testid=tile-state]'), 'LOOP STOPPED');
  assert.match(x.facts, /^stopped · loop stopped: over-speed trip at tick \d+: measured [\d.]+ rad\/s, limit 1 rad\/s; output set to 0 V$/, x.facts);
  await page.screenshot({ path: join(SHOTS, 'lab-4-loop-stopped.png'), fullPage: true });
  assert.deepEqual(errors, [], 'no console errors');
});

// A lab whose nats-server takes one token (`authorization { token }`) instead of
// users: the bench signs in with `[nats] token`, the lab view with the token from
// MOTORLAB_LAB_TOKEN (what a unit's secret sets), and the page reads the bench.
test('a token-only nats-server: the bench and the lab view sign in with the token', async (t) => {
  const dir = tempDir();
  t.after(() => rmSync(dir, { recursive: true, force: true }));
  const auth = join(dir, 'token.conf');
  writeFileSync(auth, 'authorization { token: "lab-token-4711" }\n');
  const server = await startNats({ include: auth });
  t.after(async () => {
    await server.stop();
    server.remove();
  });
  await bench(t, 'bench-t', { server, auth: 'token = "lab-token-4711"' });
  // Without the token the page is refused, and says so.
  const refused = await startLab({ nats: server.ws });
  t.after(() => refused.stop());
  const page = await browser.context.newPage();
  t.after(() => page.close().catch(() => {}));
  await page.goto(`${refused.base}/`);
  await page.waitForSelector('[data-testid=bus-state][data-state=refused]', { timeout: 30_000 });
  assert.match(
    await page.textContent('[data-testid=lab-notice]'),
    /^The lab's NATS server at ws:\/\/127\.0\.0\.1:\d+ refused this view's sign-in \(.*[Aa]uthorization [Vv]iolation.*\): check motorlab lab's --user and --password, or --token\. Retrying in 5 s\.$/,
  );
  const lab = await startLab({ nats: server.ws, env: { MOTORLAB_LAB_TOKEN: 'lab-token-4711' } });
  t.after(() => lab.stop());
  const { page: signed, errors } = await open(t, lab.base);
  await until(signed, () => document.querySelector('[data-bench=bench-t]')?.dataset.state === 'ok');
  assert.deepEqual(errors, [], 'no console errors');
});

// The page's settings (/lab.json) do not come (the lab process restarting, a
// proxy's error page): it says so and tries again, then goes on by itself.
test('a page whose settings fail to load says so and retries', async (t) => {
  const lab = await startLab({ nats: nats.ws, extra: ['--user', 'viewer', '--password', 'viewer-secret'] });
  t.after(() => lab.stop());
  const page = await browser.context.newPage();
  t.after(() => page.close().catch(() => {}));
  let refused = 0;
  await page.route('**/lab.json', (route) => {
    refused += 1;
    return route.fulfill({ status: 503, body: 'restarting' });
  });
  await page.goto(`${lab.base}/`);
  await page.waitForSelector('[data-testid=lab-notice]:not([hidden])', { timeout: 30_000 });
  assert.match(
    await page.textContent('[data-testid=lab-notice]'),
    /^Cannot read this page's settings \(\/lab\.json\) from motorlab lab: 503 .*Retrying in 5 s\.$/,
  );
  await page.unroute('**/lab.json');
  await page.waitForSelector('[data-testid=bus-state][data-state=connected]', { timeout: 30_000 });
  await page.waitForSelector('body[data-ready=true]', { timeout: 30_000 });
  await noNotice(page);
  assert.ok(refused >= 1);
});

test('motorlab lab refuses a NATS URL that is not a WebSocket one, in one line', async () => {
  await assert.rejects(startLab({ nats: nats.url }), (e) => {
    assert.match(e.message, /--nats "nats:\/\/127\.0\.0\.1:\d+": the NATS server's WebSocket listener/);
    return true;
  });
});
