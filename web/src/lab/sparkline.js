// A bench's residual, last SPAN_S seconds, as min/max bars with its band: a 2D
// canvas and nothing else (a wall screen of a dozen tiles redraws cheaply).

/** Seconds of residual a sparkline shows. */
const SPAN_S = 30;

/** The buckets kept for one bench: [{t_ms, lo, hi, alarm}], oldest first. */
export class Residual {
  constructor() {
    this.buckets = [];
  }

  /** Takes one `samples_minmax` message (or a full `samples` frame). */
  push(m, now_ms) {
    // Each bucket (or sample) is placed back from the message's send time by its
    // own time column, so no loop period is assumed.
    const n = m.t_s.length;
    const at = (i) => m.unix_ms - (m.t_s[n - 1] - m.t_s[i]) * 1000;
    if (m.type === 'samples_minmax') {
      for (let i = 0; i < n; i += 1) {
        this.buckets.push({ t_ms: at(i), lo: m.r_min[i], hi: m.r_max[i], alarm: m.alarm[i] === 1 });
      }
    } else if (m.type === 'samples') {
      for (let i = 0; i < n; i += 1) {
        this.buckets.push({ t_ms: at(i), lo: m.r[i], hi: m.r[i], alarm: m.alarm[i] === 1 });
      }
    }
    const since = now_ms - SPAN_S * 1000;
    let drop = 0;
    while (drop < this.buckets.length && this.buckets[drop].t_ms < since) drop += 1;
    if (drop) this.buckets.splice(0, drop);
  }
}

/** Draws `residual` and `band` ({lower, upper} or null) on `canvas`. */
export function draw(canvas, residual, band, now_ms) {
  const ratio = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth * ratio));
  const h = Math.max(1, Math.round(canvas.clientHeight * ratio));
  if (canvas.width !== w) canvas.width = w;
  if (canvas.height !== h) canvas.height = h;
  const g = canvas.getContext('2d');
  g.clearRect(0, 0, w, h);
  // The scale holds the band twice over, and any excursion beyond it.
  let span = band ? 2 * Math.max(Math.abs(band.lower), Math.abs(band.upper)) : 0.1;
  for (const b of residual.buckets) {
    for (const v of [b.lo, b.hi]) if (typeof v === 'number') span = Math.max(span, Math.abs(v) * 1.1);
  }
  const y = (v) => h / 2 - (v / span) * (h / 2);
  const x = (t) => w - ((now_ms - t) / (SPAN_S * 1000)) * w;
  if (band) {
    g.fillStyle = 'rgba(0, 114, 178, 0.10)';
    g.fillRect(0, y(band.upper), w, y(band.lower) - y(band.upper));
  }
  for (const b of residual.buckets) {
    if (typeof b.lo !== 'number' || typeof b.hi !== 'number') continue;
    g.fillStyle = b.alarm ? '#d55e00' : '#1f2328';
    const top = y(b.hi);
    g.fillRect(Math.floor(x(b.t_ms)), top, Math.max(1, ratio), Math.max(1, y(b.lo) - top));
  }
}
