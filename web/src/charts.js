// The three charts (uPlot): speed and estimate, residual with its band and alarm
// episodes, applied voltage. Data come from a Ring, decimated to at most two points
// (min and max) per pixel column, so a 10 min window at 200 Hz draws ~2 points per
// column instead of 120 000 points. Overlays (fault windows, experiment start/end,
// alarm episodes and their side) are painted in uPlot's draw hooks. A look-back
// view (lookback.js) brings the daemon's decimated buckets instead (fromBuckets),
// on a wall-clock x axis.
import uPlot from 'uplot';
import 'uplot/dist/uPlot.min.css';
import { clock } from './dom.js';

// Okabe–Ito: distinguishable with the common colour-vision deficiencies.
export const COLORS = {
  blue: '#0072B2',
  orange: '#E69F00',
  sky: '#56B4E9',
  green: '#009E73',
  yellow: '#F0E442',
  vermillion: '#D55E00',
  purple: '#CC79A7',
  ink: '#1f2328',
  grid: 'rgba(0,0,0,0.08)',
};
const BAND_FILL = 'rgba(0,158,115,0.10)';
const FAULT_FILL = 'rgba(230,159,0,0.18)';
const ALARM_FILL = 'rgba(213,94,0,0.22)';

/** Seconds for the x axis: "12.5 s" below a minute, then m:ss(.s). */
export function fmtSeconds(v) {
  if (v === null || v === undefined || !Number.isFinite(v)) return '';
  if (Math.abs(v) < 60) return `${+v.toFixed(2)} s`;
  const sign = v < 0 ? '-' : '';
  const a = Math.abs(v);
  const m = Math.floor(a / 60);
  const s = a - m * 60;
  const frac = Math.abs(s - Math.round(s)) > 1e-6;
  return `${sign}${m}:${s.toFixed(frac ? 1 : 0).padStart(frac ? 4 : 2, '0')}`;
}

const nul = (v) => (v === v ? v : null); // NaN → null: uPlot leaves a gap

// --- the wall-clock axis of the look-back ------------------------------------------
// Its x values are unix seconds. uPlot's numeric ticks (steps of 1, 2, 2.5, 5 × 10ⁿ)
// would fall at 12:04:10, 12:08:20: these steps are the clock's, placed on whole
// minutes and hours of local time.
const CLOCK_INCRS = [
  0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5, 10, 15, 30, 60, 120, 300, 600, 900, 1800, 3600, 7200, 10800,
  21600, 43200, 86400,
];
const CLOCK_SPACE_PX = 70; // "14:05:30" is ~50 px wide at 12 px

/** The ticks of a clock axis over [min, max] (unix s): multiples of `incr` in local time. */
export function clockSplits(min, max, incr) {
  const off = -new Date(min * 1000).getTimezoneOffset() * 60;
  const out = [];
  for (let k = Math.ceil((min + off) / incr - 1e-9); out.length < 500; k++) {
    const v = Math.round((k * incr - off) * 1000) / 1000;
    if (v > max) break;
    out.push(v);
  }
  return out;
}

/** A clock tick's label: HH:MM for minute steps (MM-DD at midnight), then :SS, then .s. */
export function fmtClock(v, incr) {
  if (v === null || v === undefined || !Number.isFinite(v)) return '';
  const d = new Date(Math.round(v * 1000));
  const p = (n, w = 2) => String(n).padStart(w, '0');
  const hm = `${p(d.getHours())}:${p(d.getMinutes())}`;
  if (incr >= 60) return hm === '00:00' ? `${p(d.getMonth() + 1)}-${p(d.getDate())}` : hm;
  const hms = `${hm}:${p(d.getSeconds())}`;
  if (incr >= 1) return hms;
  return `${hms}.${p(d.getMilliseconds(), 3).slice(0, incr >= 0.1 ? 1 : incr >= 0.01 ? 2 : 3)}`;
}

/**
 * The x (canvas px) of a label `textWidth` wide that belongs to something starting
 * at `anchor` (a fault window, an alarm episode, a start line): `pad` right of it,
 * but inside the plot [left, right], so the text reads whole also when the thing
 * began before the window (its start is left of the plot) or starts near the right
 * edge. A label wider than the plot starts at its left edge.
 */
