// The three charts (uPlot): speed and estimate, residual with its band and alarm
// episodes, applied voltage. Data come from a Ring, decimated to at most two points
// (min and max) per pixel column, so a 10 min window at 200 Hz draws ~2 points per
// column instead of 120 000 points. Overlays (fault windows, experiment start/end,
// alarm episodes and their side) are painted in uPlot's draw hooks.
import uPlot from 'uplot';
import 'uplot/dist/uPlot.min.css';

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
    const make = (el, which, height, yLabel, series, extra = {}) =>
      new uPlot(
        {
          width,
          height,
          scales: { x: xScale, y: { auto: true } },
          axes: [
            { ...axisStyle, values: (u, splits) => splits.map(fmtSeconds), size: 36 },
            { ...axisStyle, label: yLabel, labelSize: 18, labelFont: '12px system-ui, sans-serif', size: 62 },
          ],
          // Synced crosshair across the three charts; no drag-zoom (the window buttons
          // own the x range).
          cursor: { sync: { key: 'motorlab' }, drag: { x: false, y: false, setScale: false } },
          legend: { live: true },
          series: [{ label: 'time', value: (u, v) => fmtSeconds(v) }, ...series],
          hooks: {
            drawClear: [(u) => this.drawBack(u, which)],
            draw: [(u) => this.drawFront(u, which)],
          },
          ...extra,
        },
        [[], ...series.map(() => [])],
        el,
      );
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

  /**
   * Draws a view: {ring, periodS, xmin, xmax (s), band {lower, upper} | null,
   * faults [{x0, x1, label}], marks [{x, label}], sideAt(tick) → side | null}.
   */
  render(view) {
    this.view = view;
    this.draws++;
    const px = Math.max(100, Math.round(this.residual.bbox.width / (window.devicePixelRatio || 1)));
    const p = view.periodS;
    const d = decimate(view.ring, view.xmin / p, view.xmax / p, px, p);
    const band = view.band;
    this.episodes = d.episodes.map((e) => ({
      x0: e.t0 * p,
      x1: (e.t1 + 1) * p,
      open: !!e.open,
      side: view.sideAt?.(e.t0) ?? inferSide(e.r0, band),
    }));
    // The band is two horizontal lines: only their end points are given (spanGaps
    // joins them), so a redraw strokes and dashes 2 points instead of thousands.
    const n = d.x.length;
    const up = new Array(n).fill(null);
    const lo = new Array(n).fill(null);
    if (band && n > 0) {
      up[0] = up[n - 1] = band.upper;
      lo[0] = lo[n - 1] = band.lower;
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
    for (const m of v.marks) {
      const xp = Math.round(u.valToPos(m.x, 'x', true)) + 0.5;
      ctx.beginPath();
      ctx.moveTo(xp, top);
      ctx.lineTo(xp, top + height);
      ctx.stroke();
      // A line's label only while the line is in view (outside, it names nothing).
      if (which === 'speed' && xp >= left && xp <= right) ctx.fillText(m.label, at(xp, m.label), top + 2 * dpr);
    }
    ctx.setLineDash([]);
    if (which === 'speed') {
      ctx.fillStyle = '#8a5a00';
      for (const f of v.faults) {
        ctx.fillText(f.label, at(u.valToPos(f.x0, 'x', true), f.label), top + 16 * dpr);
      }
    }
    if (which === 'residual') {
      // The side is marked by a bar on that edge of the plot and a text label, so it
      // does not rely on colour.
      const bar = 5 * dpr;
      for (const e of this.episodes) {
        const a = u.valToPos(e.x0, 'x', true);
        const b = Math.max(a + 2, u.valToPos(e.x1, 'x', true));
        ctx.fillStyle = COLORS.vermillion;
        if (e.side === 'upper') ctx.fillRect(a, top, b - a, bar);
        else if (e.side === 'lower') ctx.fillRect(a, top + height - bar, b - a, bar);
        else ctx.fillRect(a, top + height / 2 - bar / 2, b - a, bar);
        const text = `⚠ ${e.side === 'upper' ? '▲ upper' : e.side === 'lower' ? '▼ lower' : 'invalid'}`;
        const ty = e.side === 'lower' ? top + height - bar - 15 * dpr : top + bar + 2 * dpr;
        ctx.fillStyle = COLORS.vermillion;
        ctx.fillText(text, at(a, text), ty);
      }
    }
    ctx.restore();
  }
}

/** The side of an alarm from the residual where it began (used when no frame told us). */
function inferSide(r0, band) {
  if (!Number.isFinite(r0)) return 'invalid';
  if (band && r0 > band.upper) return 'upper';
  if (band && r0 < band.lower) return 'lower';
  return r0 >= 0 ? 'upper' : 'lower';
}
