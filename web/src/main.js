// The dashboard: wires the stream, the charts, the alarms (live frames, the daemon's
// history, shelving), the status panel, experiments and thresholds together. Drawing is driven by requestAnimationFrame
// and throttled (never once per frame received): the stream only fills the ring.
// Dragging or zooming the charts, or the 1 h / 24 h windows, leave the live view for
// the look-back (lookback.js) until "Live" or a live window is pressed.
import './style.css';
import { initAlarms } from './alarms.js';
import { api, attempt, notify } from './api.js';
import { Charts } from './charts.js';
import { $, h, setText, fmt, clock, diagnosisText } from './dom.js';
import { initExperiments, faultWindows } from './experiments.js';
import { LookBack, LOOKBACK_WINDOWS, attachGestures } from './lookback.js';
import { Stream, ringFromRecording } from './stream.js';
import { initShelve } from './shelve.js';
import { initThresholds } from './thresholds.js';

const STATUS_EVERY_MS = 2000;
// A running loop streams about 30 frames a second: this long without one while the
// daemon last said its loop runs means the connection is dead without having closed.
const SILENT_MS = 10_000;
const ALARM_LOG_MAX = 200;
const WINDOWS = [10, 60, 600];
// Redraw period per window, about the time the plot takes to move one pixel column
// (~1000 columns): faster redraws would repaint the same picture. Rasterizing the
// canvases costs more main-thread time than the JavaScript that fills them.
const REDRAW_MS = { 10: 33, 60: 66, 600: 250 };

// --- state ---------------------------------------------------------------------
const schedules = new Map(); // experiment id → {schedule, windows}
const raisedSides = new Map(); // loop tick of a raise → 'upper' | 'lower' | 'invalid'
// The raised alarms, by detector: the band's, the validity check's and each
// [[detectors]] entry's are alarms of their own, raised and cleared apart.
const activeAlarms = new Map(); // detector (detectorOf) → the raised frame
// Alarm count since start-up: the daemon's count at its last status, plus the raises
// seen live since the tick that status was taken at.
let countBase = 0;
let countBaseTick = -1;
let liveRaises = []; // loop ticks of recent raises
let band = null;
let windowS = 10;
let replay = null; // {ring, periodS, xmin, xmax, ...} while replaying
let status = null;
let dirty = true; // something besides the ring changed (window, band, schedules)
let drawnVersion = -1;
let lastDraw = 0;
let lastDrawError = null;
let framePending = false;

const params = new URLSearchParams(location.search);
const initialWindow = Number(params.get('window'));
if (WINDOWS.includes(initialWindow)) windowS = initialWindow;

// --- modules -------------------------------------------------------------------
const charts = new Charts({ speed: $('chart-speed'), residual: $('chart-residual'), voltage: $('chart-voltage') });

const thresholds = initThresholds({
  onBand: (b) => {
    band = b;
    invalidate();
  },
});

const alarms = initAlarms({
  onContext: (a) => showAlarmContext(a),
  onChanged: () => refreshStatus(),
});

const shelve = initShelve();

const experiments = initExperiments({
  onReplay: (e) => attempt(() => startReplay(e)),
  onSchedule: (id, schedule) => noteSchedule(id, schedule),
});