function labelX(anchor, textWidth, left, right, pad) {
  return Math.max(left + pad, Math.min(anchor + pad, right - pad - textWidth));
}

/**
 * The window [t0, t1] (ticks) of `ring` as uPlot columns, and the alarm episodes in
 * it. Below two samples per pixel column the samples go through as they are;
 * above, each column keeps the first sample's x with every series' minimum and the
 * last sample's x with every maximum, which draws the same envelope. A jump in
 * ticks (a gap frame, a reconnection) becomes a null row: a break in the lines.
 */
export function decimate(ring, t0, t1, width, periodS) {
  const x = [];
  const y = [];
  const yh = [];
  const r = [];
  const u = [];
  const episodes = [];
  const n = ring.len;
  let i = ring.lowerBound(Math.floor(t0));
  if (i > 0) i--; // one sample left of the window, so lines enter from the edge
  const perCol = Math.max(1, t1 - t0) / Math.max(1, width);
  const raw = n - i <= 2 * width || perCol <= 2;
  const gapTicks = raw ? 1.5 : 2 * perCol;
  const pushNull = (tk) => {
    x.push(tk * periodS);
    y.push(null);
    yh.push(null);
    r.push(null);
    u.push(null);
  };
  let prev = NaN;
  let ep = null;
  // Column accumulators (decimated path).
  let col = -1;
  let xa = 0;
  let xb = 0;
  let yMin, yMax, hMin, hMax, rMin, rMax, uMin, uMax;
  const reset = () => {
    yMin = hMin = rMin = uMin = Infinity;
    yMax = hMax = rMax = uMax = -Infinity;
  };
  const fin = (v) => (v === Infinity || v === -Infinity ? null : v);
  const flush = () => {
    x.push(xa * periodS);
    y.push(fin(yMin));
    yh.push(fin(hMin));
    r.push(fin(rMin));
    u.push(fin(uMin));
    if (xb !== xa) {
      x.push(xb * periodS);
      y.push(fin(yMax));
      yh.push(fin(hMax));
      r.push(fin(rMax));
      u.push(fin(uMax));
    }
  };
  for (; i < n; i++) {
    const j = ring.idx(i);
    const tk = ring.tick[j];
    const broken = tk - prev > gapTicks;
    if (raw) {
      if (broken) pushNull(prev + 1);
      x.push(tk * periodS);
      y.push(nul(ring.y[j]));
      yh.push(nul(ring.yh[j]));
      r.push(nul(ring.r[j]));
      u.push(nul(ring.u[j]));
    } else {
      const c = Math.floor((tk - t0) / perCol);
      if (c !== col) {
        if (col !== -1) flush();
        if (broken) pushNull(prev + 1);
        col = c;
        xa = tk;
        reset();
      }
      xb = tk;
      // NaN compares false: invalid measurements drop out of min and max by themselves.
      const vy = ring.y[j];
      const vh = ring.yh[j];
      const vr = ring.r[j];
      const vu = ring.u[j];
      if (vy < yMin) yMin = vy;
      if (vy > yMax) yMax = vy;
      if (vh < hMin) hMin = vh;
      if (vh > hMax) hMax = vh;
      if (vr < rMin) rMin = vr;
      if (vr > rMax) rMax = vr;
      if (vu < uMin) uMin = vu;
      if (vu > uMax) uMax = vu;
    }
    // Alarm episodes from the per-sample flags: exact even when decimated.
    const a = ring.alarm[j];
    if (a && (!ep || broken)) {
      if (ep) episodes.push({ ...ep, t1: prev });
      ep = { t0: tk, r0: ring.r[j] };
    } else if (!a && ep) {
      episodes.push({ ...ep, t1: prev });
      ep = null;
    }
    prev = tk;
  }
  if (!raw && col !== -1) flush();
  if (ep) episodes.push({ ...ep, t1: prev, open: true });
  return { x, y, yh, r, u, episodes };
}

// The series of a decimated answer of GET /api/samples, and their columns here.
const BUCKET_SERIES = [
  ['y', 'y'],
  ['y_hat', 'yh'],
  ['r', 'r'],
  ['u_v', 'u'],
];

