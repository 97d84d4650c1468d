// The dashboard in a real browser (Debian's Chromium through playwright-core) against
// a real daemon on a loopback port, as a lab member uses it. Each test starts its own
// daemon on the simulated card with its own storage. Screenshots of each step go to
// $MOTORLAB_SCREENSHOTS (default target/dashboard-screenshots).
//
//   node --test web/e2e/dashboard.test.mjs      (MOTORLAB_BIN=path/to/motorlab)
import assert from 'node:assert/strict';
import { readFileSync, rmSync, writeFileSync } from 'node:fs';
import { join } from 'node:path';
import { after, before, test } from 'node:test';
import { REPO, launchBrowser, screenshotDir, startDaemon, tempDir } from './lib.mjs';

const SHOTS = screenshotDir();
let browser;

before(async () => {
  browser = await launchBrowser();
});
after(async () => {
  await browser?.close();
});

/** A daemon with its own storage, removed afterwards. */
async function daemon(t, opts = {}) {
  const storage = tempDir();
  const d = await startDaemon({ storage, ...opts });
  t.after(async () => {
    await d.stop().catch(() => {});
    rmSync(storage, { recursive: true, force: true });
  });
  return { ...d, storage };
}

/**
 * The dashboard in a new page. Console errors and page errors are collected; those
 * logged while `expectOffline()` is in force (the daemon down on purpose) are the
 * browser reporting refused connections, and are kept apart.
 */
async function open(t, base, query = '') {
  const page = await browser.context.newPage();
  const errors = [];
  const offline = [];
  let isOffline = false;
  page.on('console', (m) => {
    if (m.type() === 'error') (isOffline ? offline : errors).push(m.text());
  });
  page.on('pageerror', (e) => errors.push(`uncaught: ${e.message}`));
  t.after(() => page.close().catch(() => {}));
  await page.goto(`${base}/${query}`);
  await page.waitForSelector('[data-testid=ws-state][data-state=connected]', { timeout: 60_000 });
  return {
    page,
    errors,
    offline,
    expectOffline(on) {
      isOffline = on;
    },
  };
}

async function shot(page, name) {
  const path = join(SHOTS, name);
  await page.screenshot({ path, fullPage: true });
  return path;
}

/** Waits until `fn` (evaluated in the page) is truthy; returns its value. */
async function until(page, fn, arg, timeout = 20_000) {
  const h = await page.waitForFunction(fn, arg, { timeout, polling: 100 });
  return h.jsonValue();
}

// --- canvas pixels ---------------------------------------------------------------

/**
 * In the page: how many pixels of one chart's plot area (uPlot's bbox, device px)
 * belong to each named colour class, over columns [x0, x1) and rows [y0, y1)
 * relative to the plot area (the whole area by default). Classes, not exact colours:
 * a 1 px antialiased line lands on two rows half-blended with the background.
 */
function countPixels(page, chart, classes, region = {}) {
  return page.evaluate(
    ({ chart, classes, region }) => {
      const is = {
        // y (#0072B2) or ŷ (#E69F00, dashed over y), alone or blended: saturated
        // or dark, unlike the white background and the grey grid.
        speed: (r, g, b) => Math.max(r, g, b) - Math.min(r, g, b) > 60 || Math.max(r, g, b) < 170,
        // r, #1f2328: dark and grey.
        ink: (r, g, b) => Math.max(r, g, b) < 170 && Math.max(r, g, b) - Math.min(r, g, b) < 40,
        // u applied, #CC79A7: red and blue over green, down to a third of its
        // strength (a flat 1 px line on a pixel boundary is two half-strength rows).
        purple: (r, g, b) => r - g > 20 && b - g > 8 && r > b,
        // the alarm side bar, solid #D55E00.
        vermillion: (r, g, b) => r > 190 && g > 70 && g < 120 && b < 30,
      };
      const u = window.__motorlab.charts[chart];
      const { left, top, width, height } = u.bbox;
      const x0 = Math.max(0, Math.floor(left + (region.x0 ?? 0)));
      const x1 = Math.min(left + width, Math.ceil(left + (region.x1 ?? width)));
      const y0 = Math.max(0, Math.floor(top + (region.y0 ?? 0)));
      const y1 = Math.min(top + height, Math.ceil(top + (region.y1 ?? height)));
      if (x1 <= x0 || y1 <= y0) return { total: 0, width: 0, counts: classes.map(() => 0), columns: classes.map(() => 0) };
      const w = x1 - x0;
      const img = u.ctx.getImageData(x0, y0, w, y1 - y0).data;
      if (region.alongData) {
        // The columns the drawn samples cover where consecutive ticks join (a
        // missed period is a deliberate break in the line), how many of them hold
        // a pixel of the class, and the first few that do not.
        const { charts } = window.__motorlab;
        const v = charts.view;
        const ring = v.ring;
        const want = new Set();
        // Inside runs of consecutive ticks only: the stub of line that ends at a
        // break is too short to be seen.
        const joined = (i) => i >= 1 && i < ring.len && ring.tick[ring.idx(i)] - ring.tick[ring.idx(i - 1)] === 1;
        const col = (tick) => Math.floor(u.valToPos(tick * v.periodS, 'x', true)) - x0;
        // Columns near a break are not asked for: below one sample per column the
        // line is min/max per column, and the column a missed period falls in (and
        // its neighbours) may hold only the stub that ends there. A clean-clone run
        // whose loop missed 13 periods in the 5 s failed on exactly those columns.
        const nearBreak = new Set();
        for (let i = 1; i < ring.len; i++) {
          if (joined(i)) continue;
          const c = col(ring.tick[ring.idx(i)]);
          for (let k = c - 3; k <= c + 3; k++) nearBreak.add(k);
        }
        for (let i = 1; i < ring.len; i++) {
          const a = ring.idx(i - 1);
          const b = ring.idx(i);
          if (!joined(i - 1) || !joined(i) || !joined(i + 1)) continue;
          const xa = ring.tick[a] * v.periodS;
          const xb = ring.tick[b] * v.periodS;
          if (xa < v.xmin || xb > charts.lastX) continue;
          const ca = col(ring.tick[a]);
          const cb = col(ring.tick[b]);
          // Column 0 is the plot's clipped edge (it failed once with the rest).
          for (let c = Math.max(1, ca); c <= Math.min(w - 1, cb); c++) if (!nearBreak.has(c)) want.add(c);
        }
        let covered = 0;
        const missing = [];
        for (const c of want) {
          let hit = false;
          for (let y = 0; y < y1 - y0; y++) {
            const i = (y * w + c) * 4;
            const al = img[i + 3] / 255;
            const [r, g, b] = [0, 1, 2].map((k) => img[i + k] * al + 255 * (1 - al));
            if (is[classes[0]](r, g, b)) {
              covered++;
              hit = true;
              break;
            }
          }
          if (!hit) missing.push(c);
        }
        return { expected: want.size, covered, missing: missing.slice(0, 20) };
      }
      const counts = classes.map(() => 0);
      const hitColumns = classes.map(() => new Set());
      for (let i = 0; i < img.length; i += 4) {
        // The canvas is transparent over the white page: composite before judging.
        const a = img[i + 3] / 255;
        const [r, g, b] = [0, 1, 2].map((k) => img[i + k] * a + 255 * (1 - a));
        for (let c = 0; c < classes.length; c++) {
          if (is[classes[c]](r, g, b)) {
            counts[c]++;
            hitColumns[c].add((i / 4) % w);
          }
        }
      }
      return { total: w * (y1 - y0), width: w, counts, columns: hitColumns.map((h) => h.size) };
    },
    { chart, classes, region },
  );
}

