// The lab view: every bench of the lab on one page, fed by the lab's NATS server
// over its WebSocket listener. This page talks to no bench daemon: the number of
// people watching adds load to the NATS server only (one subscription each), never
// to a bench.
//
// At load: the lab process's /lab.json (where the NATS server is, the prefix, a
// viewer's credentials); each bench's last status from the bucket
// `<prefix>_benches`; the stream `<prefix>_events`'s last alarm events. Then live:
// `<prefix>.*.status` (the heartbeat), `<prefix>.*.samples`, `<prefix>.*.alarm`.

import './lab.css';
import { AuthorizationError, wsconnect } from '@nats-io/nats-core';
import { jetstream, jetstreamManager } from '@nats-io/jetstream';
import { Kvm } from '@nats-io/kv';
import { $, setText } from '../dom.js';
import { Tiles } from './tiles.js';
import { Feed } from './feed.js';

/** Stream messages read back at load for the feed's history. */
const HISTORY = 500;

const tiles = new Tiles($('tiles'));
const feed = new Feed($('feed'));

function notice(text) {
  const el = $('lab-notice');
  el.hidden = !text;
  setText(el, text || '');
}

function busState(state) {
  const el = $('bus-state');
  el.dataset.state = state;
  setText(el, state);
}

/** The bench of a subject `<prefix>.<bench>.<kind>`. */
const benchOf = (subject) => subject.split('.')[1];

function json(m) {
  try {
    return m.json();
  } catch {
    return null;
  }
}

async function history(nc, stream, prefix) {
  const jsm = await jetstreamManager(nc);
  let info;
  try {
    info = await jsm.streams.info(stream);
  } catch {
    return; // no bench has published yet
  }
  const last = info.state.last_seq;
  if (!last) return;
  const js = jetstream(nc);
  const consumer = await js.consumers.get(stream, {
    filter_subjects: `${prefix}.*.alarm`,
    opt_start_seq: Math.max(info.state.first_seq, last - HISTORY + 1),
  });
  const batch = await consumer.fetch({ max_messages: HISTORY, expires: 2000 });
  for await (const m of batch) {
    const body = json(m);
    if (body) feed.add(benchOf(m.subject), body, m.headers?.get('Nats-Msg-Id'));
    if (m.info.pending === 0) break;
  }
}

async function lastStatuses(nc, bucket) {
  let kv;
  try {
    kv = await new Kvm(nc).open(bucket);
  } catch {
    return; // no bench has published yet
  }
  for await (const key of await kv.keys()) {
    const e = await kv.get(key);
    const s = e && e.operation === 'PUT' ? json(e) : null;
    if (s && s.type === 'status') tiles.status(s);
  }
}

/** The lab process's settings for this page; tried again every 5 s until they come. */
async function labConfig() {
  for (;;) {
    try {
      const r = await fetch('/lab.json', { cache: 'no-store' });
      if (!r.ok) throw new Error(`${r.status} ${r.statusText}`);
      return await r.json();
    } catch (e) {
      notice(`Cannot read this page's settings (/lab.json) from motorlab lab: ${e.message}. Retrying in 5 s.`);
      await new Promise((res) => setTimeout(res, 5000));
    }
  }
}

async function start(cfg) {
  const { nats_ws: servers, prefix } = cfg;
  let nc;
  try {
    nc = await wsconnect({
      servers,
      name: 'motorlab lab view',
      user: cfg.user || undefined,
      pass: cfg.password || undefined,
      token: cfg.token || undefined,
      maxReconnectAttempts: -1,
      reconnectTimeWait: 1000,
    });
  } catch (e) {
    // A server that answered and refused the sign-in is not "unreachable": the
    // fix is the view's credentials, not the network (the daemon's `refused`).
    if (e instanceof AuthorizationError) {
      busState('refused');
      notice(
        `The lab's NATS server at ${servers} refused this view's sign-in (${e.message}): check motorlab lab's --user and --password, or --token. Retrying in 5 s.`,
      );
    } else {
      busState('disconnected');
      notice(`Cannot reach the lab's NATS server at ${servers}: ${e.message}. Retrying in 5 s.`);
    }
    setTimeout(() => start(cfg), 5000);
    return;
  }
  busState('connected');
  notice('');
  (async () => {
    for await (const s of nc.status()) {
      if (s.type === 'disconnect') busState('disconnected');
      if (s.type === 'reconnect') busState('connected');
    }
  })();
  // Live first, history after: the feed drops the overlap by message id.
  nc.subscribe(`${prefix}.*.status`, {
    callback: (err, m) => {
      const s = err ? null : json(m);
      if (s && s.type === 'status') tiles.status(s);
    },
  });
  nc.subscribe(`${prefix}.*.samples`, {
    callback: (err, m) => {
      const s = err ? null : json(m);
      if (s) tiles.samples(benchOf(m.subject), s);
    },
  });
  nc.subscribe(`${prefix}.*.alarm`, {
    callback: (err, m) => {
      const body = err ? null : json(m);
      if (body) feed.add(benchOf(m.subject), body, m.headers?.get('Nats-Msg-Id'));
    },
  });
  await lastStatuses(nc, `${prefix}_benches`).catch((e) => notice(`The benches' last status: ${e.message}`));
  await history(nc, `${prefix}_events`, prefix).catch((e) => notice(`The alarm history: ${e.message}`));
  document.body.dataset.ready = 'true';
}

// Staleness and the sparklines move with the clock, not only with messages.
setInterval(() => tiles.refresh(Date.now()), 500);
labConfig().then(start);
