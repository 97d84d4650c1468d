// The look-back: the charts scrolled or zoomed away from the live window, over all
// that the daemon recorded. The live view (main.js: the ring, its window, its redraw
// pacing) does not go through this module; this one owns a window in wall-clock time
// and its data, from the moment the charts are dragged, zoomed, or set to 1 h / 24 h,
// until "Live" or a live window button is pressed.
//
// Where the data come from: the ring, when the window lies inside what it holds
// (full resolution and no request: a short drag back from live); otherwise
// GET /api/samples with max_points ≈ one bucket per pixel column, which the daemon
// decimates into first/min/max/last per bucket (drawn by charts.js fromBuckets;
// zoomed in far enough, a bucket is one period: full resolution). A request reaches
// half a window beyond each side, so a drag shows data at once; a new one is sent
// only when the window leaves what was fetched or the zoom changes the bucket width
// by more than 3×, DEBOUNCE_MS after the last move, and it aborts the one in flight
// (and an answer that is not the latest request's is dropped).
//
// The x axis is wall-clock time here (the rows' unix_ms, as seconds), where the live
// view plots loop tick × Ts: the recording spans daemon restarts and re-arms, each
// counting loop ticks from 0 again, so only unix_ms orders the whole of it. The live
// view keeps loop seconds, which its status line, fault windows and replays read
// against. The labels tell the two apart (14:05:30 against 1:05). A loop's ticks are
// recorded at unix_ms = its start + loop_tick × Ts, so one recorded row of the ring's
// loop (the anchor) turns the ring's ticks into wall-clock time; with `pace = "free"`
// that time is simulated and runs ahead of the PC's clock, which is why the newest
// instant is the ring's, not Date.now().
import { api } from './api.js';
import { fromBuckets, isBuckets } from './charts.js';

/** Windows that look back (seconds): the 1 h and 24 h buttons. */
export const LOOKBACK_WINDOWS = [3600, 86400];
const DEBOUNCE_MS = 150;
/** Fetched beyond each side of the window, as a fraction of it. */
const MARGIN = 0.5;
/** A 1 h / 24 h window follows the newest sample, fetched again this often. */
const FOLLOW_MS = { 3600: 10_000, 86400: 60_000 };
/** Zoom limits: a few dozen periods, and the monitoring's retention (a week). */
const MIN_PERIODS = 40;
const MAX_SPAN_S = 7 * 86400;
/** A press that moves less than this is a click (the crosshair), not a drag. */
const DRAG_PX = 3;

export class LookBack {
  /** stream: the live Stream; onChange(): something to draw or show changed. */
  constructor({ stream, onChange, plotWidth }) {
    this.stream = stream;
    this.onChange = onChange;
    this.plotWidth = plotWidth;
    this.active = false;
    this.xmin = 0; // unix s
    this.xmax = 0;
    this.follow = null; // 3600 | 86400 while a window button follows the newest sample
    // An alarm's context on screen: {id, band}. Its band (the one in force at the
    // raise) is drawn instead of the current one while the look-back stays on it
    // (panning and zooming around the episode included).
    this.context = null;
    this.anchor = null; // {offsetMs: unix_ms of the ring's loop tick 0, approx}
    this.anchorBusy = false;
    this.status = null; // the daemon's last /api/status
    this.loaded = null; // {fromMs, toMs, bucketMs, periodS, px, points, url, data, columns, band}
    this.state = 'idle'; // idle | loading | ready | empty | error
    this.message = '';
    this.version = 0; // bumped on every change: the page redraws only then
    this.requests = 0; // to /api/samples, sent
    this.aborted = 0; // of them, superseded before their answer
    this.lastUrl = null;
    this.ctrl = null;
    this.seq = 0;
    this.debounce = null;
    this.followTimer = null;
  }

  // --- the ring's loop in wall-clock time ------------------------------------------

  /** The daemon's status, polled by the page: the recording's extent, and the anchor. */
  noteStatus(status) {
    this.status = status;
    if (!this.anchor || this.anchor.approx) this.refreshAnchor();
  }

  /** Another daemon (the ring was reset): its loop has another start. */
  reset() {
    this.anchor = null;
    if (this.active) this.setRange(this.xmin, this.xmax); // the ring no longer serves it
  }