/** Whether `data` is a decimated answer of /api/samples these charts can draw. */
export function isBuckets(data) {
  const b = data && data.buckets;
  if (!b || !Array.isArray(b.unix_ms) || !(data.period_s > 0)) return false;
  const n = b.unix_ms.length;
  if (!(data.bucket_ms > 0) && n > 0) return false; // an empty range has width 0, and no bucket
  const same = (a) => Array.isArray(a) && a.length === n;
  return (
    same(b.ticks) &&
    same(b.alarm) &&
    BUCKET_SERIES.every(([k]) => b[k] && ['first', 'min', 'max', 'last'].every((f) => same(b[k][f])))
  );
}

/**
 * The daemon's buckets (`data`: a decimated answer of /api/samples, `bucket_ms` wide,
 * first/min/max/last of each series) as uPlot columns in unix seconds, with the
 * alarm episodes and the experiments' start and end in them. The convention is
 * decimate's: a bucket is at most about one pixel column, and its points draw its
 * whole envelope; here first at the bucket's start, then the extreme nearer to it,
 * the other, and last at the bucket's last tick. A bucket of one tick (zoomed in to
 * one period per bucket: full resolution) is one point. The daemon omits empty
 * buckets: a step of more than a bucket is missing data, a null row (a break).
 * Buckets have no side: an episode's is read from the residual (inferSide).
 */
export function fromBuckets(data, band) {
  const b = data.buckets;
  const t = b.unix_ms;
  const w = data.bucket_ms / 1000;
  const p = data.period_s;
  const out = { x: [], y: [], yh: [], r: [], u: [] };
  const cols = BUCKET_SERIES.map(([k, o]) => [b[k], out[o]]);
  const episodes = [];
  const marks = [];
  let ep = null;
  let prevExp = null;
  const val = (v) => (typeof v === 'number' ? v : null);
  for (let i = 0; i < t.length; i++) {
    const x0 = t[i] / 1000;
    const gap = i > 0 && t[i] - t[i - 1] > 1.5 * data.bucket_ms;
    if (gap) {
      out.x.push(t[i - 1] / 1000 + w);
      for (const [, o] of cols) o.push(null);
    }
    const span = w - p; // from the first tick's instant to the last's
    if (b.ticks[i] > 1 && span > 0) {
      out.x.push(x0, x0 + span / 3, x0 + (2 * span) / 3, x0 + span);
      for (const [s, o] of cols) {
        const f = val(s.first[i]);
        const lo = val(s.min[i]);
        const hi = val(s.max[i]);
        const lowFirst = f === null || lo === null || hi === null || Math.abs(f - lo) <= Math.abs(f - hi);
        o.push(f, lowFirst ? lo : hi, lowFirst ? hi : lo, val(s.last[i]));
      }
    } else {
      out.x.push(x0);
      for (const [s, o] of cols) o.push(val(s.first[i]));
    }
    // Alarm episodes: runs of buckets with any alarm, broken by missing data.
    const a = b.alarm[i] === 1 || b.alarm[i] === true;
    if (a && (!ep || gap)) {
      if (ep) episodes.push(ep);
      ep = { x0, x1: x0 + w, side: bucketSide(b.r, i, band) };
    } else if (a) {
      ep.x1 = x0 + w;
    } else if (ep) {
      episodes.push(ep);
      ep = null;
    }
    // An experiment's start and end where the bucket's experiment changes.
    const e = Array.isArray(b.experiment_id) && Number.isSafeInteger(b.experiment_id[i]) ? b.experiment_id[i] : null;
    if (i > 0 && e !== prevExp) {
      if (prevExp !== null) marks.push({ x: x0, label: `■ #${prevExp}` });
      if (e !== null) marks.push({ x: x0, label: `▶ #${e}` });
    }
    prevExp = e;
  }
  if (ep) episodes.push(ep);
  return { ...out, episodes, marks };
}

/** The side of an alarm episode starting in bucket `i`, from the residual's extremes there. */
function bucketSide(r, i, band) {
  const lo = r.min[i];
  const hi = r.max[i];
  if (typeof lo !== 'number' && typeof hi !== 'number') return 'invalid';
  if (band && hi > band.upper) return 'upper';
  if (band && lo < band.lower) return 'lower';
  return inferSide(r.first[i] ?? NaN, band);
}

