// Cross-site request forgery and DNS rebinding, as a browser really sends them
// (issue 12, finding 3): a page of another origin on the bench PC must not start,
// stop or calibrate anything on the token-less default daemon, and a page on a
// foreign name that resolves to 127.0.0.1 (DNS rebinding) must reach neither the
// REST API nor the WebSocket. Chromium's --host-resolver-rules makes
// `evil.example` resolve to 127.0.0.1, exactly as a rebinding DNS server would
// after its first answer; the attacker's page is served by a second tiny HTTP
// server on another loopback port.
//
//   node --test web/e2e/security.test.mjs      (MOTORLAB_BIN=path/to/motorlab)
import assert from 'node:assert/strict';
import { createServer } from 'node:http';
import { rmSync } from 'node:fs';
import { after, before, test } from 'node:test';
import { launchBrowser, startDaemon, tempDir } from './lib.mjs';

let browser;

before(async () => {
  browser = await launchBrowser({ args: ['--host-resolver-rules=MAP evil.example 127.0.0.1'] });
});
after(async () => {
  await browser?.close();
});

/** The token-less default daemon with its own storage, removed afterwards. */
async function daemon(t) {
  const storage = tempDir();
  const d = await startDaemon({ storage });
  t.after(async () => {
    await d.stop().catch(() => {});
    rmSync(storage, { recursive: true, force: true });
  });
  return d;
}

/** The attacker's site: any path answers a blank HTML page; its port. */
async function attackerSite(t) {
  const server = createServer((req, res) => {
    res.writeHead(200, { 'content-type': 'text/html; charset=utf-8' });
    res.end('<!doctype html><title>a page on another site</title><body></body>');
  });
  await new Promise((res) => server.listen(0, '127.0.0.1', res));
  t.after(() => new Promise((res) => server.close(res)));
  return server.address().port;
}

/** What the daemon recorded, asked by this test (not by a browser). */
async function experiments(d) {
  const r = await fetch(`${d.base}/api/experiments`);
  assert.equal(r.status, 200);
  return (await r.json()).total;
}

/**
 * From a page of `origin`: every request a page can send to the daemon without a
 * CORS preflight (no-cors fetch with text/plain, form and multipart bodies, a
 * bodiless stop, a calibration, and a form submitted into a frame, the classic
 * text/plain JSON forgery), then a CORS fetch with JSON (which needs a preflight,
 * which closed CORS refuses). Each no-cors fetch resolves only once the daemon
 * answered (an opaque answer): the requests did arrive.
 */
async function forge(page, target) {
  return page.evaluate(async (target) => {
    const body = JSON.stringify({ duration_s: 1 });
    const sent = [];
    const noCors = async (path, init) => {
      await fetch(target + path, { method: 'POST', mode: 'no-cors', credentials: 'include', ...init });
      sent.push(path);
    };
    await noCors('/api/experiments', { headers: { 'Content-Type': 'text/plain' }, body });
    await noCors('/api/experiments', { body: new URLSearchParams({ duration_s: '1' }) });
    const multipart = new FormData();
    multipart.append('duration_s', '1');
    await noCors('/api/experiments', { body: multipart });
    await noCors('/api/experiments', { body });
    await noCors('/api/experiments/1/stop', {});
    await noCors('/api/calibrations', { headers: { 'Content-Type': 'text/plain' }, body: JSON.stringify({ runs: 1 }) });
    // <form enctype="text/plain"> posts `name=value`: here `{"duration_s":1,"x":"=""}`.
    const frame = document.createElement('iframe');
    frame.name = `sink-${sent.length}-${Math.random()}`;
    document.body.append(frame);
    const form = document.createElement('form');
    form.method = 'POST';
    form.action = target + '/api/experiments';
    form.enctype = 'text/plain';
    form.target = frame.name;
    const input = document.createElement('input');
    input.name = '{"duration_s":1,"x":"';
    input.value = '"}';
    form.append(input);
    document.body.append(form);
    const loaded = new Promise((res) => frame.addEventListener('load', res, { once: true }));
    form.submit();
    await Promise.race([loaded, new Promise((_, rej) => setTimeout(() => rej(new Error('the form got no answer in 20 s')), 20_000))]);
    sent.push('form');
    let cors;
    try {
      const r = await fetch(target + '/api/experiments', {
        method: 'POST',
        headers: { 'Content-Type': 'application/json' },
        body,
      });
      cors = `answered ${r.status}`;
    } catch (e) {
      cors = 'blocked';
    }
    return { sent, cors };
  }, target);
}

test('a page of another origin cannot start, stop or calibrate anything', async (t) => {
  const d = await daemon(t);
  const port = await attackerSite(t);
  // Another site, and the same machine on another port (same-site, other origin).
  for (const origin of [`http://evil.example:${port}`, `http://127.0.0.1:${port}`, `http://localhost:${port}`]) {
    const page = await browser.context.newPage();
    t.after(() => page.close().catch(() => {}));
    await page.goto(`${origin}/`);
    for (const target of [d.base, `http://localhost:${d.port}`]) {
      const { sent, cors } = await forge(page, target);
      assert.equal(sent.length, 7, `${origin} → ${target}: every forged request was answered`);
      assert.equal(cors, 'blocked', `${origin} → ${target}: the CORS fetch was let through`);
    }
  }
  assert.equal(await experiments(d), 0, 'a page of another origin queued an experiment');
});

test('DNS rebinding: a foreign name for 127.0.0.1 reaches neither the API nor the stream', async (t) => {
  const d = await daemon(t);
  const rebound = `http://evil.example:${d.port}`;
  const page = await browser.context.newPage();
  t.after(() => page.close().catch(() => {}));
  // After the rebinding, the attacker's page *is* on the daemon's address and port:
  // same origin as everything it asks for.
  const answer = await page.goto(`${rebound}/`);
  assert.equal(answer.status(), 421, 'the dashboard is served to a foreign Host');
  const seen = await page.evaluate(async () => {
    const status = (await fetch('/api/status')).status;
    const post = (
      await fetch('/api/experiments', {
        method: 'POST',
        headers: { 'Content-Type': 'application/json' },
        body: JSON.stringify({ duration_s: 1 }),
      })
    ).status;
    const ws = await new Promise((res) => {
      const s = new WebSocket(`ws://${location.host}/ws`);
      s.onopen = () => {
        s.close();
        res('open');
      };
      s.onerror = () => res('refused');
      setTimeout(() => res('no answer'), 10_000);
    });
    return { status, post, ws };
  });
  assert.deepEqual(seen, { status: 421, post: 421, ws: 'refused' });
  assert.equal(await experiments(d), 0, 'the rebinding page queued an experiment');
});

test('the dashboard, opened normally, still starts an experiment and streams', async (t) => {
  const d = await daemon(t);
  const page = await browser.context.newPage();
  t.after(() => page.close().catch(() => {}));
  await page.goto(`${d.base}/`);
  await page.waitForSelector('[data-testid=ws-state][data-state=connected]', { timeout: 60_000 });
  await page.click('[data-testid=scenario-abrupt]');
  const deadline = Date.now() + 30_000;
  while ((await experiments(d)) < 1) {
    assert.ok(Date.now() < deadline, 'the page did not start the experiment');
    await new Promise((res) => setTimeout(res, 50));
  }
});