const SPEED = 'speed';
const INK = 'ink';
const PURPLE = 'purple';
const VERMILLION = 'vermillion';

/** The canvas column (device px) of a loop time t (s) on one chart. */
function columnOf(page, chart, t) {
  return page.evaluate(({ chart, t }) => {
    const u = window.__motorlab.charts[chart];
    return u.valToPos(t, 'x', true) - u.bbox.left;
  }, { chart, t });
}

// --- tests ----------------------------------------------------------------------

test('the page loads without console errors, and the charts draw the live stream', async (t) => {
  const d = await daemon(t);
  const { page, errors } = await open(t, d.base);
  // Five seconds of samples: half the 10 s window.
  await until(page, () => window.__motorlab.stream.ring.len >= 1000 && window.__motorlab.charts.draws > 2);
  const drawn = await page.evaluate(() => window.__motorlab.charts.draws);
  await until(page, (n) => window.__motorlab.charts.draws > n, drawn);

  // Each chart draws its series across the time the samples cover: every pixel
  // column between two consecutive samples holds a pixel of the series' colour.
  for (const [chart, cls] of [
    ['speed', SPEED],
    ['residual', INK],
    ['voltage', PURPLE],
  ]) {
    const { expected, covered, missing } = await countPixels(page, chart, [cls], { alongData: true });
    assert.ok(expected > 300, `${chart}: the samples span ${expected} px`);
    if (covered < 0.98 * expected) {
      // What a rare failure needs to be understood: the ring's breaks, the stream's
      // gaps and reconnections, and the loop's missed periods.
      const seen = await page.evaluate(() => {
        const { stream, charts } = window.__motorlab;
        const ring = stream.ring;
        const holes = [];
        for (let i = 1; i < ring.len; i++) {
          const a = ring.tick[ring.idx(i - 1)];
          const b = ring.tick[ring.idx(i)];
          if (b !== a + 1) holes.push(`${a}->${b}`);
        }
        return { missed: stream.missed, reconnects: stream.reconnects, holes: holes.slice(-20), xmin: charts.view.xmin, lastX: charts.lastX };
      });
      const loop = (await (await page.request.get(`${d.base}/api/status`)).json()).loop;
      assert.fail(`${chart}: ${covered} of the ${expected} columns with samples show the line; not: ${missing.join(' ')}; page ${JSON.stringify(seen)}; loop ${JSON.stringify(loop)}`);
    }
  }

  // The line is where the data say: at a recent sample's time, the speed trace sits
  // at the row of its measured speed (6 V on the simulated motor: about 4.6 rad/s).
  const where = await page.evaluate(() => {
    const { stream, charts } = window.__motorlab;
    const r = stream.ring;
    const j = r.idx(r.len - 50);
    const u = charts.speed;
    return {
      x: u.valToPos(r.tick[j] * stream.periodS, 'x', true) - u.bbox.left,
      y: u.valToPos(r.y[j], 'y', true) - u.bbox.top,
      speed: r.y[j],
    };
  });
  assert.ok(where.speed > 3 && where.speed < 6, `measured speed ${where.speed} rad/s at 6 V`);
  const near = await countPixels(page, 'speed', [SPEED], { x0: where.x - 2, x1: where.x + 2, y0: where.y - 4, y1: where.y + 4 });
  assert.ok(near.counts[0] > 0, `no speed trace near the sample at (${where.x}, ${where.y})`);
  const far = await countPixels(page, 'speed', [SPEED], { x0: where.x - 2, x1: where.x + 2, y0: where.y + 30, y1: where.y + 60 });
  assert.equal(far.counts[0], 0, 'speed trace 30 px below the sample');

  // Live: the picture moves on as samples arrive.
  const before = await page.evaluate(() => window.__motorlab.stream.ring.lastTick());
  await until(page, (b) => window.__motorlab.stream.ring.lastTick() > b + 100, before);

  await shot(page, '01-live.png');
  assert.equal(await page.textContent('[data-testid=ws-state]'), 'connected');

  // A laptop and a wall screen: nothing scrolls sideways, the charts follow the
  // width of their panel and keep drawing.
  for (const [width, height] of [
    [900, 800],
    [2560, 1440],
  ]) {
    await page.setViewportSize({ width, height });
    await until(page, () => {
      const el = document.querySelector('[data-testid=chart-speed]');
      return Math.abs(window.__motorlab.charts.speed.width - el.clientWidth) <= 1;
    });
    const overflow = await page.evaluate(() => document.documentElement.scrollWidth - window.innerWidth);
    assert.ok(overflow <= 0, `${width} px wide: the page scrolls sideways by ${overflow} px`);
    const { expected, covered } = await countPixels(page, 'residual', [INK], { alongData: true });
    assert.ok(covered >= 0.98 * expected, `${width} px wide: ${covered} of ${expected} columns drawn`);
    await shot(page, `01-live-${width}px.png`);
  }
  assert.deepEqual(errors, [], 'console errors');
});