const axisStyle = {
  stroke: COLORS.ink,
  grid: { stroke: COLORS.grid, width: 1 },
  ticks: { stroke: COLORS.grid, width: 1 },
  font: '12px system-ui, sans-serif',
};

const fmtVal = (digits) => (u, v) => (v === null || v === undefined ? '–' : v.toFixed(digits));

export class Charts {
  /** els: {speed, residual, voltage} container elements. */
  constructor(els) {
    this.view = null;
    this.episodes = [];
    this.draws = 0; // renders so far (the benchmark reports redraws per second)
    this.lastX = null;
    const width = Math.max(300, els.speed.clientWidth || 800);
    // The x range is the view's window, not the data's extent: the live window
    // stays 10 s wide while it fills, and slides as samples arrive.
    const xScale = { time: false, range: () => (this.view ? [this.view.xmin, this.view.xmax] : [0, 10]) };
    // A view with `clock` (the look-back) has unix seconds on x: wall-clock labels.
    const clockView = () => !!(this.view && this.view.clock);
    const xValues = (u, splits, axisIdx, space, incr) => (clockView() ? splits.map((v) => fmtClock(v, incr)) : splits.map(fmtSeconds));
    const make = (el, which, height, yLabel, series, extra = {}) => {
      const u = new uPlot(
        {
          width,
          height,
          scales: { x: xScale, y: { auto: true } },
          axes: [
            { ...axisStyle, values: xValues, size: 36 },
            { ...axisStyle, label: yLabel, labelSize: 18, labelFont: '12px system-ui, sans-serif', size: 62 },
          ],
          // Synced crosshair across the three charts; no drag-zoom (the window buttons
          // own the x range).
          // (lookback.js turns drags and Ctrl+wheel into its own pan and zoom).
          cursor: { sync: { key: 'motorlab' }, drag: { x: false, y: false, setScale: false } },
          legend: { live: true },
          series: [{ label: 'time', value: (u, v) => (clockView() ? (v === null ? '' : clock(v * 1000)) : fmtSeconds(v)) }, ...series],
          hooks: {
            drawClear: [(u) => this.drawBack(u, which)],
            draw: [(u) => this.drawFront(u, which)],
          },
          ...extra,
        },
        [[], ...series.map(() => [])],
        el,
      );
      // The clock's tick steps and placement in the look-back; uPlot's own (as
      // resolved by it, kept as they are) for the live view's loop seconds. uPlot
      // calls these from `u.axes` at each redraw.
      const ax = u.axes[0];
      const { incrs, splits, space } = ax;
      ax.incrs = (...a) => (clockView() ? CLOCK_INCRS : incrs(...a));
      ax.space = (...a) => (clockView() ? CLOCK_SPACE_PX : space(...a));
      ax.splits = (self, i, min, max, incr, ...rest) => (clockView() ? clockSplits(min, max, incr) : splits(self, i, min, max, incr, ...rest));
      return u;
    };
    // Lines are 1 CSS px wide on purpose: without a GPU, Chromium rasterizes a
    // thicker antialiased stroke of a few thousand points several times slower than
    // a hairline, and that raster was most of the page's main-thread time at 200 Hz
    // (web/e2e/perf.mjs: 24 % with 1.5 px lines, 9 % with 1 px, 60 s window).
    this.speed = make(els.speed, 'speed', 220, 'speed (rad/s)', [
      { label: 'y measured', stroke: COLORS.blue, width: 1, value: fmtVal(3) },
      { label: 'ŷ estimate', stroke: COLORS.orange, width: 1, dash: [6, 3], value: fmtVal(3) },
    ]);
    this.residual = make(
      els.residual,
      'residual',
      220,
      'residual r (rad/s)',
      [
        { label: 'r', stroke: COLORS.ink, width: 1, value: fmtVal(4) },
        { label: 'upper', stroke: COLORS.green, width: 1, dash: [4, 4], spanGaps: true, value: fmtVal(3) },
        { label: 'lower', stroke: COLORS.green, width: 1, dash: [4, 4], spanGaps: true, value: fmtVal(3) },
      ],
      { bands: [{ series: [2, 3], fill: BAND_FILL }] },
    );
    this.voltage = make(els.voltage, 'voltage', 150, 'voltage u (V)', [
      { label: 'u applied', stroke: COLORS.purple, width: 1, value: fmtVal(2) },
    ]);
    this.all = [this.speed, this.residual, this.voltage];
  }

