// What the browser tests and the dashboard benchmark share: a motorlab daemon as a
// child process on a loopback port, and Debian's Chromium driven by playwright-core.
import { spawn } from 'node:child_process';
import { copyFileSync, existsSync, mkdirSync, mkdtempSync, rmSync, writeFileSync } from 'node:fs';
import { createServer } from 'node:net';
import { tmpdir } from 'node:os';
import { dirname, isAbsolute, join, resolve } from 'node:path';
import { createInterface } from 'node:readline';
import { fileURLToPath } from 'node:url';
import { chromium } from 'playwright-core';

/** The repository root (web/e2e/../..). */
export const REPO = resolve(dirname(fileURLToPath(import.meta.url)), '..', '..');

/** The daemon binary: $MOTORLAB_BIN (the Rust test passes its own), else a release build. */
export function daemonBinary() {
  const bin = process.env.MOTORLAB_BIN || join(REPO, 'target', 'release', 'motorlab');
  if (!existsSync(bin)) {
    throw new Error(`no motorlab binary at ${bin}: run \`cargo build --release -p motorlab\` or set MOTORLAB_BIN`);
  }
  return bin;
}

/** Chromium: $CHROMIUM, else the Debian package's /usr/bin/chromium. */
export function chromiumPath() {
  const candidates = [process.env.CHROMIUM, '/usr/bin/chromium', '/usr/bin/chromium-browser'].filter(Boolean);
  const found = candidates.find((p) => existsSync(p));
  if (!found) throw new Error(`no Chromium at ${candidates.join(' or ')}: install it (\`apt-get install chromium\`) or set CHROMIUM`);
  return found;
}

/**
 * A headless Chromium with a fresh profile of its own. The flags keep it off the
 * network (no component updates, no sync, no field trials): only loopback is used.
 * `args` adds flags (the security tests map a foreign name to 127.0.0.1).
 */
export async function launchBrowser({ args = [] } = {}) {
  const profile = mkdtempSync(join(tmpdir(), 'motorlab-chromium-'));
  const context = await chromium.launchPersistentContext(profile, {
    executablePath: chromiumPath(),
    headless: true,
    args: [
      '--headless',
      '--no-sandbox',
      '--disable-gpu',
      '--disable-quic',
      // Containers often give /dev/shm 64 MB, too little for the renderer: use /tmp.
      '--disable-dev-shm-usage',
      '--no-first-run',
      '--no-default-browser-check',
      '--disable-background-networking',
      '--disable-component-update',
      '--disable-sync',
      '--disable-features=Translate,MediaRouter,OptimizationHints',
      ...args,
    ],
    viewport: { width: 1400, height: 1000 },
    acceptDownloads: true,
  });
  return {
    context,
    async close() {
      await context.close().catch(() => {});
      rmSync(profile, { recursive: true, force: true });
    },
  };
}

/**
 * `motorlab run` on the simulated card. `listen` defaults to any loopback port; the
 * address comes from the daemon's first stdout line. stderr is kept for the failure
 * message.
 */
export async function startDaemon({ config = 'config/default.toml', listen = '127.0.0.1:0', storage, extra = [] } = {}) {
  const args = ['run', '--config', isAbsolute(config) ? config : join(REPO, config), '--listen', listen, '--storage', storage, ...extra];
  // While working on web/: serve a fresh `npm run build` without rebuilding the daemon.
  if (process.env.MOTORLAB_E2E_WEB_DIR) args.push('--web-dir', process.env.MOTORLAB_E2E_WEB_DIR);
  const p = await spawnListening('the daemon', args, /^motorlab: listening on (http:\/\/(127\.0\.0\.1:(\d+)))$/, 30_000);
  return {
    base: p.match[1],
    addr: p.match[2],
    port: Number(p.match[3]),
    pid: p.pid,
    stderr: p.stderr,
    /** SIGTERM and wait for the exit (the daemon's clean stop, 0 V on the card). */
    stop: () => p.stop(15_000),
  };
}

/**
 * `motorlab ARGS`, up once its first stdout line matches `pattern` (the address
 * it listens on). stderr is kept for the failure message; stdout is drained.
 * `stop(ms)` sends SIGTERM and waits for the exit (SIGKILL and an error after ms).
 */
async function spawnListening(name, args, pattern, within_ms, env = {}) {
  const child = spawn(daemonBinary(), args, { stdio: ['ignore', 'pipe', 'pipe'], env: { ...process.env, ...env } });
  let stderr = '';
  child.stderr.on('data', (d) => {
    stderr = (stderr + d).slice(-8000);
  });
  const exited = new Promise((res) => child.once('exit', (code, signal) => res({ code, signal })));
  const lines = createInterface({ input: child.stdout });
  const first = await Promise.race([
    new Promise((res) => lines.once('line', res)),
    exited.then(({ code, signal }) => {
      throw new Error(`${name} exited (${code ?? signal}) before listening: ${stderr.trim()}`);
    }),
    new Promise((_, rej) => setTimeout(() => rej(new Error(`${name} did not listen within ${within_ms / 1000} s: ${stderr.trim()}`)), within_ms)),
  ]);
  const match = pattern.exec(first.trim());
  if (!match) throw new Error(`unexpected first line from ${name}: ${first}`);
  lines.on('line', () => {}); // keep draining stdout
  return {
    match,
    pid: child.pid,
    stderr: () => stderr,
    async stop(ms) {
      if (child.exitCode === null && child.signalCode === null) child.kill('SIGTERM');
      const r = await Promise.race([exited, new Promise((res) => setTimeout(() => res(null), ms))]);
      if (r === null) {
        child.kill('SIGKILL');
        throw new Error(`${name} did not stop within ${ms / 1000} s of SIGTERM`);
      }
      return r;
    },
  };
}