const stream = new Stream({
  onData: () => scheduleFrame(),
  onState: (s) => {
    const el = $('ws-state');
    setText(el, s);
    el.dataset.state = s;
    if (s === 'connected') attempt(refreshAll);
  },
  onHello: (f) => {
    if (f.band) thresholds.show(f.band);
    setText($('status-mode'), f.mode ?? '–');
    if ('shelving' in f) shelve.show(f.shelving);
    // The alarms raised when this connection began, as their raise frames said
    // (frames missed while disconnected are not replayed).
    activeAlarms.clear();
    for (const a of Array.isArray(f.alarms) ? f.alarms : []) {
      if (a && a.state === 'raised' && (a.kind === 'residual' || a.kind === 'measurement_invalid')) {
        activeAlarms.set(detectorOf(a), a);
        noteSide(a.tick, a.kind, a.side);
      }
    }
    updateBanner();
    if (Number.isFinite(f.experiment_id)) fetchSchedule(f.experiment_id);
  },
  onAlarm: onAlarm,
  // The log changed: the history and the header's count are asked again.
  onAlarmAcknowledged: () => alarmLogChanged(),
  onAlarmDiagnosed: (f) => onAlarmDiagnosed(f),
  onShelving: (f) => {
    shelve.show(f.shelving);
    alarmLogChanged();
  },
  onExperiment: (f) => {
    if (!Number.isFinite(f.id)) return;
    fetchSchedule(f.id);
    refreshStatus();
    if (!['queued', 'running'].includes(f.state)) attempt(experiments.refreshHistory);
  },
  onNewExperiment: (id) => fetchSchedule(id),
  onStopped: (f) => {
    const reason = typeof f.reason === 'string' ? f.reason : 'no reason given';
    // The daemon says how severe: an orderly stop is news, a fault (deadman, card,
    // trip) or a lost control side is an error.
    notify(`the real-time loop stopped: ${reason}`, f.severity === 'info' ? 'info' : 'error');
    refreshStatus();
  },
  onReset: () => {
    // Another daemon: its ticks, alarms and counters start again.
    lookback.reset();
    raisedSides.clear();
    activeAlarms.clear();
    liveRaises = [];
    countBase = 0;
    countBaseTick = -1;
    showCount();
    updateBanner();
  },
});

const lookback = new LookBack({ stream, onChange: () => onLookbackChange(), plotWidth: () => charts.plotWidth() });

// For the browser tests and for debugging from the console.
window.__motorlab = { stream, charts, lookback };

// --- schedules of the experiments on screen ------------------------------------
function noteSchedule(id, schedule) {
  if (schedule && typeof schedule === 'object') {
    schedules.set(id, { schedule, windows: faultWindows(schedule) });
    invalidate();
  }
}

const fetching = new Set();
function fetchSchedule(id) {
  if (schedules.has(id) || fetching.has(id)) return;
  fetching.add(id);
  api('GET', `/api/experiments/${id}`)
    .then((e) => noteSchedule(id, e && e.schedule))
    .catch(() => {}) // a calibration run that is gone, a restart: no windows to draw
    .finally(() => fetching.delete(id));
}

// --- alarms --------------------------------------------------------------------
/** A frame says the alarm log changed: the history and the count follow, debounced. */
function alarmLogChanged() {
  alarms.changed();
  statusSoon();
}

let statusTimer = null;
function statusSoon() {
  clearTimeout(statusTimer);
  statusTimer = setTimeout(refreshStatus, 250);
}

/**
 * The detector an alarm frame is of: its `detector`, or for an older daemon's
 * frames (the band's and the validity check's only) the one its kind implies.
 */
function detectorOf(f) {
  if (typeof f.detector === 'string') return f.detector;
  return f.kind === 'measurement_invalid' ? 'validity' : 'band';
}

/** A diagnosis arrived: the history shows it, and so does the live entry of its raise. */
function onAlarmDiagnosed(f) {
  alarmLogChanged();
  const a = f && f.alarm;
  const text = a && diagnosisText(a.diagnosis);
  if (!text || !Number.isFinite(a.id)) return;
  const li = $('alarm-log').querySelector(`li[data-alarm-id="${a.id}"][data-state=raised]`);
  if (li) li.append(h('span', { class: 'diagnosis', 'data-testid': 'alarm-entry-diagnosis' }, `diagnosis: ${text}`));
}

function onAlarm(f) {
  alarmLogChanged();
  // A latched episode's condition ended: it stays raised (banner, count) until
  // acknowledged, when its clearing comes.
  if (f.state === 'latched') {
    if (f.kind === 'residual' || f.kind === 'measurement_invalid') logAlarm(f, f.kind);
    return;
  }
  // A frame without its state, kind or tick is not an alarm: no banner for it.
  if (f.state !== 'raised' && f.state !== 'cleared') return;
  if (f.kind !== 'residual' && f.kind !== 'measurement_invalid') return;
  if (!Number.isFinite(f.tick)) return;
  const kind = f.kind;
  if (f.state === 'raised') {
    activeAlarms.set(detectorOf(f), f);
    liveRaises.push(Number.isFinite(f.tick) ? f.tick : Infinity);
    if (liveRaises.length > 200) liveRaises.shift();
    showCount();
    noteSide(f.tick, kind, f.side);
  } else {
    activeAlarms.delete(detectorOf(f));
    // A clearing names the raise it ends: a page that missed the raise (it
    // connected during the episode) learns its side here.
    if (!raisedSides.has(f.raised_tick)) noteSide(f.raised_tick, kind, f.raised_side);
  }
  logAlarm(f, kind);
  updateBanner();
  invalidate();
}

