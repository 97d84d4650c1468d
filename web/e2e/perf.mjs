// The dashboard's main-thread cost under the live 200 Hz stream, from Chromium's own
// performance metrics (CDP Performance.getMetrics: TaskDuration is the renderer main
// thread's busy time). A benchmark, not a test: it prints figures.
//
//   node web/e2e/perf.mjs [--window 60 ...] [--warmup 65] [--seconds 20] [--dist web/dist] [--json]
//
// It starts its own daemon (config/default.toml, simulated card, monitoring at 200 Hz)
// and measures, in the same run, the dashboard at each window given and an empty page
// on the same browser (the peer: what Chromium costs doing nothing). It also weighs
// what the daemon serves for the page, gzipped.
import { rmSync } from 'node:fs';
import { gzipSync } from 'node:zlib';
import { parseArgs } from 'node:util';
import { launchBrowser, startDaemon, tempDir } from './lib.mjs';

const { values: opt } = parseArgs({
  options: {
    window: { type: 'string', multiple: true },
    warmup: { type: 'string', default: '65' },
    seconds: { type: 'string', default: '20' },
    json: { type: 'boolean', default: false },
    // Serve this built dashboard (e.g. web/dist after `npm run build`) instead of the
    // one embedded in the binary: measures a change without rebuilding the daemon.
    dist: { type: 'string' },
  },
});
const windows = (opt.window ?? ['60']).map(Number);
const warmupS = Number(opt.warmup);
const seconds = Number(opt.seconds);

const METRICS = ['TaskDuration', 'ScriptDuration', 'LayoutDuration', 'RecalcStyleDuration', 'JSHeapUsedSize'];

async function metrics(cdp) {
  const { metrics: list } = await cdp.send('Performance.getMetrics');
  const m = Object.fromEntries(list.map((e) => [e.name, e.value]));
  return { ...Object.fromEntries(METRICS.map((k) => [k, m[k] ?? NaN])), Timestamp: m.Timestamp };
}

/** Busy fractions of the main thread over `seconds`, after `warmupS`. */
async function measure(context, url, warmup) {
  const page = await context.newPage();
  const errors = [];
  page.on('pageerror', (e) => errors.push(e.message));
  const cdp = await context.newCDPSession(page);
  await cdp.send('Performance.enable', { timeDomain: 'timeTicks' });
  await page.goto(url);
  await page.waitForTimeout(warmup * 1000);
  const a = await metrics(cdp);
  const drawsA = await page.evaluate(() => window.__motorlab?.charts.draws ?? 0);
  await page.waitForTimeout(seconds * 1000);
  const b = await metrics(cdp);
  const drawsB = await page.evaluate(() => window.__motorlab?.charts.draws ?? 0);
  const ringLen = await page.evaluate(() => window.__motorlab?.stream.ring.len ?? 0);
  await page.close();
  const wall = b.Timestamp - a.Timestamp;
  const frac = (k) => (b[k] - a[k]) / wall;
  return {
    wall_s: wall,
    main_thread: frac('TaskDuration'),
    script: frac('ScriptDuration'),
    layout: frac('LayoutDuration'),
    style: frac('RecalcStyleDuration'),
    heap_mib: b.JSHeapUsedSize / 2 ** 20,
    redraws_per_s: (drawsB - drawsA) / wall,
    samples_in_ring: ringLen,
    errors,
  };
}

/** Everything the daemon serves for the page (`/` and the assets it names), gzipped. */
async function servedBundle(base) {
  const html = await (await fetch(`${base}/`)).text();
  const assets = [...html.matchAll(/(?:src|href)="(\/[^"]+)"/g)].map((m) => m[1]);
  const files = [{ path: '/', bytes: Buffer.from(html) }];
  for (const a of assets) files.push({ path: a, bytes: Buffer.from(await (await fetch(`${base}${a}`)).arrayBuffer()) });
  const raw = files.reduce((n, f) => n + f.bytes.length, 0);
  const gz = files.reduce((n, f) => n + gzipSync(f.bytes, { level: 9 }).length, 0);
  return { files: files.map((f) => f.path), raw_bytes: raw, gzip_bytes: gz };
}

const storage = tempDir();
const daemon = await startDaemon({ storage, extra: opt.dist ? ['--web-dir', opt.dist] : [] });
const browser = await launchBrowser();
const results = [];
let bundle;
try {
  bundle = await servedBundle(daemon.base);
  const blank = await measure(browser.context, 'about:blank', 2);
  results.push({ page: 'about:blank', ...blank });
  for (const w of windows) {
    results.push({ page: `dashboard, ${w} s window`, window_s: w, ...(await measure(browser.context, `${daemon.base}/?window=${w}`, warmupS)) });
  }
} finally {
  await browser.close();
  await daemon.stop();
  rmSync(storage, { recursive: true, force: true });
}

if (opt.json) {
  console.log(JSON.stringify({ warmup_s: warmupS, seconds, bundle, results }, null, 2));
} else {
  const pct = (v) => `${(100 * v).toFixed(1)} %`;
  console.log(`served bundle: ${(bundle.gzip_bytes / 1024).toFixed(1)} kB gzip (${(bundle.raw_bytes / 1024).toFixed(1)} kB raw), ${bundle.files.join(' ')}`);
  console.log(`main-thread busy time over ${seconds} s, after ${warmupS} s of warm-up (Chromium Performance.getMetrics)`);
  for (const r of results) {
    const extra = r.window_s ? `, ${r.redraws_per_s.toFixed(1)} redraws/s, ${r.samples_in_ring} samples held, JS heap ${r.heap_mib.toFixed(1)} MiB` : '';
    console.log(`  ${r.page}: ${pct(r.main_thread)} (script ${pct(r.script)}, layout ${pct(r.layout)}, style ${pct(r.style)})${extra}`);
    if (r.errors.length) console.log(`    page errors: ${r.errors.join('; ')}`);
  }
}