test('the abrupt scenario started from the page raises an alarm at its scheduled time, shaded on the residual chart', async (t) => {
  const d = await daemon(t);
  // The 60 s window: the episode's start stays in view however late (a loaded
  // machine) the page is looked at; in the 10 s one it scrolled out after 7 s.
  const { page, errors } = await open(t, d.base, '?window=60');
  await page.waitForSelector('[data-testid=scenario-abrupt]');
  const scenarios = await (await page.request.get(`${d.base}/api/scenarios`)).json();
  const abrupt = scenarios.find((s) => s.name === 'abrupt').schedule;
  const faultStart = abrupt.faults[0].start_s;

  // Fault-free monitoring: no alarm anywhere on the page.
  assert.equal(await page.locator('[data-testid=alarm-entry]').count(), 0);
  assert.ok(await page.isHidden('[data-testid=alarm-banner]'));
  assert.equal((await countPixels(page, 'residual', [VERMILLION])).counts[0], 0, 'an alarm shade before any fault');

  await page.click('[data-testid=scenario-abrupt]');
  // config/default.toml runs a ramp GLR and a CUSUM beside the band: each raises an
  // alarm of its own, named in its entry. The band's is the paper's.
  const entry = page.locator('[data-testid=alarm-entry][data-state=raised][data-detector=band]').first();
  await entry.waitFor({ timeout: 40_000 });
  const text = await entry.textContent();
  const m = /exp #(\d+) t = ([\d.]+) s/.exec(text);
  assert.ok(m, `the log entry names its experiment and time: ${text}`);
  const id = Number(m[1]);
  const tAlarm = Number(m[2]);
  // Two samples outside the band raise: detected within 0.1 s of the fault.
  assert.ok(tAlarm >= faultStart && tAlarm < faultStart + 0.1, `alarm at t = ${tAlarm} s, fault at ${faultStart} s`);
  assert.match(text, /above upper/, 'the +0.5 rad/s sensor fault is above the band');

  assert.ok(await page.isVisible('[data-testid=alarm-banner]'), 'the banner is up');
  assert.match(await page.textContent('[data-testid=alarm-banner-text]'), new RegExp(`ALARM.*experiment #${id}`));
  const detectors = await until(page, () => {
    const raised = [...document.querySelectorAll('[data-testid=alarm-entry][data-state=raised]')];
    return raised.length === 3 ? raised.map((li) => li.querySelector('[data-testid=alarm-entry-detector]')?.textContent).sort() : null;
  });
  assert.deepEqual(detectors, ['band', 'cusum', 'ramp']);
  await until(page, () => document.querySelector('[data-testid=alarm-count]').textContent === '3');
  // The banner: the band's alarm in full, the two others after it in short.
  assert.match(
    await page.textContent('[data-testid=alarm-banner-text]'),
    new RegExp(`^ALARM — residual ▲ above upper threshold \\(r = 0\\.\\d+\\) since [\\d:.]+, experiment #${id} at t = ${tAlarm.toFixed(3)} s — also (cusum|ramp) ▲ since [\\d:.]+, (cusum|ramp) ▲ since [\\d:.]+$`),
  );
  // 1.5 s after each raise its diagnosis comes: the +0.5 rad/s sensor step, in the
  // live entry and in the history's row of that episode.
  const diagnosis = await until(page, () => document.querySelector('[data-testid=alarm-entry][data-detector=band] [data-testid=alarm-entry-diagnosis]')?.textContent);
  assert.match(diagnosis, /abrupt on the sensor, 0\.[45]\d\d rad\/s/);
  const alarmId = await entry.getAttribute('data-alarm-id');
  const row = page.locator(`[data-testid=alarm-row][data-alarm-id="${alarmId}"]`);
  await until(page, (id) => !!document.querySelector(`[data-testid=alarm-row][data-alarm-id="${id}"] [data-testid=alarm-diagnosis]`), alarmId);
  assert.equal(await row.locator('[data-testid=alarm-detector]').textContent(), 'band');
  assert.match(await row.locator('[data-testid=alarm-diagnosis]').textContent(), /abrupt on the sensor/);

  // The charts draw the episode: it starts at the alarm, in the experiment's time.
  const ep = await until(page, (id) => {
    const { stream, charts } = window.__motorlab;
    const e = stream.experiments.get(id);
    const first = charts.episodes[0];
    // Drawn whole, its start inside the window, and 2 s long: wide enough at 60 s
    // (the run's 10 s keep the alarm up for 7 s).
    if (!e || !first || first.x1 - first.x0 < 2 || first.x0 <= charts.view.xmin) return null;
    return { x0: first.x0, x1: first.x1, side: first.side, origin: e.origin * stream.periodS };
  }, id);
  assert.equal(ep.side, 'upper');
  assert.ok(Math.abs(ep.x0 - ep.origin - tAlarm) < 0.011, `episode from ${ep.x0 - ep.origin} s, alarm at ${tAlarm} s`);

  // In pixels: the side bar along the top edge over the episode, a warm shade down
  // the plot inside it, neither before the fault.
  const a = await columnOf(page, 'residual', ep.x0);
  const b = await columnOf(page, 'residual', ep.x1);
  const pre = await columnOf(page, 'residual', ep.origin + 1.0);
  assert.ok(b - a > 20, `episode ${b - a} px wide`);
  const bar = await countPixels(page, 'residual', [VERMILLION], { x0: a + 2, x1: b - 2, y0: 0, y1: 4 });
  assert.ok(bar.counts[0] > 0.8 * bar.total, `side bar: ${bar.counts[0]} of ${bar.total} pixels`);
  const warm = (x) =>
    page.evaluate(
      ({ x }) => {
        const u = window.__motorlab.charts.residual;
        const { left, top, height } = u.bbox;
        const img = u.ctx.getImageData(Math.round(left + x), Math.round(top + 8), 1, Math.round(height - 16)).data;
        let n = 0;
        for (let i = 0; i < img.length; i += 4) {
          const a = img[i + 3] / 255; // over the white page
          const r = img[i] * a + 255 * (1 - a);
          const b = img[i + 2] * a + 255 * (1 - a);
          const g = img[i + 1] * a + 255 * (1 - a);
          // The alarm shade (over the fault window's lighter one): warm and darker
          // in green than the fault window alone (about 250, 238, 209).
          if (r > 200 && r - b > 50 && g < 225) n++;
        }
        return n / (img.length / 4);
      },
      { x },
    );
  const inside = await warm((a + b) / 2);
  const outside = await warm(pre);
  assert.ok(inside > 0.7, `shaded fraction inside the episode ${inside}`);
  assert.ok(outside < 0.05, `shaded fraction before the fault ${outside}`);
  assert.equal((await countPixels(page, 'residual', [VERMILLION], { x0: 0, x1: pre + 1 })).counts[0], 0, 'alarm colour before the fault');

  await shot(page, '02-abrupt-alarm.png');
  assert.deepEqual(errors, [], 'console errors');
});

/** Polls `fn` (async, in Node) until it returns a truthy value; fails after `ms` saying `what`. */
async function poll(fn, what, ms = 30_000) {
  const deadline = Date.now() + ms;
  for (;;) {
    const v = await fn();
    if (v) return v;
    assert.ok(Date.now() < deadline, `${what}: not within ${ms / 1000} s`);
    await new Promise((r) => setTimeout(r, 100)); // the poll's interval, not a wait for the daemon
  }
}