  /**
   * The anchor from the newest recorded row: unix_ms − loop_tick × Ts. Only a row of
   * the ring's loop will do (its tick near the ring's); else it is asked again with
   * the next status (the recorder may be behind just after a start).
   */
  async refreshAnchor() {
    const newest = this.status && this.status.storage && this.status.storage.newest_unix_ms;
    const ring = this.stream.ring;
    if (this.anchorBusy || !Number.isFinite(newest) || ring.len === 0) return;
    this.anchorBusy = true;
    try {
      const d = await api('GET', `/api/samples?from_unix_ms=${newest - 1000}&to_unix_ms=${newest + 1}&format=json`);
      const rows = d && Array.isArray(d.samples) ? d.samples : [];
      const row = rows[rows.length - 1];
      const first = ring.firstTick();
      const last = ring.lastTick();
      if (!row || !Number.isSafeInteger(row.loop_tick) || !Number.isFinite(row.unix_ms) || first === null) return;
      if (row.loop_tick < first - 400 || row.loop_tick > last + 60_000) return; // another loop's row
      const periodMs = (Number.isFinite(d.period_s) ? d.period_s : this.stream.periodS) * 1000;
      this.anchor = { offsetMs: row.unix_ms - row.loop_tick * periodMs, approx: false };
      if (this.follow) this.followNewest();
    } catch {
      // a daemon without the endpoint, or down: no anchor yet, the PC's clock stands in
    } finally {
      this.anchorBusy = false;
    }
  }

  /** Unix ms of loop tick 0; without an anchor, the PC's clock at the newest sample. */
  offsetMs() {
    if (this.anchor) return this.anchor.offsetMs;
    const last = this.stream.ring.lastTick();
    return Date.now() - (last === null ? 0 : (last + 1) * this.stream.periodS * 1000);
  }

  /** A live x (loop seconds) in unix seconds. */
  toUnixS(loopS) {
    return loopS + this.offsetMs() / 1000;
  }

  /** The newest instant recorded or streamed (unix s). */
  newestS() {
    const last = this.stream.ring.lastTick();
    if (last !== null) return this.toUnixS((last + 1) * this.stream.periodS);
    const n = this.status && this.status.storage && this.status.storage.newest_unix_ms;
    return Number.isFinite(n) ? n / 1000 : Date.now() / 1000;
  }

  /** What the ring holds, in unix seconds, when its ticks map exactly; else null. */
  ringRange() {
    const ring = this.stream.ring;
    if (!this.anchor || this.anchor.approx || ring.len === 0) return null;
    const p = this.stream.periodS;
    return [this.toUnixS(ring.firstTick() * p), this.toUnixS((ring.lastTick() + 1) * p)];
  }

  // --- the window ----------------------------------------------------------------

  /** Leaves the live view for the window [xmin, xmax] (unix s). */
  enter(xmin, xmax) {
    if (!this.anchor) this.anchor = { offsetMs: this.offsetMs(), approx: true };
    this.active = true;
    this.follow = null;
    this.context = null;
    this.setRange(xmin, xmax);
  }

  /**
   * An alarm episode's context: [fromMs, toMs] (its record's `context`), drawn
   * with `band`, the band in force at its raise. A range shorter than the zoom's
   * limit is widened around its middle.
   */
  showContext(fromMs, toMs, { id, band }) {
    let xmin = fromMs / 1000;
    let xmax = toMs / 1000;
    const minSpan = MIN_PERIODS * this.stream.periodS;
    if (xmax - xmin < minSpan) {
      const c = (xmin + xmax) / 2;
      xmin = c - minSpan / 2;
      xmax = c + minSpan / 2;
    }
    this.enter(xmin, xmax);
    // After enter(): the band must be in place before the view is asked for.
    this.context = { id, band: band && Number.isFinite(band.lower) && Number.isFinite(band.upper) ? { lower: band.lower, upper: band.upper } : null };
    this.version++;
    this.onChange();
  }

  /** Back to live: nothing of the look-back is drawn or fetched any more. */
  exit() {
    if (!this.active) return;
    this.active = false;
    this.follow = null;
    this.context = null;
    this.cancel();
    clearInterval(this.followTimer);
    this.followTimer = null;
    this.state = 'idle';
    this.message = '';
    this.version++;
    this.onChange();
  }

  /** A 1 h or 24 h window ending at the newest sample, fetched again as it moves on. */
  followWindow(w) {
    if (!this.anchor) this.anchor = { offsetMs: this.offsetMs(), approx: true };
    this.active = true;
    this.follow = w;
    this.context = null; // the newest hour or day: today's band
    clearInterval(this.followTimer);
    this.followTimer = setInterval(() => this.followNewest(true), FOLLOW_MS[w] ?? 10_000);
    this.followNewest();
  }

  /** The following window moved on; `quiet`: the data on screen stay until the answer (no "loading…" every 10 s). */
  followNewest(quiet = false) {
    if (!this.active || !this.follow) return;
    const end = this.newestS();
    this.setRange(end - this.follow, end, { now: true, quiet: quiet && !!this.loaded });
  }