/**
 * The side of the alarm episode that starts at loop tick `tick`: a raise frame's
 * tick is that of the first sample carrying its flag, where the charts find the
 * episode's start.
 */
function noteSide(tick, kind, side) {
  if (!Number.isSafeInteger(tick)) return;
  raisedSides.set(tick, kind === 'measurement_invalid' ? 'invalid' : side ?? null);
  if (raisedSides.size > 1000) raisedSides.delete(raisedSides.keys().next().value);
}

function showCount() {
  setText($('alarm-count'), countBase + liveRaises.filter((t) => t > countBaseTick).length);
}

function sideText(side) {
  return side === 'upper' ? '▲ above upper' : side === 'lower' ? '▼ below lower' : '';
}

function logAlarm(f, kind) {
  const raised = f.state === 'raised';
  const latched = f.state === 'latched';
  const where = Number.isFinite(f.experiment_id) ? `exp #${f.experiment_id} t = ${fmt(f.t_s, 3)} s` : `t = ${fmt(f.t_s, 3)} s`;
  const li = h(
    'li',
    {
      'data-testid': 'alarm-entry',
      'data-state': f.state,
      'data-kind': kind,
      'data-detector': f.detector,
      'data-alarm-id': f.alarm_id,
      class: raised || latched ? 'raised' : 'cleared',
    },
    h('span', { class: 'when' }, clock(f.unix_ms)),
    h('b', {}, raised ? '⚠ RAISED' : latched ? '⚠ latched, awaiting acknowledgement' : '✓ cleared'),
    h('span', {}, kind === 'measurement_invalid' ? 'measurement invalid' : 'residual'),
    typeof f.detector === 'string' ? h('span', { class: 'detector', 'data-testid': 'alarm-entry-detector' }, f.detector) : null,
    raised && f.side ? h('span', { 'data-testid': 'alarm-side' }, sideText(f.side)) : null,
    h('span', {}, `r = ${fmt(f.residual, 4)}`),
    h('span', { class: 'muted' }, where),
  );
  const log = $('alarm-log');
  log.prepend(li);
  while (log.childElementCount > ALARM_LOG_MAX) log.lastElementChild.remove();
  $('alarm-live').hidden = false;
}

function updateBanner() {
  const banner = $('alarm-banner');
  const flag = stream.last && stream.last.alarm;
  const active = activeAlarms.size > 0 || !!flag;
  if (banner.hidden === active) banner.hidden = !active;
  document.body.classList.toggle('in-alarm', active);
  if (!active) return;
  // One line for the residual: the band's alarm if it is raised (the paper's),
  // else the earliest detector's, in full; the other detectors' raised alarms
  // after it, each with its side and time only. The measurement-invalid alarm
  // has its own part.
  const parts = [];
  const residual = [...activeAlarms.values()].filter((f) => f.kind === 'residual').sort((a, b) => (a.unix_ms ?? 0) - (b.unix_ms ?? 0));
  const first = residual.find((f) => detectorOf(f) === 'band') ?? residual[0];
  const where = (f) => (Number.isFinite(f.experiment_id) ? `, experiment #${f.experiment_id} at t = ${fmt(f.t_s, 3)} s` : '');
  const arrow = (f) => (f.side === 'lower' ? '▼' : '▲');
  if (first) {
    const r = `r = ${fmt(first.residual, 4)}`;
    const since = `since ${clock(first.unix_ms)}${where(first)}`;
    // The band is a threshold on r; a sequential detector's alarm is its statistic
    // crossing its own threshold, on one side of the residual.
    let text =
      detectorOf(first) === 'band'
        ? `residual ${sideText(first.side)} threshold (${r}) ${since}`
        : `${detectorOf(first)}: residual ${first.side === 'lower' ? '▼ low' : '▲ high'} (${r}) ${since}`;
    const others = residual.filter((f) => f !== first).map((f) => `${detectorOf(f)} ${arrow(f)} since ${clock(f.unix_ms)}`);
    if (others.length) text += ` — also ${others.join(', ')}`;
    parts.push(text);
  }
  for (const f of activeAlarms.values()) {
    if (f.kind === 'measurement_invalid') parts.push(`measurement invalid since ${clock(f.unix_ms)}${where(f)}`);
  }
  setText($('alarm-banner-text'), `ALARM — ${parts.length ? parts.join('; ') : 'active'}`);
}