test('an alarm raised before the page opened is in its history, and acknowledging it there records the comment', async (t) => {
  const d = await daemon(t);
  const rest = browser.context.request;
  // A band no residual fits in: monitoring raises an alarm at once, and it stays open.
  const put = await rest.put(`${d.base}/api/residual`, { data: { lower: -1e-9, upper: 1e-9 } });
  assert.equal(put.status(), 200, await put.text());
  const alarm = await poll(async () => {
    const r = await rest.get(`${d.base}/api/alarms?state=open`);
    assert.equal(r.status(), 200, await r.text());
    return (await r.json()).items.find((a) => a.kind === 'residual');
  }, 'the daemon logs the alarm');

  const { page, errors } = await open(t, d.base);
  const row = page.locator(`[data-testid=alarm-row][data-alarm-id="${alarm.id}"]`);
  await row.waitFor({ timeout: 20_000 });
  assert.equal(await row.getAttribute('data-state'), 'open');
  assert.equal(await row.getAttribute('data-acknowledged'), 'false');
  assert.match(await row.textContent(), /residual/);
  assert.ok(await page.isHidden('[data-testid=alarm-history-empty]'), 'the history is not said to be empty');
  assert.doesNotMatch(await page.textContent('body'), /No alarm since this page opened/i, 'the old empty text is gone');
  // The header counts what the daemon counts as unacknowledged.
  const unack = async () => (await (await rest.get(`${d.base}/api/status`)).json()).alarm_log.unacknowledged;
  const before = await unack();
  assert.ok(before >= 1, `${before} unacknowledged`);
  await until(page, (n) => document.querySelector('[data-testid=unack-count]').textContent === String(n), before);
  await shot(page, '13-alarm-history.png');

  // Acknowledged from its row, with a name and a comment.
  const comment = 'bearing noise, checked from the dashboard';
  await page.fill('[data-testid=alarm-ack-by]', 'e2e operator');
  await row.locator('[data-testid=alarm-ack-comment]').fill(comment);
  await row.locator('[data-testid=alarm-ack-button]').click();
  await page.waitForSelector(`[data-testid=alarm-row][data-alarm-id="${alarm.id}"][data-acknowledged=true]`, { timeout: 20_000 });
  const r = await rest.get(`${d.base}/api/alarms/${alarm.id}`);
  assert.equal(r.status(), 200, await r.text());
  const record = await r.json();
  assert.equal(record.acknowledged, true);
  assert.equal(record.acknowledged_by, 'e2e operator');
  assert.equal(record.comment, comment);
  assert.ok(Number.isFinite(record.acknowledged_unix_ms), `acknowledged at ${record.acknowledged_unix_ms}`);
  assert.match(await row.textContent(), /e2e operator/);
  assert.equal(await page.evaluate(() => localStorage.getItem('motorlab.by')), 'e2e operator');
  // The count follows: one fewer than before (the episode stays open, not raised again).
  await until(page, (n) => document.querySelector('[data-testid=unack-count]').textContent === String(n), before - 1);
  assert.equal(await unack(), before - 1);

  // Its row shows its context in the charts: the look-back over the record's range,
  // with the band it was raised under (not the current one, were it changed).
  await row.locator('td').first().click();
  const shown = await until(page, (id) => {
    const { lookback, charts } = window.__motorlab;
    const v = charts.view;
    return lookback.context?.id === id && lookback.shownState() === 'ready' && v.clock ? { band: v.band, xmin: v.xmin, xmax: v.xmax } : null;
  }, alarm.id);
  assert.deepEqual(shown.band, record.band);
  assert.ok(Math.abs(shown.xmin * 1000 - record.context.from_unix_ms) < 1, `from ${shown.xmin * 1000}, context from ${record.context.from_unix_ms}`);
  assert.match(await page.textContent('[data-testid=stream-status]'), new RegExp(`alarm #${alarm.id}`));
  await shot(page, '14-alarm-context.png');
  assert.deepEqual(errors, [], 'console errors');
});

test('acknowledge all from the page acknowledges every unacknowledged alarm under the name given', async (t) => {
  const d = await daemon(t);
  const rest = browser.context.request;
  const put = await rest.put(`${d.base}/api/residual`, { data: { lower: -1e-9, upper: 1e-9 } });
  assert.equal(put.status(), 200, await put.text());
  const unack = async () => (await (await rest.get(`${d.base}/api/status`)).json()).alarm_log.unacknowledged;
  await poll(async () => (await unack()) >= 1, 'the daemon logs the alarm');
  const { page, errors } = await open(t, d.base);
  await page.waitForSelector('[data-testid=alarm-row][data-acknowledged=false]', { timeout: 20_000 });
  // Without a name it is refused, and nothing changes.
  await page.fill('[data-testid=alarm-ack-by]', '');
  await page.click('[data-testid=alarm-ack-all]');
  await poll(async () => /by is required/.test(await page.textContent('body')), 'the refusal is shown');
  assert.ok((await unack()) >= 1);
  await page.fill('[data-testid=alarm-ack-by]', 'night shift');
  await page.click('[data-testid=alarm-ack-all]');
  await poll(async () => (await unack()) === 0, 'every alarm acknowledged');
  await until(page, () => document.querySelector('[data-testid=unack-count]').textContent === '0');
  const { items } = await (await rest.get(`${d.base}/api/alarms?acknowledged=true`)).json();
  assert.ok(items.length >= 1 && items.every((a) => a.acknowledged_by === 'night shift'), JSON.stringify(items));
  await page.waitForSelector('[data-testid=alarm-row][data-acknowledged=true]', { timeout: 20_000 });
  // The refused request is the browser's one logged line (a 422 resource load).
  assert.deepEqual(errors.filter((e) => !/status of 422/.test(e)), [], 'console errors');
});

test('shelving from the page is the daemon\'s, shown with who and why, and ended from the page', async (t) => {
  const d = await daemon(t);
  const rest = browser.context.request;
  const { page, errors } = await open(t, d.base);
  await page.selectOption('[data-testid=shelve-duration]', '900');
  await page.fill('[data-testid=shelve-by]', 'e2e operator');
  await page.fill('[data-testid=shelve-reason]', 'bench maintenance');
  await page.click('[data-testid=shelve-submit]');
  await page.waitForSelector('[data-testid=shelve-status][data-shelved=true]', { timeout: 20_000 });
  const { shelving } = await (await rest.get(`${d.base}/api/shelve`)).json();
  assert.equal(shelving.by, 'e2e operator');
  assert.equal(shelving.reason, 'bench maintenance');
  assert.ok(Math.abs(shelving.until_unix_ms - shelving.since_unix_ms - 900_000) < 1000, `shelved for ${(shelving.until_unix_ms - shelving.since_unix_ms) / 1000} s`);
  assert.match(await page.textContent('[data-testid=shelve-status]'), /Shelved until .* by e2e operator: bench maintenance/);
  assert.ok(await page.isVisible('[data-testid=shelved-pill]'));
  await shot(page, '15-shelved.png');
  await page.click('[data-testid=unshelve-button]');
  await page.waitForSelector('[data-testid=shelve-status][data-shelved=false]', { timeout: 20_000 });
  assert.equal((await (await rest.get(`${d.base}/api/shelve`)).json()).shelving, null);
  assert.deepEqual(errors, [], 'console errors');
});