  /** Drags by `frac` of the plot's width (positive: right, back in time). */
  pan(frac) {
    const span = this.xmax - this.xmin;
    let dt = -frac * span;
    // Not past the newest sample (the future holds nothing); a window that already
    // reaches beyond it (a live window still filling) is not pulled back either.
    const limit = Math.max(this.newestS() + 0.02 * span, this.xmax);
    if (this.xmax + dt > limit) dt = limit - this.xmax;
    this.follow = null;
    this.setRange(this.xmin + dt, this.xmax + dt);
  }

  /** Zooms by `factor` (> 1: out) around `at`, a fraction of the plot from its left. */
  zoom(factor, at) {
    const span = this.xmax - this.xmin;
    const minSpan = MIN_PERIODS * this.stream.periodS;
    const next = Math.min(MAX_SPAN_S, Math.max(minSpan, span * factor));
    const c = this.xmin + at * span;
    this.follow = null;
    this.setRange(c - at * next, c - at * next + next);
  }

  setRange(xmin, xmax, { now = false, quiet = false } = {}) {
    this.xmin = xmin;
    this.xmax = xmax;
    if (!this.follow) {
      clearInterval(this.followTimer);
      this.followTimer = null;
    }
    this.version++;
    if (this.needsLoad()) {
      // Loading from now on, not "no data" over what the last answer did not hold.
      if (!quiet) {
        this.state = 'loading';
        this.message = '';
      }
      clearTimeout(this.debounce);
      if (now) this.load(quiet);
      else this.debounce = setTimeout(() => this.load(), DEBOUNCE_MS);
    }
    this.onChange();
  }

  /** 'ring' when the ring holds the whole window (and no window button follows). */
  source() {
    const rr = this.ringRange();
    return rr && !this.follow && this.xmin >= rr[0] ? 'ring' : 'samples';
  }

  /** The bucket width (ms) that makes one bucket per pixel column of the window. */
  idealBucketMs() {
    return ((this.xmax - this.xmin) * 1000) / this.plotWidth();
  }

  needsLoad() {
    if (this.source() === 'ring') return false;
    const l = this.loaded;
    if (!l) return true;
    if (this.follow) return true; // a following window is always the newest
    if (this.xmin * 1000 < l.fromMs || this.xmax * 1000 > l.toMs) return true;
    // The daemon may round the bucket up (to whole periods, say): 3× of slack. One
    // period is as fine as it gets, however far the zoom goes.
    const ideal = this.idealBucketMs();
    const fullRes = l.bucketMs <= l.periodS * 1000 * 1.001;
    return (l.bucketMs > 3 * ideal && !fullRes) || l.bucketMs < ideal / 3;
  }

  // --- requests --------------------------------------------------------------------

  cancel() {
    clearTimeout(this.debounce);
    this.debounce = null;
    if (this.ctrl) {
      this.ctrl.abort();
      this.aborted++;
      this.ctrl = null;
    }
  }

  /** GET /api/samples for the window and its margins, about a bucket per pixel. */
  async load(quiet = false) {
    this.cancel();
    if (!this.active) return;
    const span = this.xmax - this.xmin;
    const margin = this.follow ? 0 : MARGIN * span;
    const fromMs = Math.floor((this.xmin - margin) * 1000);
    let toMs = Math.ceil((this.xmax + margin) * 1000) + 1;
    const px = this.plotWidth();
    let points = Math.max(1, Math.min(100_000, Math.round((px * (toMs - fromMs)) / (span * 1000))));
    // Zoomed in beyond one period per pixel: buckets of exactly one period (a range
    // of whole periods), each holding one tick, instead of narrower ones, most of
    // them empty, that would read as missing data.
    const periodMs = this.stream.periodS * 1000;
    if ((toMs - fromMs) / points < periodMs) {
      points = Math.min(100_000, Math.ceil((toMs - fromMs) / periodMs));
      toMs = fromMs + points * periodMs;
    }
    const url = `/api/samples?from_unix_ms=${fromMs}&to_unix_ms=${toMs}&max_points=${points}&format=json`;
    const ctrl = new AbortController();
    const seq = ++this.seq;
    this.ctrl = ctrl;
    this.requests++;
    this.lastUrl = url;
    if (!quiet) {
      this.state = 'loading';
      this.message = '';
      this.version++;
      this.onChange();
    }
    try {
      const data = await api('GET', url, undefined, { signal: ctrl.signal });
      if (seq !== this.seq) return;
      if (!isBuckets(data)) throw new Error('the daemon answered /api/samples in a shape this page does not know');
      this.loaded = { fromMs, toMs, bucketMs: data.bucket_ms, periodS: data.period_s, px, points, url, data, columns: null, band: undefined };
      this.state = 'ready';
    } catch (e) {
      if (seq !== this.seq || (e && e.name === 'AbortError')) return;
      this.state = 'error';
      this.message = e instanceof Error ? e.message : String(e);
    } finally {
      if (seq === this.seq) this.ctrl = null;
    }
    this.version++;
    this.onChange();
  }