/** A fresh temporary directory (the daemon's storage). */
export function tempDir(prefix = 'motorlab-e2e-') {
  return mkdtempSync(join(tmpdir(), prefix));
}

/** Where screenshots go: $MOTORLAB_SCREENSHOTS, else target/dashboard-screenshots. */
export function screenshotDir() {
  const dir = process.env.MOTORLAB_SCREENSHOTS || join(REPO, 'target', 'dashboard-screenshots');
  mkdirSync(dir, { recursive: true });
  return dir;
}

/** `n` distinct free loopback ports: all held open at once, then released (one
 * after the other could be handed the same port twice). */
export async function freePorts(n) {
  const servers = await Promise.all(
    Array.from({ length: n }, () => new Promise((res, rej) => {
      const s = createServer();
      s.once('error', rej);
      s.listen(0, '127.0.0.1', () => res(s));
    })),
  );
  const ports = servers.map((s) => s.address().port);
  await Promise.all(servers.map((s) => new Promise((res) => s.close(res))));
  return ports;
}

/** nats-server as the Rust tests find it (testkit's server_program): $NATS_SERVER,
 * else on PATH, else Debian's /usr/sbin. */
export function natsServerPath() {
  const onPath = (process.env.PATH || '').split(':').filter(Boolean).map((d) => join(d, 'nats-server'));
  const candidates = [process.env.NATS_SERVER, ...onPath, '/usr/sbin/nats-server', '/sbin/nats-server'].filter(Boolean);
  const found = candidates.find((p) => existsSync(p));
  if (!found) throw new Error(`no nats-server at ${candidates.join(' or ')}: run \`cargo xtask setup\` (it installs Debian's nats-server)`);
  return found;
}

/**
 * A real nats-server with JetStream (store in its own temporary directory) and a
 * WebSocket listener, on loopback ports. Ready when its monitoring port says so
 * (a condition, not a sleep). `stop()` ends it; the directory goes with `remove()`.
 * `include`: a config file to include (copied beside the generated one: the
 * server reads includes relative to the including file); `env`: the server's
 * environment beside ours (the passwords an included file reads).
 */
export async function startNats({ include, env = {} } = {}) {
  const dir = tempDir('motorlab-nats-');
  const [client, ws, http] = await freePorts(3);
  const conf = join(dir, 'nats.conf');
  writeFileSync(
    conf,
    `host: 127.0.0.1\nport: ${client}\nhttp: 127.0.0.1:${http}\n` +
      `jetstream { store_dir: "${join(dir, 'js')}" }\n` +
      `websocket { host: 127.0.0.1, port: ${ws}, no_tls: true }\n` +
      (include ? 'include "included.conf"\n' : ''),
  );
  if (include) copyFileSync(include, join(dir, 'included.conf'));
  let log = '';
  const child = spawn(natsServerPath(), ['-c', conf], {
    stdio: ['ignore', 'pipe', 'pipe'],
    env: { ...process.env, ...env },
  });
  child.stdout.on('data', (d) => (log = (log + d).slice(-8000)));
  child.stderr.on('data', (d) => (log = (log + d).slice(-8000)));
  const exited = new Promise((res) => child.once('exit', res));
  const since = Date.now();
  for (;;) {
    const ok = await fetch(`http://127.0.0.1:${http}/healthz`).then((r) => r.ok, () => false);
    if (ok) break;
    if (child.exitCode !== null) throw new Error(`nats-server exited: ${log}`);
    if (Date.now() - since > 20_000) throw new Error(`nats-server not ready within 20 s: ${log}`);
    await new Promise((r) => setTimeout(r, 50));
  }
  return {
    url: `nats://127.0.0.1:${client}`,
    ws: `ws://127.0.0.1:${ws}`,
    monitor: `http://127.0.0.1:${http}`,
    log: () => log,
    async stop() {
      if (child.exitCode === null) child.kill('SIGTERM');
      await exited;
    },
    remove() {
      rmSync(dir, { recursive: true, force: true });
    },
  };
}

/** `motorlab lab --nats WS` on a loopback port (`env` added to its environment);
 * the address from its first line. */
export async function startLab({ nats, extra = [], env = {} }) {
  const args = ['lab', '--nats', nats, '--listen', '127.0.0.1:0', ...extra];
  const p = await spawnListening('motorlab lab', args, /^motorlab lab: listening on (http:\/\/127\.0\.0\.1:\d+)$/, 30_000, env);
  return { base: p.match[1], pid: p.pid, stderr: p.stderr, stop: () => p.stop(15_000) };
}