test('fault and start labels stay whole inside the plot, also when the window starts inside the fault', async (t) => {
  const d = await daemon(t);
  const { page, errors } = await open(t, d.base);
  // A fault that starts after the 10 s window has filled (so the window's right edge
  // follows the newest sample) and lasts longer than the window: the window first
  // ends just after the fault's start (its label at the right edge), then starts
  // inside it (the label's start x left of the plot).
  const schedule = { name: 'e2e-label', duration_s: 24, faults: [{ kind: 'incipient', target: 'sensor', start_s: 10.5, slope_per_s: 0.12 }] };
  const label = 'incipient sensor 0.12/s';
  // Where the speed chart really draws its labels: each fillText of a fault or
  // start/end label, with the plot's edges and whether the fault began before the
  // window, recorded as it is drawn (every frame, none missed between two polls).
  await page.evaluate((label) => {
    const { charts } = window.__motorlab;
    const u = charts.speed;
    const fill = u.ctx.fillText;
    window.__labels = [];
    u.ctx.fillText = function (text, x, y, ...rest) {
      if (text === label || /^[▶■] #\d+$/.test(text)) {
        const f = charts.view.faults.find((f) => f.label === text);
        // The ink's extent as drawn, whatever the alignment in force.
        const m = this.measureText(text);
        window.__labels.push({
          text,
          x: x - m.actualBoundingBoxLeft,
          w: m.actualBoundingBoxLeft + m.actualBoundingBoxRight,
          left: u.bbox.left,
          right: u.bbox.left + u.bbox.width,
          anchor: f ? u.valToPos(f.x0, 'x', true) : null,
          pad: 3 * (window.devicePixelRatio || 1),
          inside: f ? f.x0 < charts.view.xmin : false,
        });
      }
      return fill.call(this, text, x, y, ...rest);
    };
  }, label);
  const created = await page.request.post(`${d.base}/api/experiments`, { data: schedule });
  assert.equal(created.status(), 201, await created.text());
  // Until a frame has drawn the label with the window starting a second inside the
  // fault (21.5 s of loop time after the experiment's start).
  await until(
    page,
    (label) => {
      const v = window.__motorlab.charts.view;
      const f = v.faults.find((f) => f.label === label);
      return f && v.xmin > f.x0 + 1 && window.__labels.some((l) => l.text === label && l.inside);
    },
    label,
    60_000,
  );
  const drawn = await page.evaluate(() => window.__labels);
  const faults = drawn.filter((l) => l.text === label);
  const px = (l) => `${l.text} at x ${l.x.toFixed(1)}, ${l.w.toFixed(1)} px wide, plot ${l.left.toFixed(1)}…${l.right.toFixed(1)}`;
  // Both edges were exercised: drawn 3 px right of its start, the label would have
  // run past the right edge, and later begun left of the plot.
  assert.ok(faults.some((l) => l.anchor + l.pad + l.w > l.right), 'no frame drew the fault label near the right edge');
  assert.ok(faults.some((l) => l.anchor < l.left), 'no frame drew the fault label with its start left of the plot');
  for (const l of [...faults, ...drawn.filter((l) => l.text !== label)]) {
    assert.ok(l.x >= l.left && l.x + l.w <= l.right + 0.5, `cut by the plot's edge: ${px(l)}`);
  }
  // With room on both sides (its pad on each), the label starts just right of the
  // fault's start.
  const free = faults.filter((l) => l.anchor >= l.left && l.anchor + 2 * l.pad + l.w < l.right - 1);
  assert.ok(free.length > 0, 'no frame drew the fault label in the middle of the plot');
  for (const l of free) assert.ok(Math.abs(l.x - l.anchor - l.pad) < 2, `start at x ${l.anchor.toFixed(1)}: ${px(l)}`);
  // Inside the fault, the label sits at the plot's left edge, readable.
  const last = faults[faults.length - 1];
  assert.ok(last.inside && last.x - last.left < 10, `window inside the fault: ${px(last)}`);
  await shot(page, '07-fault-label.png');
  assert.deepEqual(errors, [], 'console errors');
});

test('stopping the daemon shows "disconnected"; restarting it recovers the stream', async (t) => {
  const d = await daemon(t);
  const s = await open(t, d.base);
  const { page } = s;
  await until(page, () => window.__motorlab.stream.ring.len > 200);

  s.expectOffline(true);
  await d.stop();
  await page.waitForSelector('[data-testid=ws-state][data-state=disconnected]', { timeout: 10_000 });
  assert.equal(await page.textContent('[data-testid=ws-state]'), 'disconnected');
  // It stays "disconnected" through its retries (no flicker to "connecting"): every
  // change of the indicator is recorded until two more reconnection attempts have
  // failed, whatever time that takes.
  const retries = await page.evaluate(() => {
    const el = document.querySelector('[data-testid=ws-state]');
    window.__wsStates = [];
    new MutationObserver(() => window.__wsStates.push(`${el.dataset.state}/${el.textContent}`)).observe(el, {
      attributes: true,
      childList: true,
      characterData: true,
      subtree: true,
    });
    return window.__motorlab.stream.reconnects;
  });
  await until(page, (r) => window.__motorlab.stream.reconnects >= r + 2, retries);
  assert.deepEqual(await page.evaluate(() => window.__wsStates), [], 'the indicator changed during the retries');
  assert.equal(await page.textContent('[data-testid=ws-state]'), 'disconnected');
  await shot(page, '03-disconnected.png');

  // Same port, same storage: what a restart of the service does.
  const again = await startDaemon({ storage: d.storage, listen: d.addr });
  t.after(() => again.stop().catch(() => {}));
  await page.waitForSelector('[data-testid=ws-state][data-state=connected]', { timeout: 60_000 });
  s.expectOffline(false);
  // The new daemon's loop counts from tick 0 again: the page starts a new trace and
  // it grows.
  const tick = await until(page, () => {
    const l = window.__motorlab.stream.last;
    return l && l.tick < 5000 ? l.tick : null;
  });
  await until(page, (t0) => window.__motorlab.stream.last.tick > t0 + 200, tick);
  assert.match(await page.textContent('[data-testid=stream-status]'), /^live/);
  const reconnects = await page.evaluate(() => window.__motorlab.stream.reconnects);
  assert.ok(reconnects >= 1);
  await shot(page, '04-recovered.png');
  assert.deepEqual(s.errors, [], 'console errors outside the outage');
  // What the browser logged during the outage is about the refused connections only.
  for (const e of s.offline) assert.match(e, /WebSocket|ERR_CONNECTION_REFUSED|Failed to load resource/, e);
});