  // --- what to draw ---------------------------------------------------------------

  /** The band drawn: an alarm context's own, else the current one (`live`). */
  band(live) {
    return this.context && this.context.band ? this.context.band : live;
  }

  /**
   * The charts' view of the window. `live` gives the live view's pieces: band,
   * sideAt and overlays(xmin, xmax) (fault windows and start/end marks, loop s).
   */
  view(live) {
    const band = this.band(live.band);
    const base = { xmin: this.xmin, xmax: this.xmax, band, clock: true, periodS: this.stream.periodS };
    if (this.source() === 'ring') {
      const shiftS = this.offsetMs() / 1000;
      const o = live.overlays(this.xmin - shiftS, this.xmax - shiftS);
      return {
        ...base,
        source: 'ring',
        ring: this.stream.ring,
        shiftS,
        sideAt: live.sideAt,
        faults: o.faults.map((f) => ({ ...f, x0: f.x0 + shiftS, x1: f.x1 + shiftS })),
        marks: o.marks.map((m) => ({ ...m, x: m.x + shiftS })),
      };
    }
    const l = this.loaded;
    const empty = { x: [], y: [], yh: [], r: [], u: [], episodes: [], marks: [] };
    // The buckets' alarm sides are read against the band drawn.
    if (l && (!l.columns || l.band !== band)) {
      l.columns = fromBuckets(l.data, band);
      l.band = band;
    }
    const columns = l ? l.columns : empty;
    const shown = this.visibleBuckets();
    return {
      ...base,
      source: 'samples',
      columns,
      faults: [],
      marks: columns.marks,
      message: this.state === 'error' ? this.message : shown === 0 && this.state === 'ready' ? 'no data recorded here' : '',
    };
  }

  /** How many loaded buckets start inside the window (null: nothing loaded). */
  visibleBuckets() {
    const l = this.loaded;
    if (!l) return null;
    const t = l.data.buckets.unix_ms;
    const a = this.xmin * 1000 - l.bucketMs;
    const b = this.xmax * 1000;
    let n = 0;
    for (const v of t) if (v >= a && v < b) n++;
    return n;
  }

  /** The state for the page: loading, empty (no data here), error, ready; '' when live. */
  shownState() {
    if (!this.active) return 'idle';
    if (this.source() === 'ring') return 'ready';
    if (this.state === 'ready' && this.visibleBuckets() === 0) return 'empty';
    return this.state;
  }
}

/**
 * Drags and Ctrl+wheel (a trackpad's pinch is the same event in Chromium) on the
 * charts, as fractions of the plot's width. A plain wheel scrolls the page, as
 * everywhere else on it: the charts span its width, and zooming whenever the wheel
 * passed over them would trap the page's scrolling. `h`: {canPan() (no replay on
 * screen), pan(frac), zoom(factor, at)}.
 */
export function attachGestures(plots, h) {
  for (const u of plots) {
    const el = u.root.querySelector('.u-wrap');
    let drag = null;
    el.addEventListener('pointerdown', (e) => {
      if (e.button !== 0 || !e.isPrimary) return;
      drag = { id: e.pointerId, x0: e.clientX, last: e.clientX, width: u.over.getBoundingClientRect().width, moved: false };
    });
    el.addEventListener('pointermove', (e) => {
      if (!drag || e.pointerId !== drag.id) return;
      if (!drag.moved) {
        if (Math.abs(e.clientX - drag.x0) < DRAG_PX) return;
        if (!h.canPan()) {
          drag = null;
          return;
        }
        drag.moved = true;
        el.setPointerCapture(e.pointerId);
        el.classList.add('panning');
      }
      const dx = e.clientX - drag.last;
      drag.last = e.clientX;
      if (dx !== 0 && drag.width > 0) h.pan(dx / drag.width);
    });
    const end = (e) => {
      if (!drag || e.pointerId !== drag.id) return;
      el.classList.remove('panning');
      drag = null;
    };
    el.addEventListener('pointerup', end);
    el.addEventListener('pointercancel', end);
    el.addEventListener(
      'wheel',
      (e) => {
        if (!(e.ctrlKey || e.metaKey) || !h.canPan()) return;
        e.preventDefault(); // else the browser zooms the page
        const r = u.over.getBoundingClientRect();
        const at = r.width > 0 ? Math.min(1, Math.max(0, (e.clientX - r.left) / r.width)) : 0.5;
        const dy = e.deltaMode === 1 ? e.deltaY * 16 : e.deltaMode === 2 ? e.deltaY * 400 : e.deltaY;
        h.zoom(Math.exp(Math.max(-2, Math.min(2, dy * 0.002))), at);
      },
      { passive: false },
    );
  }
}