// --- status ------------------------------------------------------------------
async function refreshAll() {
  // On every (re)connection: what happened while the page was away is in the log.
  await Promise.all([refreshStatus(), thresholds.refresh(), experiments.loadScenarios(), experiments.refreshHistory(), alarms.refresh()]);
}

let statusBusy = false;
let statusAgain = false;
async function refreshStatus() {
  // One request at a time; one asked for meanwhile (an acknowledgement moved the
  // count) goes out after it, so the count is never left a change behind.
  if (statusBusy) {
    statusAgain = true;
    return;
  }
  statusBusy = true;
  try {
    status = await api('GET', '/api/status');
    showStatus(status);
    lookback.noteStatus(status);
  } catch (e) {
    setText($('status-loop'), e.message);
  } finally {
    statusBusy = false;
  }
  if (statusAgain) {
    statusAgain = false;
    refreshStatus();
  }
}

function showStatus(s) {
  const card = s.card || {};
  const loop = s.loop || {};
  setText($('status-mode'), s.mode ?? '–');
  setText($('status-card'), [card.kind, card.board].filter(Boolean).join(' · ') || '–');
  setText($('status-calibration'), card.calibration ?? '–');
  const rt = $('status-realtime');
  setText(rt, loop.realtime ? 'yes' : 'NO (not real-time)');
  rt.classList.toggle('warn', !loop.realtime);
  setText($('status-latency'), `${fmt(loop.latency_p99_us, 0)} µs / ${fmt(loop.latency_max_us, 0)} µs`);
  setText($('status-overruns'), `${loop.overruns ?? '–'} (missed periods ${loop.missed_periods ?? '–'})`);
  setText($('status-drops'), `samples ${loop.sample_drops ?? '–'}, events ${loop.event_drops ?? '–'}`);
  const loopEl = $('status-loop');
  setText(loopEl, loop.running === false ? `STOPPED: ${loop.stop ?? 'unknown'}` : `running · tick ${loop.loop_tick ?? '–'}`);
  loopEl.classList.toggle('warn', loop.running === false);
  alarms.noteStatus(s);
  if ('shelving' in s) shelve.show(s.shelving);
  if (Number.isFinite(s.alarms_raised)) {
    countBase = s.alarms_raised;
    // The daemon's count holds the raises up to its last counted one; the loop may
    // be ticks ahead of its counting, so its current tick would drop a fresh raise.
    countBaseTick = Number.isFinite(s.last_alarm_raised_tick) ? s.last_alarm_raised_tick : -1;
    showCount();
  }
  experiments.updateStatus(s, stream.last && stream.last.experiment_id !== null ? stream.last.t_s : NaN);
}

setInterval(() => {
  // Polling a daemon that is down only fills the console with failed requests;
  // the WebSocket's reconnection tells when it is back.
  if (stream.state === 'connected') {
    if (stream.silentMs() > SILENT_MS && status?.loop?.running !== false) {
      notify(`no data from the daemon for ${SILENT_MS / 1000} s: reconnecting`);
      stream.drop();
    } else {
      refreshStatus();
      thresholds.refresh().catch(() => {});
    }
  }
  setText($('status-stream'), `${stream.reconnects} reconnects, ${stream.missed} ticks missed, ${stream.malformed} malformed frames`);
}, STATUS_EVERY_MS);