test('a daemon that goes silent without closing is noticed and reconnected', async (t) => {
  // Stopped for ~15 s, the loop misses 3000 periods: a deadman that waits longer, so
  // the stream goes on afterwards.
  const dir = tempDir();
  t.after(() => rmSync(dir, { recursive: true, force: true }));
  const config = join(dir, 'patient.toml');
  const text = readFileSync(join(REPO, 'config/default.toml'), 'utf8').replace(/^deadman_misses = \d+$/m, 'deadman_misses = 100000');
  assert.match(text, /deadman_misses = 100000/);
  writeFileSync(config, text);
  const d = await daemon(t, { config });
  const s = await open(t, d.base);
  const { page } = s;
  await until(page, () => window.__motorlab.stream.ring.len > 200);
  // SIGSTOP: the socket stays open, nothing arrives (a pulled cable, a hung host).
  s.expectOffline(true);
  process.kill(d.pid, 'SIGSTOP');
  try {
    await page.waitForSelector('[data-testid=ws-state][data-state=disconnected]', { timeout: 20_000 });
    assert.match(await page.textContent('[data-testid=notice]'), /no data from the daemon/);
  } finally {
    process.kill(d.pid, 'SIGCONT');
  }
  await page.waitForSelector('[data-testid=ws-state][data-state=connected]', { timeout: 20_000 });
  s.expectOffline(false);
  const tick = await page.evaluate(() => window.__motorlab.stream.last.tick);
  await until(page, (t0) => window.__motorlab.stream.last.tick > t0 + 100, tick);
  assert.deepEqual(s.errors, [], 'console errors');
});

test('a history row downloads its samples as CSV, one row per recorded sample, and replays them', async (t) => {
  const d = await daemon(t);
  const { page, errors } = await open(t, d.base);
  // Run it with a wider band than the default, and put the default back afterwards:
  // the replay must draw the band the experiment ran with.
  const band = (lower, upper) => page.request.put(`${d.base}/api/residual`, { data: { lower, upper } });
  assert.equal((await band(-0.2, 0.3)).status(), 200);
  const schedule = { name: 'e2e-csv', duration_s: 2.0, faults: [{ kind: 'abrupt', target: 'sensor', start_s: 1.0, magnitude: 0.5 }] };
  const created = await page.request.post(`${d.base}/api/experiments`, { data: schedule });
  assert.equal(created.status(), 201);
  const { id } = await created.json();

  // The page learns of the end from the stream and lists it: its history row leaves
  // queued/running (the condition itself, not a time that a loaded machine can miss).
  const row = page.locator(`[data-testid=history-row-${id}]`);
  const state = await until(
    page,
    (id) => {
      const s = document.querySelector(`[data-testid=history-state-${id}]`)?.textContent;
      return s && !/^(queued|running)/.test(s) ? s : null;
    },
    id,
    60_000,
  );
  assert.match(state, /^finished/);
  const e = await (await page.request.get(`${d.base}/api/experiments/${id}`)).json();
  assert.equal(e.state, 'finished');
  assert.equal((await band(-0.05, 0.05)).status(), 200);
  assert.ok(e.samples > 300, `${e.samples} samples recorded`);
  assert.match(await row.textContent(), new RegExp(`#${id}.*e2e-csv.*finished`));

  const [download] = await Promise.all([page.waitForEvent('download'), page.click(`[data-testid=csv-${id}]`)]);
  assert.equal(download.suggestedFilename(), `experiment-${id}.csv`);
  const file = join(SHOTS, download.suggestedFilename());
  await download.saveAs(file);
  const lines = readFileSync(file, 'utf8').trimEnd().split('\n');
  const header = lines[0].split(',');
  for (const col of ['tick', 't_s', 'u_v', 'y', 'y_hat', 'r', 'alarm']) assert.ok(header.includes(col), `CSV header ${lines[0]}`);
  assert.equal(lines.length - 1, e.samples, 'CSV rows (without the header) = recorded samples');
  const tCol = header.indexOf('t_s');
  assert.equal(Number(lines[1].split(',')[tCol]), 0, 'the first row is t = 0');

  // Replay: the recorded samples, on the charts, live paused.
  await page.click(`[data-testid=replay-${id}]`);
  await page.waitForSelector('[data-testid=replay-banner]:not([hidden])');
  assert.match(await page.textContent('[data-testid=replay-label]'), new RegExp(`Replay of #${id}.*: ${e.samples} samples`));
  await until(page, () => window.__motorlab.charts.view?.ring !== window.__motorlab.stream.ring);
  const replayed = await page.evaluate(() => ({ len: window.__motorlab.charts.view.ring.len, band: window.__motorlab.charts.view.band }));
  assert.equal(replayed.len, e.samples);
  assert.deepEqual(replayed.band, { lower: -0.2, upper: 0.3 }, 'the band recorded with the experiment');
  assert.match(await page.textContent('[data-testid=replay-label]'), /band -0\.2000 … 0\.3000 rad\/s as recorded/);
  assert.ok((await countPixels(page, 'residual', [VERMILLION])).counts[0] > 0, 'the replay shows the alarm episode');
  await shot(page, '05-history-replay.png');
  assert.deepEqual(errors, [], 'console errors');
});

test('a daemon with a token asks for it before starting an experiment, then starts it', async (t) => {
  const dir = tempDir();
  t.after(() => rmSync(dir, { recursive: true, force: true }));
  const config = join(dir, 'token.toml');
  const base = readFileSync(join(REPO, 'config/default.toml'), 'utf8');
  writeFileSync(config, `${base}\n[server]\ntoken = "bench-secret-0123456789"\n`);
  const d = await daemon(t, { config });
  const s = await open(t, d.base);
  const { page } = s;
  await page.waitForSelector('[data-testid=scenario-abrupt]');
  s.expectOffline(true); // the 401 is logged by the browser as a failed resource
  await page.click('[data-testid=scenario-abrupt]');
  await page.waitForSelector('[data-testid=token-form]:not([hidden])', { timeout: 10_000 });
  s.expectOffline(false);
  await page.fill('[data-testid=token-input]', 'bench-secret-0123456789');
  await page.click('[data-testid=token-submit]');
  // The experiment runs: the stream's samples belong to it.
  await until(page, () => Number.isInteger(window.__motorlab.stream.last?.experiment_id));
  assert.ok(await page.isHidden('[data-testid=token-form]'));
  await shot(page, '06-token.png');
  assert.deepEqual(s.errors, [], 'console errors');
  for (const e of s.offline) assert.match(e, /401|Unauthorized|Failed to load resource/, e);
});