  resize(width) {
    const w = Math.max(300, Math.floor(width));
    for (const u of this.all) if (u.width !== w) u.setSize({ width: w, height: u.height });
  }

  /** The plot's width in CSS pixels: the pixel columns decimation aims at. */
  plotWidth() {
    return Math.max(100, Math.round(this.residual.bbox.width / (window.devicePixelRatio || 1)));
  }

  /**
   * Draws a view: {ring, periodS, xmin, xmax (s), band {lower, upper} | null,
   * faults [{x0, x1, label}], marks [{x, label}], sideAt(tick) → side | null}.
   * A look-back view (lookback.js) has `clock` (x in unix seconds) and either the
   * ring with `shiftS` (unix seconds of loop tick 0) or `columns` (fromBuckets);
   * `message` is written across the speed chart (no data recorded there).
   */
  render(view) {
    this.view = view;
    this.draws++;
    const px = this.plotWidth();
    const p = view.periodS;
    const band = view.band;
    let d;
    if (view.columns) {
      d = view.columns;
      this.episodes = d.episodes;
    } else {
      const shift = view.shiftS || 0;
      d = decimate(view.ring, (view.xmin - shift) / p, (view.xmax - shift) / p, px, p);
      if (shift) for (let i = 0; i < d.x.length; i++) d.x[i] += shift;
      this.episodes = d.episodes.map((e) => ({
        x0: e.t0 * p + shift,
        x1: (e.t1 + 1) * p + shift,
        open: !!e.open,
        side: view.sideAt?.(e.t0) ?? inferSide(e.r0, band),
      }));
    }
    // The band is two horizontal lines: only their end points are given (spanGaps
    // joins them), so a redraw strokes and dashes 2 points instead of thousands.
    const n = d.x.length;
    const up = new Array(n).fill(null);
    const lo = new Array(n).fill(null);
    if (band && n > 0) {
      // A look-back holds data beyond both edges (what was fetched around the
      // window): the band's end points are the edge points of the window, which
      // uPlot's y range takes in.
      const [i0, i1] = view.clock ? edgeIndices(d.x, view.xmin, view.xmax) : [0, n - 1];
      up[i0] = up[i1] = band.upper;
      lo[i0] = lo[i1] = band.lower;
    }
    this.lastX = d.x.length ? d.x[d.x.length - 1] : null; // the newest time drawn
    this.speed.setData([d.x, d.y, d.yh]);
    this.residual.setData([d.x, d.r, up, lo]);
    this.voltage.setData([d.x, d.u]);
    return d.x.length;
  }

  /** Behind the series: fault windows (all charts) and alarm episodes (residual). */
  drawBack(u, which) {
    const v = this.view;
    if (!v) return;
    const { left, top, width, height } = u.bbox;
    const ctx = u.ctx;
    ctx.save();
    ctx.beginPath();
    ctx.rect(left, top, width, height);
    ctx.clip();
    ctx.fillStyle = FAULT_FILL;
    for (const f of v.faults) {
      const a = u.valToPos(f.x0, 'x', true);
      const b = u.valToPos(f.x1, 'x', true);
      ctx.fillRect(a, top, Math.max(2, b - a), height);
    }
    if (which === 'residual') {
      ctx.fillStyle = ALARM_FILL;
      for (const e of this.episodes) {
        const a = u.valToPos(e.x0, 'x', true);
        const b = u.valToPos(e.x1, 'x', true);
        ctx.fillRect(a, top, Math.max(2, b - a), height);
      }
    }
    ctx.restore();
  }