// --- an alarm's context ------------------------------------------------------------
/** The samples around an alarm episode (its record's `context`), with its band. */
function showAlarmContext(a) {
  if (replay) exitReplay();
  lookback.showContext(a.context.from_unix_ms, a.context.to_unix_ms, { id: a.id, band: a.band });
  // The rows are below the charts: a page scrolled down to them would not see it.
  $('chart-speed').scrollIntoView({ block: 'nearest' });
}

// --- replay --------------------------------------------------------------------
async function startReplay(e) {
  const [data, prov] = await Promise.all([
    api('GET', `/api/experiments/${e.id}/samples?format=json`),
    // The band recorded with the experiment; a daemon without the record (older, or
    // a removed row) leaves the current band on screen, and the label says which.
    api('GET', `/api/experiments/${e.id}/provenance`).catch(() => null),
  ]);
  const t = prov && prov.thresholds;
  const recordedBand = t && Number.isFinite(t.lower) && Number.isFinite(t.upper) ? { lower: t.lower, upper: t.upper } : null;
  const samples = data && Array.isArray(data.samples) ? data.samples : [];
  if (samples.length === 0) {
    notify(`experiment #${e.id} has no recorded samples`);
    return;
  }
  const periodS = Number.isFinite(data.period_s) ? data.period_s : stream.periodS;
  const ring = ringFromRecording(samples, e.id);
  const end = (ring.lastTick() + 1) * periodS;
  const schedule = e.schedule || {};
  const sides = new Map();
  // An episode by its raising tick (the recording's ticks are the experiment's);
  // scores recorded before start_tick existed give start_s, a whole number of
  // periods.
  for (const a of (e.score && e.score.alarms) || []) {
    const tick = Number.isSafeInteger(a.start_tick) ? a.start_tick : Number.isFinite(a.start_s) ? Math.round(a.start_s / periodS) : null;
    if (tick !== null) sides.set(tick, a.kind === 'measurement_invalid' ? 'invalid' : a.side);
  }
  replay = {
    id: e.id,
    ring,
    periodS,
    xmin: 0,
    xmax: Math.max(end, Number.isFinite(schedule.duration_s) ? schedule.duration_s : 0),
    faults: faultWindows(schedule)
      .map((w) => ({ x0: w.t0, x1: Math.min(w.t1, end), label: w.label }))
      .filter((w) => w.x1 > w.x0),
    marks: [
      { x: 0, label: `▶ #${e.id}` },
      { x: end, label: `■ #${e.id}` },
    ],
    sideAt: (tick) => sides.get(tick) ?? null,
    band: recordedBand,
    label: `Replay of #${e.id}${e.name ? ` (${e.name})` : ''}: ${samples.length} samples, ${end.toFixed(2)} s, ${e.state}. Live paused; ${
      recordedBand ? `band ${fmt(recordedBand.lower, 4)} … ${fmt(recordedBand.upper, 4)} rad/s as recorded when it was queued` : 'band shown is the current one'
    }.`,
  };
  setText($('replay-label'), replay.label);
  $('replay-banner').hidden = false;
  document.body.classList.add('replaying');
  invalidate();
}

function exitReplay() {
  replay = null;
  $('replay-banner').hidden = true;
  document.body.classList.remove('replaying');
  invalidate();
}

$('replay-exit').addEventListener('click', exitReplay);

// --- window selector, look-back --------------------------------------------------
// 10 s / 60 s / 10 min are live windows; 1 h / 24 h look back, ending at the newest
// sample. A drag or a zoom makes a window of its own: no window button is pressed
// then, and "Live" (pressed while live) is the way back.
function selectWindow(w) {
  if (LOOKBACK_WINDOWS.includes(w)) {
    lookback.followWindow(w);
  } else {
    windowS = w;
    lookback.exit();
  }
  showWindowButtons();
  invalidate();
}