test('the charts look back past the live buffer: dragged, zoomed, 1 h and 24 h from /api/samples, then live again', async (t) => {
  // Free pace: an experiment of four simulated minutes is recorded in seconds, before
  // the page opens, so the recording holds far more than the stream's 10 s backfill.
  const dir = tempDir();
  t.after(() => rmSync(dir, { recursive: true, force: true }));
  const config = join(dir, 'free.toml');
  const text = readFileSync(join(REPO, 'config/default.toml'), 'utf8').replace(/^voltage_v = .*$/m, (l) => `${l}\npace = "free"`);
  assert.match(text, /^pace = "free"$/m);
  writeFileSync(config, text);
  const d = await daemon(t, { config });
  // An abrupt sensor fault for its last 40 s: an alarm episode in the recording.
  const schedule = { name: 'e2e-lookback', duration_s: 240, faults: [{ kind: 'abrupt', target: 'sensor', start_s: 200, magnitude: 0.5 }] };
  const rest = browser.context.request;
  const created = await rest.post(`${d.base}/api/experiments`, { data: schedule });
  assert.equal(created.status(), 201, await created.text());
  const { id } = await created.json();
  // Until it has finished: a condition polled, failing after 120 s (a bound, not a pace).
  const deadline = Date.now() + 120_000;
  for (let state = ''; state !== 'finished'; ) {
    const e = await (await rest.get(`${d.base}/api/experiments/${id}`)).json();
    state = e.state;
    assert.ok(['queued', 'running', 'finished'].includes(state), `experiment #${id}: ${state}`);
    assert.ok(Date.now() < deadline, `experiment #${id} not finished within 120 s: ${state}`);
    if (state !== 'finished') await new Promise((r) => setTimeout(r, 100)); // the poll's interval
  }

  const { page, errors } = await open(t, d.base, '?window=60');
  const requests = [];
  page.on('request', (r) => {
    if (r.url().includes('/api/samples?') && r.url().includes('max_points=')) requests.push(r.url());
  });
  // The ring holds the backfill and what streamed since; the look-back knows which
  // wall-clock time the ring's ticks are (its anchor, from a recorded row).
  const ring0 = await until(page, () => {
    const { lookback } = window.__motorlab;
    const rr = lookback.ringRange();
    return rr ? { start: rr[0], end: rr[1] } : null;
  });
  const status = await (await rest.get(`${d.base}/api/status`)).json();
  const oldest = status.storage.oldest_unix_ms / 1000;
  assert.ok(ring0.start - oldest > 200, `the recording reaches ${ring0.start - oldest} s before the ring`);
  const pressed = () =>
    page.evaluate(() =>
      Object.fromEntries(['live', 'window-10', 'window-60', 'window-600', 'window-3600', 'window-86400'].map((id) => [id, document.querySelector(`[data-testid=${id}]`).getAttribute('aria-pressed')])),
    );
  /** Until the look-back shows data of its latest request from /api/samples; what it shows. */
  const loaded = (state = 'ready') =>
    until(
      page,
      (state) => {
        const { lookback, charts } = window.__motorlab;
        const l = lookback.loaded;
        const v = charts.view;
        if (lookback.shownState() !== state || !l || l.url !== lookback.lastUrl || v.source !== 'samples' || v.columns !== l.columns) return null;
        const b = l.data.buckets;
        const x = v.columns.x;
        const firstX = x.find((_, i) => v.columns.y[i] !== null) ?? null;
        return {
          url: l.url,
          points: l.points,
          px: l.px,
          plotWidth: charts.plotWidth(),
          bucketMs: l.bucketMs,
          periodMs: l.periodS * 1000,
          buckets: b.unix_ms.length,
          firstBucket: b.unix_ms.length ? b.unix_ms[0] / 1000 : null,
          oneTick: b.ticks.every((n) => n === 1),
          firstX,
          xmin: v.xmin,
          xmax: v.xmax,
          clock: v.clock,
          state: document.querySelector('[data-testid=lookback-state]').dataset.state,
          text: document.querySelector('[data-testid=lookback-state]').textContent,
        };
      },
      state,
      30_000,
    );

  // The anchor places the ring's ticks where the recording has them.
  const probe = await page.evaluate(() => {
    const { stream, lookback } = window.__motorlab;
    const tick = stream.ring.firstTick() + 100;
    return { tick, unixMs: lookback.toUnixS(tick * stream.periodS) * 1000 };
  });
  const rows = (await (await rest.get(`${d.base}/api/samples?from_unix_ms=${probe.unixMs - 20}&to_unix_ms=${probe.unixMs + 20}`)).json()).samples;
  const row = rows.find((r) => r.loop_tick === probe.tick);
  assert.ok(row && Math.abs(row.unix_ms - probe.unixMs) < 0.01, `loop tick ${probe.tick} at ${probe.unixMs} ms; recorded: ${JSON.stringify(row ?? rows.map((r) => r.loop_tick))}`);

  const over = await page.locator('[data-testid=chart-speed] .u-over').boundingBox();
  const y = over.y + over.height / 2;
  /** A drag on the speed chart from `a` to `b` (fractions of the plot's width), in steps. */
  const drag = async (a, b) => {
    await page.mouse.move(over.x + over.width * a, y);
    await page.mouse.down();
    for (let k = 1; k <= 10; k++) await page.mouse.move(over.x + over.width * (a + ((b - a) * k) / 10), y);
    await page.mouse.up();
  };

  // 0. Half a second back in the 10 s window: the ring holds it all, no request.
  await page.click('[data-testid=window-10]');
  await until(page, () => {
    const { stream } = window.__motorlab;
    return (stream.ring.lastTick() - stream.ring.firstTick()) * stream.periodS > 11;
  });
  await drag(0.3, 0.35);
  const fromRing = await until(page, () => {
    const { charts, stream, lookback } = window.__motorlab;
    const v = charts.view;
    return v.clock && v.source === 'ring' && lookback.shownState() === 'ready' ? { ring: v.ring === stream.ring, span: v.xmax - v.xmin, requests: lookback.requests } : null;
  });
  assert.deepEqual(fromRing, { ring: true, span: fromRing.span, requests: 0 });
  assert.ok(Math.abs(fromRing.span - 10) < 1e-6, `a 10 s window: ${fromRing.span} s`);
  await page.click('[data-testid=window-60]');
  await until(page, () => !window.__motorlab.charts.view.clock && window.__motorlab.charts.view.ring === window.__motorlab.stream.ring);

  // 1. A drag to the right on the speed chart: back in time, beyond the ring.
  await drag(0.2, 0.7);
  const dragged = await loaded();
  assert.equal(dragged.clock, true, 'the look-back plots wall-clock time');
  assert.ok(dragged.xmax < ring0.end - 15, `the window ends at ${dragged.xmax}, 15 s before ${ring0.end}`);
  assert.ok(dragged.firstX !== null && dragged.firstX < ring0.start, `the charts start at ${dragged.firstX}, before the ring's first sample at ${ring0.start}`);
  // A bucket per pixel column of the window, and half a window fetched on each side
  // (the plot's width as the request was made: the side panel's content moves it).
  assert.ok(Math.abs(dragged.px - dragged.plotWidth) < 0.15 * dragged.plotWidth, `asked for ${dragged.px} px, the plot is ${dragged.plotWidth} px wide`);
  assert.ok(Math.abs(dragged.points - 2 * dragged.px) <= 2, `max_points ${dragged.points} for ${dragged.px} px`);
  assert.ok(requests.includes(new URL(dragged.url, d.base).href), `the data came from ${dragged.url}`);
  assert.deepEqual(await pressed(), { live: 'false', 'window-10': 'false', 'window-60': 'false', 'window-600': 'false', 'window-3600': 'false', 'window-86400': 'false' });
  assert.match(await page.textContent('[data-testid=stream-status]'), /^look-back · \d\d:\d\d:\d\d/);
  await shot(page, '08-lookback-dragged.png');

  // 2. Ctrl + wheel zooms in around the pointer, down to one period per bucket.
  await page.mouse.move(over.x + over.width / 2, y);
  await page.keyboard.down('Control');
  for (let k = 0; k < 4; k++) await page.mouse.wheel(0, -500);
  await page.keyboard.up('Control');
  const zoomed = await loaded();
  assert.ok(zoomed.xmax - zoomed.xmin < 2, `zoomed to ${zoomed.xmax - zoomed.xmin} s`);
  assert.equal(zoomed.bucketMs, zoomed.periodMs, 'full resolution: a bucket is one period');
  assert.ok(zoomed.oneTick && zoomed.buckets > 100, `${zoomed.buckets} buckets of one tick each`);
  await shot(page, '09-lookback-zoomed.png');

  // 3. The 1 h window: the newest hour, the whole recording in it, alarm included.
  await page.click('[data-testid=window-3600]');
  const hour = await until(page, () => window.__motorlab.lookback.follow === 3600 && window.__motorlab.lookback.lastUrl).then(() => loaded());
  assert.ok(Math.abs(hour.xmax - hour.xmin - 3600) < 1, `1 h window: ${hour.xmax - hour.xmin} s`);
  assert.ok(hour.firstBucket !== null && hour.firstBucket < oldest + 5, `the hour starts with the recording (${hour.firstBucket - oldest} s after its first row)`);
  assert.ok(Math.abs(hour.points - hour.px) <= 2, `max_points ${hour.points} for ${hour.px} px`);
  assert.deepEqual(await pressed(), { live: 'false', 'window-10': 'false', 'window-60': 'false', 'window-600': 'false', 'window-3600': 'true', 'window-86400': 'false' });
  // In pixels: the speed trace runs across the recording left of the ring, and the
  // abrupt fault's alarm has its side bar on the residual chart.
  const a = await columnOf(page, 'speed', oldest + 5);
  const b = await columnOf(page, 'speed', ring0.start - 5);
  const trace = await countPixels(page, 'speed', [SPEED], { x0: a, x1: b });
  assert.ok(b - a > 40 && trace.columns[0] >= 0.9 * (b - a), `speed trace in ${trace.columns[0]} of the ${b - a} columns before the ring`);
  assert.ok((await countPixels(page, 'residual', [VERMILLION])).counts[0] > 0, 'the recorded alarm is shaded');
  await shot(page, '10-lookback-1h.png');

  // 4. Back another hour, before the daemon started: nothing recorded there, and said so.
  await page.click('[data-testid=lookback-earlier]');
  await page.click('[data-testid=lookback-earlier]');
  const before = await loaded('empty');
  assert.ok(before.xmax < oldest, `the window ends at ${before.xmax}, before the recording's start ${oldest}`);
  assert.equal(before.text, 'no data recorded here');
  await shot(page, '11-lookback-empty.png');

  // 24 h: the newest day, a bucket per pixel column as well.
  await page.click('[data-testid=window-86400]');
  const day = await until(page, () => window.__motorlab.lookback.follow === 86400 && window.__motorlab.lookback.lastUrl).then(() => loaded());
  assert.ok(Math.abs(day.xmax - day.xmin - 86400) < 1, `24 h window: ${day.xmax - day.xmin} s`);
  assert.ok(Math.abs(day.points - day.px) <= 2 && day.buckets > 0, `max_points ${day.points} for ${day.px} px, ${day.buckets} buckets`);
  assert.equal((await pressed())['window-86400'], 'true');

  // 5. Live again: the ring in loop seconds, the 60 s window it was in, drawn as it streams.
  await page.click('[data-testid=live]');
  await until(page, () => {
    const { charts, stream } = window.__motorlab;
    return charts.view.ring === stream.ring && !charts.view.clock && Math.abs(charts.view.xmax - charts.view.xmin - 60) < 1e-6;
  });
  assert.deepEqual(await pressed(), { live: 'true', 'window-10': 'false', 'window-60': 'true', 'window-600': 'false', 'window-3600': 'false', 'window-86400': 'false' });
  const draws = await page.evaluate(() => window.__motorlab.charts.draws);
  await until(page, (n) => window.__motorlab.charts.draws > n + 2, draws);
  const { expected, covered } = await countPixels(page, 'residual', [INK], { alongData: true });
  assert.ok(expected > 100 && covered >= 0.98 * expected, `live again: ${covered} of ${expected} columns drawn`);
  assert.match(await page.textContent('[data-testid=stream-status]'), /^live/);
  assert.equal(await page.getAttribute('[data-testid=lookback-state]', 'data-state'), 'idle');
  await shot(page, '12-live-again.png');
  assert.deepEqual(errors, [], 'console errors');
});
