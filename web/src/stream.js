// The live stream: the /ws WebSocket, a bounded ring buffer of samples, and the
// reconnection that resumes with since_tick after the daemon restarts or the network
// drops. Frames are parsed defensively: a malformed one is counted, never thrown.

/** 10 min at 200 Hz: the longest window the charts offer. */
export const RING_CAPACITY = 120_000;

const BACKOFF_MIN_MS = 500;
const BACKOFF_MAX_MS = 5000;
/** Ticks going back by more than this mean another daemon (its loop restarted at 0). */
const RESTART_SLACK_TICKS = 400;

const num = (v) => (typeof v === 'number' ? v : NaN); // null (NaN on the wire) → NaN

/**
 * Column storage in typed arrays, oldest overwritten first: a fixed memory bound and
 * no per-sample objects for the garbage collector. `tick` is the loop tick (or, for a
 * replay, the experiment tick); ticks only increase within one ring.
 */
export class Ring {
  constructor(capacity) {
    this.cap = capacity;
    this.tick = new Float64Array(capacity);
    this.t = new Float64Array(capacity);
    this.u = new Float64Array(capacity);
    this.y = new Float64Array(capacity);
    this.yh = new Float64Array(capacity);
    this.r = new Float64Array(capacity);
    this.alarm = new Uint8Array(capacity);
    this.exp = new Int32Array(capacity); // experiment id, -1 outside experiments
    this.head = 0; // physical index of the oldest sample
    this.len = 0;
    this.version = 0; // bumped on every change: the renderer redraws only then
  }

  clear() {
    this.head = 0;
    this.len = 0;
    this.version++;
  }

  /** Physical index of the i-th oldest sample. */
  idx(i) {
    const j = this.head + i;
    return j >= this.cap ? j - this.cap : j;
  }

  push(tick, t, u, y, yh, r, alarm, exp) {
    let j;
    if (this.len < this.cap) {
      j = this.idx(this.len);
      this.len++;
    } else {
      j = this.head;
      this.head = j + 1 === this.cap ? 0 : j + 1;
    }
    this.tick[j] = tick;
    this.t[j] = t;
    this.u[j] = u;
    this.y[j] = y;
    this.yh[j] = yh;
    this.r[j] = r;
    this.alarm[j] = alarm ? 1 : 0;
    this.exp[j] = exp;
  }

  firstTick() {
    return this.len ? this.tick[this.head] : null;
  }

  lastTick() {
    return this.len ? this.tick[this.idx(this.len - 1)] : null;
  }

  /** Logical index of the first sample with tick >= `tick` (binary search). */
  lowerBound(tick) {
    let lo = 0;
    let hi = this.len;
    while (lo < hi) {
      const mid = (lo + hi) >>> 1;
      if (this.tick[this.idx(mid)] < tick) lo = mid + 1;
      else hi = mid;
    }
    return lo;
  }
}

/**
 * The connection. `handlers` (all optional): onState(state), onHello(frame),
 * onData() (new samples in the ring), onAlarm(frame), onAlarmAcknowledged(frame),
 * onShelving(frame), onExperiment(frame), onGap(frame), onStopped(frame), onReset(),
 * onNewExperiment(id).
 */
export class Stream {
  constructor(handlers = {}, capacity = RING_CAPACITY) {
    this.h = handlers;
    this.ring = new Ring(capacity);
    this.periodS = 0.005;
    this.band = null;
    this.mode = null;
    this.state = 'disconnected';
    this.lastTick = null; // last loop tick received: the resume point
    this.last = null; // {tick, t_s, experiment_id, alarm} of the newest sample
    this.experiments = new Map(); // id → {id, origin (tick at t_s = 0), first, last}
    this.missed = 0; // ticks reported missing by gap frames
    this.malformed = 0;
    this.reconnects = 0;
    this.ws = null;
    this.timer = null;
    this.backoff = BACKOFF_MIN_MS;
    this.lastFrameAt = 0; // performance.now() of the last frame (or of the connect)
  }

  start() {
    this.connect();
  }

  setState(s) {
    if (s === this.state) return;
    this.state = s;
    this.h.onState?.(s);
  }

  url() {
    const proto = location.protocol === 'https:' ? 'wss:' : 'ws:';
    const since = this.lastTick === null ? '' : `?since_tick=${this.lastTick + 1}`;
    return `${proto}//${location.host}/ws${since}`;
  }

  connect() {
    clearTimeout(this.timer);
    this.timer = null;
    // After a lost connection the page keeps saying "disconnected" while it retries:
    // flipping to "connecting" every few seconds would read as if the daemon were
    // half there.
    if (this.state !== 'disconnected') this.setState('connecting');
    let ws;
    try {
      ws = new WebSocket(this.url());
    } catch {
      this.retry();
      return;
    }
    this.ws = ws;
    this.lastFrameAt = performance.now();
    ws.onmessage = (ev) => {
      this.lastFrameAt = performance.now();
      this.onMessage(ev.data);
    };
    // An error is always followed by close; reconnecting happens there only.
    ws.onerror = () => {};
    ws.onclose = () => {
      if (this.ws !== ws) return;
      this.ws = null;
      this.setState('disconnected');
      this.retry();
    };
  }

  /** Milliseconds since the last frame arrived. */
  silentMs() {
    return performance.now() - this.lastFrameAt;
  }

  /**
   * Gives up on the current connection and reconnects. For a connection that died
   * without closing (a pulled network cable): the browser would wait for its close
   * for minutes, so the page does not.
   */
  drop() {
    const ws = this.ws;
    if (!ws) return;
    this.ws = null; // its close event, whenever it comes, is ignored
    try {
      ws.close();
    } catch {
      // already closing
    }
    this.setState('disconnected');
    this.retry();
  }