function showWindowButtons() {
  for (const b of document.querySelectorAll('[data-window]')) {
    const w = Number(b.dataset.window);
    b.setAttribute('aria-pressed', String(lookback.active ? lookback.follow === w : w === windowS));
  }
  $('live').setAttribute('aria-pressed', String(!lookback.active));
  $('lookback-later').disabled = !lookback.active;
  document.body.classList.toggle('looking-back', lookback.active);
}

function onLookbackChange() {
  showWindowButtons();
  if (!lookback.context) alarms.deselect();
  invalidate();
}

/** Look-back gestures act on what is on screen: the live window becomes a look-back one. */
function intoLookback() {
  if (!lookback.active) {
    const v = liveWindow();
    lookback.enter(lookback.toUnixS(v.xmin), lookback.toUnixS(v.xmax));
  }
  return lookback;
}

for (const b of document.querySelectorAll('[data-window]')) b.addEventListener('click', () => selectWindow(Number(b.dataset.window)));
$('live').addEventListener('click', () => selectWindow(windowS));
$('lookback-earlier').addEventListener('click', () => !replay && intoLookback().pan(0.5));
$('lookback-later').addEventListener('click', () => !replay && lookback.active && lookback.pan(-0.5));
$('zoom-in').addEventListener('click', () => !replay && intoLookback().zoom(0.5, lookback.follow ? 1 : 0.5));
$('zoom-out').addEventListener('click', () => !replay && intoLookback().zoom(2, lookback.follow ? 1 : 0.5));
attachGestures(charts.all, {
  canPan: () => !replay,
  pan: (frac) => intoLookback().pan(frac),
  zoom: (factor, at) => intoLookback().zoom(factor, at),
});
selectWindow(LOOKBACK_WINDOWS.includes(initialWindow) ? initialWindow : windowS);

// --- drawing -------------------------------------------------------------------

/** The live window: the last `windowS` seconds of loop time, plotted as tick × Ts. */
function liveWindow() {
  const p = stream.periodS;
  const last = stream.ring.lastTick();
  let xmax = last === null ? windowS : (last + 1) * p;
  let xmin = xmax - windowS;
  // Shortly after start-up the window fills from the left instead of showing
  // negative times.
  if (xmin < 0) {
    xmin = 0;
    xmax = windowS;
  }
  return { xmin, xmax };
}

function liveView() {
  const { xmin, xmax } = liveWindow();
  return {
    ring: stream.ring,
    periodS: stream.periodS,
    xmin,
    xmax,
    band,
    ...overlays(xmin, xmax),
    sideAt: (tick) => raisedSides.get(tick) ?? null,
  };
}

/** Fault windows and experiment start/end lines of the ring's experiments in [xmin, xmax] (loop s). */
function overlays(xmin, xmax) {
  const p = stream.periodS;
  const faults = [];
  const marks = [];
  const current = stream.last ? stream.last.experiment_id : null;
  for (const e of stream.experiments.values()) {
    const o = e.origin * p;
    const ended = current !== e.id;
    const endX = (e.last + 1) * p;
    if (e.first <= e.origin + 1) marks.push({ x: o, label: `▶ #${e.id}` });
    if (ended) marks.push({ x: endX, label: `■ #${e.id}` });
    const s = schedules.get(e.id);
    if (!s) continue;
    for (const w of s.windows) {
      const x0 = o + w.t0;
      const x1 = ended ? Math.min(o + w.t1, endX) : o + w.t1;
      if (x1 > x0 && x1 >= xmin && x0 <= xmax) faults.push({ x0, x1, label: w.label });
    }
  }
  return { faults, marks };
}

/** The look-back's view: its window, with the live view's band and overlays. */
function lookbackView() {
  return lookback.view({ band, overlays, sideAt: (tick) => raisedSides.get(tick) ?? null });
}

const LOOKBACK_TEXT = { loading: 'loading…', empty: 'no data recorded here', error: 'could not load the recording' };

