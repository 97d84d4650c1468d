// One alarm feed across benches: the stream's last alarm events at load, then the
// live ones, newest first, each event once (by its Nats-Msg-Id: the history and the
// live subscription overlap at load).

import { diagnosisText, h } from '../dom.js';

/** Events the feed keeps. */
const FEED_MAX = 200;

const VERB = {
  'alarm.raised': 'raised',
  'alarm.cleared': 'cleared',
  'alarm.acknowledged': 'acknowledged',
  'alarm.diagnosed': 'diagnosed',
};

function line(body) {
  const d = body.data || {};
  const verb = VERB[body.type] || body.type;
  const what = d.kind === 'residual' ? `${d.detector} ${d.side ?? ''}`.trim() : d.kind || '';
  let more = '';
  if (body.type === 'alarm.diagnosed' && d.diagnosis) more = ` → ${diagnosisText(d.diagnosis)}`;
  if (body.type === 'alarm.acknowledged' && d.acknowledged_by) more = ` by ${d.acknowledged_by}`;
  if (body.type === 'alarm.raised' && typeof d.residual === 'number') more = ` (r = ${d.residual.toFixed(3)} rad/s)`;
  return `${verb}: alarm ${d.alarm_id ?? d.id ?? '?'} ${what}${more}`;
}

/** The feed in `root` (an <ol>). */
export class Feed {
  constructor(root) {
    this.root = root;
    this.seen = new Set();
    this.items = []; // [{at_ms, el}], newest first
  }

  /** Adds one alarm event of `bench` (its body as the webhooks have it). */
  add(bench, body, msgId) {
    if (msgId) {
      if (this.seen.has(msgId)) return;
      this.seen.add(msgId);
    }
    const at_ms = Date.parse(body.timestamp) || Date.now();
    const when = new Date(at_ms).toLocaleTimeString([], { hour12: false });
    const el = h(
      'li',
      { 'data-testid': 'feed-item', 'data-bench': bench, 'data-event': body.type, 'data-msg-id': msgId || '' },
      h('span', { class: 'when' }, when),
      h('span', { class: 'bench' }, bench),
      line(body),
    );
    // In time order, newest first, wherever a late one falls.
    const i = this.items.findIndex((it) => it.at_ms < at_ms);
    const pos = i < 0 ? this.items.length : i;
    this.items.splice(pos, 0, { at_ms, el, msgId });
    this.root.insertBefore(el, this.root.children[pos] || null);
    while (this.items.length > FEED_MAX) {
      const gone = this.items.pop();
      gone.el.remove();
      this.seen.delete(gone.msgId);
    }
  }
}