  /** Exponential backoff, 0.5 s doubling to 5 s; reset by a hello. */
  retry() {
    const delay = this.backoff;
    this.backoff = Math.min(this.backoff * 2, BACKOFF_MAX_MS);
    this.reconnects++;
    this.timer = setTimeout(() => this.connect(), delay);
  }

  onMessage(data) {
    if (typeof data !== 'string') {
      this.malformed++;
      return;
    }
    let f;
    try {
      f = JSON.parse(data);
    } catch {
      this.malformed++;
      return;
    }
    if (!f || typeof f !== 'object' || typeof f.type !== 'string') {
      this.malformed++;
      return;
    }
    try {
      switch (f.type) {
        case 'hello':
          this.onHello(f);
          break;
        case 'samples':
          this.ingest(f);
          break;
        case 'alarm':
          this.h.onAlarm?.(f);
          break;
        // The alarm log changed (an acknowledgement; shelving started, ended or
        // expired): the page asks the daemon again, nothing is read here.
        case 'alarm_acknowledged':
          this.h.onAlarmAcknowledged?.(f);
          break;
        // An episode's diagnosis was made (1.5 s after its raise): the frame holds
        // its record.
        case 'alarm_diagnosed':
          this.h.onAlarmDiagnosed?.(f);
          break;
        case 'shelving':
          this.h.onShelving?.(f);
          break;
        case 'experiment':
          this.h.onExperiment?.(f);
          break;
        case 'gap':
          if (Number.isFinite(f.missed)) this.missed += f.missed;
          this.h.onGap?.(f);
          break;
        case 'stopped':
          this.h.onStopped?.(f);
          break;
        default:
          break; // a newer daemon's frame: ignored
      }
    } catch {
      // A frame with the right type but the wrong shape must not stop the stream.
      this.malformed++;
    }
  }

  onHello(f) {
    if (Number.isFinite(f.period_s) && f.period_s > 0) this.periodS = f.period_s;
    if (f.band && Number.isFinite(f.band.lower) && Number.isFinite(f.band.upper)) {
      this.band = { lower: f.band.lower, upper: f.band.upper };
    }
    if (typeof f.mode === 'string') this.mode = f.mode;
    this.backoff = BACKOFF_MIN_MS;
    this.setState('connected');
    this.h.onHello?.(f);
  }

  /** Forgets everything: a new daemon counts its ticks from 0 again. */
  reset() {
    this.ring.clear();
    this.experiments.clear();
    this.lastTick = null;
    this.last = null;
    this.h.onReset?.();
  }

  ingest(f) {
    const first = f.first_tick;
    const t = f.t_s;
    if (!Number.isSafeInteger(first) || first < 0 || !Array.isArray(t)) {
      this.malformed++;
      return;
    }
    const n = t.length;
    const cols = [f.u_v, f.y, f.y_hat, f.r, f.alarm];
    if (n === 0 || cols.some((c) => !Array.isArray(c) || c.length !== n)) {
      this.malformed++;
      return;
    }
    const [u, y, yh, r, alarm] = cols;
    if (this.lastTick !== null && first + RESTART_SLACK_TICKS < this.lastTick) this.reset();
    const exp = Number.isSafeInteger(f.experiment_id) ? f.experiment_id : -1;
    const ring = this.ring;
    let added = false;
    for (let i = 0; i < n; i++) {
      const tick = first + i;
      if (this.lastTick !== null && tick <= this.lastTick) continue; // already have it
      const ts = num(t[i]);
      ring.push(tick, ts, num(u[i]), num(y[i]), num(yh[i]), num(r[i]), alarm[i] === 1 || alarm[i] === true, exp);
      this.lastTick = tick;
      added = true;
      if (exp >= 0) this.noteExperiment(exp, tick, ts);
    }
    if (!added) return;
    ring.version++;
    const last = n - 1;
    this.last = { tick: this.lastTick, t_s: num(t[last]), experiment_id: exp >= 0 ? exp : null, alarm: alarm[last] === 1 };
    this.prune();
    this.h.onData?.();
  }

  /** Where each experiment's t_s = 0 falls in loop ticks, to place its fault windows. */
  noteExperiment(id, tick, ts) {
    const e = this.experiments.get(id);
    if (e) {
      e.last = tick;
      return;
    }
    const origin = Number.isFinite(ts) ? tick - Math.round(ts / this.periodS) : tick;
    this.experiments.set(id, { id, origin, first: tick, last: tick });
    this.h.onNewExperiment?.(id);
  }

  /** Drops experiments that left the ring, so the map stays as bounded as the ring. */
  prune() {
    if (this.experiments.size < 2) return;
    const oldest = this.ring.firstTick();
    for (const [id, e] of this.experiments) if (e.last < oldest) this.experiments.delete(id);
  }
}

/** A ring holding one recorded experiment (from /samples?format=json), for replays. */
export function ringFromRecording(samples, experimentId) {
  const ring = new Ring(Math.max(1, samples.length));
  let prev = -1;
  for (const s of samples) {
    if (!s || !Number.isFinite(s.tick) || s.tick <= prev) continue;
    prev = s.tick;
    ring.push(s.tick, num(s.t_s), num(s.u_v), num(s.y), num(s.y_hat), num(s.r), s.alarm === true || s.alarm === 1, experimentId);
  }
  ring.version++;
  return ring;
}
