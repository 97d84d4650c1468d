// One tile per bench: its name, state, mode, loop health, residual sparkline and
// open alarm, from the bench's status messages and samples. A tile appears with a
// bench's first status and goes stale by itself when the heartbeat stops.

import { $, h, setText } from '../dom.js';
import { Residual, draw } from './sparkline.js';

/** Heartbeats a bench may miss before its tile goes stale. */
const STALE_AFTER_BEATS = 3;

/** The tiles of the lab, by bench name. */
export class Tiles {
  constructor(root) {
    this.root = root;
    this.benches = new Map();
  }

  /** A bench's tile, made when first needed. */
  tile(name) {
    let b = this.benches.get(name);
    if (b) return b;
    const canvas = h('canvas', { 'data-testid': 'sparkline', 'aria-label': `${name}: residual, last 30 s` });
    const el = h(
      'article',
      { class: 'tile', 'data-testid': 'tile', 'data-bench': name, 'data-state': 'ok' },
      h('div', { class: 'tile-head' },
        h('span', { class: 'tile-name', 'data-testid': 'tile-name' }, name),
        h('span', { class: 'tile-state', 'data-testid': 'tile-state' }, 'waiting')),
      h('div', { class: 'tile-facts', 'data-testid': 'tile-facts' }, '–'),
      h('div', { class: 'tile-alarm', 'data-testid': 'tile-alarm', role: 'status' }),
      canvas,
      h('a', { 'data-testid': 'tile-link', href: '#', target: '_blank', rel: 'noopener' }, 'dashboard ↗'),
    );
    b = { name, el, canvas, status: null, residual: new Residual() };
    this.benches.set(name, b);
    // In name order, so a wall screen keeps its layout as benches come and go.
    const after = [...this.root.children].find((c) => c.dataset.bench > name);
    this.root.insertBefore(el, after || null);
    return b;
  }

  /** A status message (live, or the bucket's last one). */
  status(s) {
    const b = this.tile(s.bench);
    if (b.status && b.status.unix_ms > s.unix_ms) return; // an older one, late
    b.status = s;
    const loop = s.loop;
    const health = loop.running
      ? `loop ${(loop.period_s * 1000).toFixed(0)} ms, p99 ${loop.latency_p99_us.toFixed(0)} µs, ${loop.overruns} overruns`
      : `loop stopped: ${loop.stop || 'unknown'}`;
    const doing = s.experiment ? `experiment ${s.experiment.id} (${s.experiment.phase})` : s.mode;
    setText($('tile-facts', b.el), `${doing} · ${health}`);
    const open = s.open_alarms || [];
    setText(
      $('tile-alarm', b.el),
      open.length
        ? `⚠ ${open.map((a) => `${a.detector} ${a.side ?? a.kind}`).join(', ')}`
        : '',
    );
    $('tile-link', b.el).href = s.dashboard_url;
    this.refresh(Date.now());
  }

  /** A samples message of bench `name`. */
  samples(name, m) {
    const b = this.benches.get(name);
    if (b) b.residual.push(m, Date.now());
  }

  /** Recomputes every tile's state (stale, alarm, ok) and redraws the sparklines. */
  refresh(now_ms) {
    let alarm = 0;
    let stale = 0;
    for (const b of this.benches.values()) {
      const s = b.status;
      let state = 'ok';
      let label = s ? s.mode : 'waiting';
      if (!s || now_ms - s.unix_ms > STALE_AFTER_BEATS * s.interval_s * 1000) {
        state = 'stale';
        label = s ? `no heartbeat for ${Math.round((now_ms - s.unix_ms) / 1000)} s` : 'no status yet';
        stale += 1;
      } else if ((s.open_alarms || []).length > 0 || !s.loop.running) {
        state = 'alarm';
        label = s.loop.running ? 'ALARM' : 'LOOP STOPPED';
        alarm += 1;
      }
      if (b.el.dataset.state !== state) b.el.dataset.state = state;
      setText($('tile-state', b.el), label);
      draw(b.canvas, b.residual, s ? s.band : null, now_ms);
    }
    setText($('bench-count'), this.benches.size);
    setText($('alarm-benches'), alarm);
    setText($('stale-benches'), stale);
  }
}