  /** Above the series: experiment start/end lines, fault and alarm labels. */
  drawFront(u, which) {
    const v = this.view;
    if (!v) return;
    const dpr = window.devicePixelRatio || 1;
    const { left, top, width, height } = u.bbox;
    const ctx = u.ctx;
    ctx.save();
    ctx.beginPath();
    ctx.rect(left, top, width, height);
    ctx.clip();
    ctx.font = `${11 * dpr}px system-ui, sans-serif`;
    ctx.textBaseline = 'top';
    // uPlot leaves the context as its last axis drew (the y values: right-aligned),
    // which put every label left of its x, so that a fault begun just before the
    // window lost the start of its text ("ensor 0.12/s"). labelX places left edges.
    ctx.textAlign = 'left';
    ctx.lineWidth = dpr;
    ctx.strokeStyle = COLORS.ink;
    ctx.fillStyle = COLORS.ink;
    const pad = 3 * dpr;
    const right = left + width;
    const at = (anchor, text) => labelX(anchor, ctx.measureText(text).width, left, right, pad);
    ctx.setLineDash([5 * dpr, 4 * dpr]);
    let markEnd = -Infinity; // a look-back's many marks: no label over the one before
    for (const m of v.marks) {
      const xp = Math.round(u.valToPos(m.x, 'x', true)) + 0.5;
      ctx.beginPath();
      ctx.moveTo(xp, top);
      ctx.lineTo(xp, top + height);
      ctx.stroke();
      // A line's label only while the line is in view (outside, it names nothing).
      if (which === 'speed' && xp >= left && xp <= right) {
        const tx = at(xp, m.label);
        if (v.clock && tx < markEnd) continue;
        markEnd = tx + ctx.measureText(m.label).width + pad;
        ctx.fillText(m.label, tx, top + 2 * dpr);
      }
    }
    ctx.setLineDash([]);
    if (which === 'speed') {
      ctx.fillStyle = '#8a5a00';
      for (const f of v.faults) {
        ctx.fillText(f.label, at(u.valToPos(f.x0, 'x', true), f.label), top + 16 * dpr);
      }
      if (v.message) {
        ctx.fillStyle = COLORS.ink;
        ctx.font = `${14 * dpr}px system-ui, sans-serif`;
        ctx.textAlign = 'center';
        ctx.fillText(v.message, left + width / 2, top + height / 2);
        ctx.textAlign = 'left';
      }
    }
    if (which === 'residual') {
      // The side is marked by a bar on that edge of the plot and a text label, so it
      // does not rely on colour.
      const bar = 5 * dpr;
      // A look-back also holds episodes outside the window (fetched around it), and
      // may hold many: those are skipped, and so is a label over the one before it.
      let labelEnd = -Infinity;
      for (const e of this.episodes) {
        if (v.clock && (e.x1 < v.xmin || e.x0 > v.xmax)) continue;
        const a = u.valToPos(e.x0, 'x', true);
        const b = Math.max(a + 2, u.valToPos(e.x1, 'x', true));
        ctx.fillStyle = COLORS.vermillion;
        if (e.side === 'upper') ctx.fillRect(a, top, b - a, bar);
        else if (e.side === 'lower') ctx.fillRect(a, top + height - bar, b - a, bar);
        else ctx.fillRect(a, top + height / 2 - bar / 2, b - a, bar);
        const text = `⚠ ${e.side === 'upper' ? '▲ upper' : e.side === 'lower' ? '▼ lower' : 'invalid'}`;
        const ty = e.side === 'lower' ? top + height - bar - 15 * dpr : top + bar + 2 * dpr;
        ctx.fillStyle = COLORS.vermillion;
        const tx = at(a, text);
        if (v.clock && tx < labelEnd) continue;
        labelEnd = tx + ctx.measureText(text).width + pad;
        ctx.fillText(text, tx, ty);
      }
    }
    ctx.restore();
  }
}

/**
 * The first and the last point inside the window (else the first and last of all):
 * uPlot's y range takes in the points inside the x range only, so the band's end
 * points must be there for the band to be in view.
 */
function edgeIndices(x, xmin, xmax) {
  let i0 = 0;
  let i1 = x.length - 1;
  while (i0 < i1 && x[i0] < xmin) i0++;
  while (i1 > i0 && x[i1] > xmax) i1--;
  return x[i0] >= xmin && x[i1] <= xmax ? [i0, i1] : [0, x.length - 1];
}

/** The side of an alarm from the residual where it began (used when no frame told us). */
function inferSide(r0, band) {
  if (!Number.isFinite(r0)) return 'invalid';
  if (band && r0 > band.upper) return 'upper';
  if (band && r0 < band.lower) return 'lower';
  return r0 >= 0 ? 'upper' : 'lower';
}