/** The look-back's line: its window in wall-clock time, and how fine the data are. */
function lookbackLine() {
  const from = when(lookback.xmin * 1000);
  const to = when(lookback.xmax * 1000);
  const l = lookback.loaded;
  let res = '';
  if (lookback.source() === 'ring') res = 'full resolution (live buffer)';
  else if (l) res = l.bucketMs <= l.periodS * 1000 * 1.001 ? 'full resolution' : `buckets of ${fmtBucket(l.bucketMs)}`;
  const c = lookback.context;
  // Four significant digits, not four decimals: a band of ±1e-9 is not "0.0000".
  const sig = (v) => String(+v.toPrecision(4));
  const ctx = c ? ` · alarm #${c.id}${c.band ? `, its band ${sig(c.band.lower)} … ${sig(c.band.upper)} rad/s` : ''}` : '';
  return `look-back${ctx} · ${from} – ${to}${res ? ` · ${res}` : ''}`;
}

/** A window's edge: the clock, with the date once the window reaches over a day boundary. */
function when(ms) {
  const d0 = new Date(lookback.xmin * 1000);
  const d1 = new Date(lookback.xmax * 1000);
  if (d0.toDateString() === d1.toDateString()) return clock(ms);
  const d = new Date(ms);
  const p = (n) => String(n).padStart(2, '0');
  return `${d.getFullYear()}-${p(d.getMonth() + 1)}-${p(d.getDate())} ${clock(ms)}`;
}

function fmtBucket(ms) {
  return ms < 1000 ? `${+ms.toFixed(1)} ms` : ms < 60_000 ? `${+(ms / 1000).toFixed(2)} s` : `${+(ms / 60_000).toFixed(1)} min`;
}

function showLookbackState() {
  const el = $('lookback-state');
  const s = lookback.shownState();
  if (el.dataset.state !== s) el.dataset.state = s; // called every frame: no needless DOM writes
  setText(el, s === 'error' ? `${LOOKBACK_TEXT.error}: ${lookback.message}` : LOOKBACK_TEXT[s] ?? '');
}

function streamLine() {
  const l = stream.last;
  if (!l) return stream.state === 'connected' ? 'connected, no samples yet' : 'waiting for the daemon';
  const loopT = `loop t = ${(l.tick * stream.periodS).toFixed(1)} s`;
  const exp = l.experiment_id !== null ? `experiment #${l.experiment_id}, t = ${fmt(l.t_s, 2)} s` : `monitoring, t = ${fmt(l.t_s, 1)} s`;
  return `live · ${loopT} · ${exp}`;
}

// A frame is requested only when there is something new to draw, and no earlier
// than the window's redraw period after the last one: an idle page (loop stopped,
// replay on screen) costs nothing.
function invalidate() {
  dirty = true;
  scheduleFrame();
}

function scheduleFrame() {
  if (framePending) return;
  framePending = true;
  // The look-back redraws on a drag's every move: nothing streams into it.
  const wait = replay || lookback.active ? 0 : Math.max(0, lastDraw + (REDRAW_MS[windowS] ?? 33) - performance.now());
  setTimeout(() => requestAnimationFrame(frame), wait);
}

function frame(now) {
  framePending = false;
  updateBanner(); // follows the samples' alarm flag even while a replay is shown
  const version = replay ? replay.ring.version : lookback.active ? lookback.version : stream.ring.version;
  if (!dirty && version === drawnVersion) return;
  lastDraw = now;
  dirty = false;
  drawnVersion = version;
  try {
    charts.render(replay ? { ...replay, band: replay.band ?? band } : lookback.active ? lookbackView() : liveView());
  } catch (e) {
    // A drawing bug must not stop the page; say it once per message.
    if (lastDrawError !== e.message) notify(`chart: ${e.message}`);
    lastDrawError = e.message;
  }
  setText($('stream-status'), replay ? 'replay' : lookback.active ? lookbackLine() : streamLine());
  showLookbackState();
  if (status) experiments.updateStatus(status, stream.last && stream.last.experiment_id !== null ? stream.last.t_s : NaN);
}

// Chart width follows its panel; resizing waits for the next frame so the
// ResizeObserver never triggers itself in a loop.
let resizePending = false;
new ResizeObserver(() => {
  if (resizePending) return;
  resizePending = true;
  requestAnimationFrame(() => {
    resizePending = false;
    charts.resize($('chart-speed').clientWidth);
    invalidate();
  });
}).observe($('chart-speed'));

stream.start();
scheduleFrame();
