// Experiments: the paper's scenarios, the fault-schedule editor, the running one and
// the queue, and the history with its scoring, CSV downloads and replays.
import { api, attempt, notify } from './api.js';
import { $, h, setText, fmt, when } from './dom.js';

const PAGE = 20;
const KINDS = ['abrupt', 'incipient', 'intermittent', 'disconnect'];
const TARGETS = ['sensor', 'actuator'];

/** Fault windows of a schedule in experiment seconds: [{t0, t1, label}]. */
export function faultWindows(schedule) {
  const out = [];
  if (!schedule || !Array.isArray(schedule.faults)) return out;
  const end = Number.isFinite(schedule.duration_s) ? schedule.duration_s : Infinity;
  for (const f of schedule.faults) {
    if (!f || typeof f !== 'object') continue;
    const label = `${f.kind} ${f.target}`;
    if (f.kind === 'intermittent' && Array.isArray(f.pulses)) {
      for (const p of f.pulses) {
        if (Number.isFinite(p.start_s) && Number.isFinite(p.duration_s)) {
          out.push({ t0: p.start_s, t1: p.start_s + p.duration_s, label: `${label} ${p.magnitude ?? ''}` });
        }
      }
    } else if (Number.isFinite(f.start_s)) {
      let t1 = end;
      if (f.kind === 'disconnect' && Number.isFinite(f.duration_s)) t1 = f.start_s + f.duration_s;
      else if (Number.isFinite(f.end_s)) t1 = f.end_s;
      const size = f.kind === 'abrupt' ? ` ${f.magnitude}` : f.kind === 'incipient' ? ` ${f.slope_per_s}/s` : '';
      out.push({ t0: f.start_s, t1: Math.min(t1, end), label: label + size });
    }
  }
  return out;
}

/** "abrupt sensor @3 s: 5 ms" per fault, or MISSED. */
function scoreCells(score) {
  if (!score || !Array.isArray(score.faults)) return ['–'];
  if (score.faults.length === 0) return ['no fault'];
  return score.faults.map((f) => {
    const what = `${f.kind} ${f.target} @${fmt(f.start_s, 2)} s`;
    const missed = f.delay_s === null || f.delay_s === undefined;
    // Intermittent faults are scored per pulse too.
    const pulses = Array.isArray(f.pulses) ? f.pulses : null;
    const pulsesHit = pulses ? pulses.filter((p) => Number.isFinite(p.delay_s)).length : 0;
    const pulseText = pulses
      ? ` · pulses ${pulsesHit}/${pulses.length}${pulsesHit ? ` (${pulses.map((p) => (Number.isFinite(p.delay_s) ? fmt(p.delay_s * 1000, 0) : '✖')).join(', ')} ms)` : ''}`
      : '';
    return h(
      'div',
      { class: missed || (pulses && pulsesHit < pulses.length) ? 'missed' : 'detected', 'data-testid': 'fault-score' },
      what,
      ': ',
      missed ? h('b', {}, '✖ MISSED') : `${fmt(f.delay_s * 1000, 0)} ms`,
      pulseText,
    );
  });
}

export function initExperiments({ onReplay, onSchedule }) {
  let offset = 0;
  let total = 0;
  let running = null; // status.experiment: {id, phase} | null

  // --- scenarios ---------------------------------------------------------------
  const start = async (schedule, name) => {
    const body = { ...schedule };
    if (name) body.name = name;
    const e = await api('POST', '/api/experiments', body);
    if (e && Number.isFinite(e.id)) {
      onSchedule(e.id, e.schedule || schedule);
      notify(`experiment #${e.id} queued${e.position ? ` (position ${e.position})` : ''}`, 'info');
    }
    return e;
  };

  async function loadScenarios() {
    const box = $('scenarios');
    const list = await api('GET', '/api/scenarios');
    box.replaceChildren(
      ...(Array.isArray(list) ? list : []).map((s) =>
        h(
          'button',
          {
            type: 'button',
            'data-testid': `scenario-${s.name}`,
            title: JSON.stringify(s.schedule),
            onclick: () => attempt(() => start(s.schedule, s.name)),
          },
          s.name,
        ),
      ),
    );
  }

  // --- the schedule editor -----------------------------------------------------
  const rows = $('fault-rows');
  let nextRow = 0;

  function addFault(f = { kind: 'abrupt', target: 'sensor', start: 3, size: 0.5, duration: '' }) {
    const i = nextRow++;
    const select = (name, options, value) =>
      h('select', { 'data-testid': `fault-${name}-${i}`, name }, ...options.map((o) => h('option', { value: o, selected: o === value }, o)));
    const input = (name, value, attrs = {}) =>
      h('input', { type: 'number', step: 'any', name, value, 'data-testid': `fault-${name}-${i}`, ...attrs });
    const kind = select('kind', KINDS, f.kind);
    const size = input('size', f.size);
    const count = input('count', 3, { min: 1, step: 1, title: 'pulses' });
    const every = input('every', 2, { min: 0, title: 'seconds between pulse starts' });
    const pulses = h('span', { class: 'pulses' }, count, ' × every ', every, ' s');
    const tr = h(
      'tr',
      { 'data-testid': `fault-row-${i}`, 'data-row': i },
      h('td', {}, kind),
      h('td', {}, select('target', TARGETS, f.target)),
      h('td', {}, input('start', f.start, { min: 0 })),
      h('td', {}, size),
      h('td', {}, input('duration', f.duration, { min: 0, placeholder: 'to end' })),
      h('td', {}, pulses),
      h('td', {}, h('button', { type: 'button', class: 'link', 'data-testid': `fault-remove-${i}`, onclick: () => tr.remove() }, 'remove')),
    );
    // Only the fields the kind uses are editable, so the form says what is sent.
    const sync = () => {
      size.disabled = kind.value === 'disconnect';
      pulses.hidden = kind.value !== 'intermittent';
    };
    kind.addEventListener('change', sync);
    sync();
    rows.append(tr);
  }

  /** The editor as a schedule body; empty optional fields are left out. */
  function readSchedule() {
    const val = (el) => (el.value.trim() === '' ? undefined : Number(el.value));
    const duration = val($('schedule-duration'));
    const body = { duration_s: duration, faults: [] };
    const v = val($('schedule-voltage'));
    if (v !== undefined) body.voltage_v = v;
    for (const tr of rows.querySelectorAll('tr')) {
      const get = (name) => tr.querySelector(`[name="${name}"]`);
      const kind = get('kind').value;
      const target = get('target').value;
      const startS = val(get('start'));
      const size = val(get('size'));
      const dur = val(get('duration'));
      const f = { kind, target };
      if (kind === 'intermittent') {
        const n = Math.max(1, Math.floor(val(get('count')) ?? 1));
        const every = val(get('every')) ?? 0;
        f.pulses = Array.from({ length: n }, (_, k) => ({ start_s: (startS ?? 0) + k * every, duration_s: dur, magnitude: size }));
      } else {
        f.start_s = startS;
        if (kind === 'abrupt') f.magnitude = size;
        if (kind === 'incipient') f.slope_per_s = size;
        if (kind === 'disconnect') f.duration_s = dur;
        else if (dur !== undefined && startS !== undefined) f.end_s = startS + dur;
      }
      body.faults.push(f);
    }
    return body;
  }

  $('fault-add').addEventListener('click', () => addFault());
  $('schedule-editor').addEventListener('submit', (e) => {
    e.preventDefault();
    const name = $('schedule-name').value.trim();
    attempt(() => start(readSchedule(), name || undefined));
  });
  addFault();

  // --- running and queue -------------------------------------------------------
  $('experiment-stop').addEventListener('click', () => {
    if (!running) return;
    const id = running.id;
    attempt(async () => {
      await api('POST', `/api/experiments/${id}/stop`);
      notify(`experiment #${id} stopped`, 'info');
    });
  });

  function updateStatus(status, tS) {
    running = status && status.experiment && Number.isFinite(status.experiment.id) ? status.experiment : null;
    $('experiment-stop').disabled = !running;
    setText(
      $('running-experiment'),
      running ? `running #${running.id} (${running.phase ?? 'running'})${Number.isFinite(tS) ? ` · t = ${tS.toFixed(2)} s` : ''}` : 'none running',
    );
    const queue = status && Array.isArray(status.queue) ? status.queue : [];
    const box = $('queue');
    const shown = [...box.children].map((li) => li.dataset.id).join(',');
    if (shown !== queue.join(',')) {
      box.replaceChildren(
        ...queue.map((id) =>
          h(
            'li',
            { 'data-testid': `queue-item-${id}`, 'data-id': id },
            `#${id} queued `,
            h(
              'button',
              {
                type: 'button',
                class: 'link',
                'data-testid': `queue-remove-${id}`,
                onclick: () => attempt(() => api('DELETE', `/api/experiments/${id}`)),
              },
              'remove',
            ),
          ),
        ),
      );
    }
    $('queue-empty').hidden = queue.length > 0;
  }

  // --- history -----------------------------------------------------------------
  async function refreshHistory() {
    const page = await api('GET', `/api/experiments?limit=${PAGE}&offset=${offset}`);
    const items = page && Array.isArray(page.items) ? page.items : [];
    total = Number.isFinite(page && page.total) ? page.total : items.length;
    setText($('history-total'), `${total} experiment${total === 1 ? '' : 's'}${total > PAGE ? `, ${offset + 1}–${offset + items.length}` : ''}`);
    $('history-newer').disabled = offset === 0;
    $('history-older').disabled = offset + PAGE >= total;
    $('history-rows').replaceChildren(...items.map(historyRow));
    for (const e of items) if (e.schedule) onSchedule(e.id, e.schedule);
  }

  function historyRow(e) {
    const id = e.id;
    const score = e.score;
    const replay = () => onReplay(e);
    const fa = score && Number.isFinite(score.false_alarms) ? score.false_alarms : null;
    const faTitle = score && Array.isArray(score.false_alarm_starts_s) && score.false_alarm_starts_s.length ? `at ${score.false_alarm_starts_s.map((s) => fmt(s, 2)).join(', ')} s` : undefined;
    return h(
      'tr',
      { 'data-testid': `history-row-${id}`, class: 'clickable', title: 'click to replay', onclick: replay },
      h('td', {}, `#${id}`),
      h('td', {}, e.name ?? '–'),
      h('td', { 'data-testid': `history-state-${id}`, class: `state-${e.state}` }, e.state, e.message ? h('div', { class: 'muted' }, e.message) : null),
      h('td', {}, when(e.started_ms ?? e.created_ms)),
      h('td', { 'data-testid': `history-faults-${id}` }, ...scoreCells(score)),
      h('td', { 'data-testid': `history-false-alarms-${id}`, title: faTitle, class: fa ? 'missed' : '' }, fa === null ? '–' : String(fa)),
      h('td', {}, Number.isFinite(e.samples) ? String(e.samples) : '–'),
      h(
        'td',
        { class: 'actions' },
        h(
          'a',
          {
            href: `/api/experiments/${id}/samples?format=csv`,
            download: `experiment-${id}.csv`, // the daemon's Content-Disposition name
            'data-testid': `csv-${id}`,
            onclick: (ev) => ev.stopPropagation(), // a download, not a replay
          },
          'CSV',
        ),
        ' ',
        h(
          'button',
          {
            type: 'button',
            'data-testid': `replay-${id}`,
            onclick: (ev) => {
              ev.stopPropagation();
              replay();
            },
          },
          'Replay',
        ),
      ),
    );
  }

  $('history-refresh').addEventListener('click', () => attempt(refreshHistory));
  $('history-newer').addEventListener('click', () => {
    offset = Math.max(0, offset - PAGE);
    attempt(refreshHistory);
  });
  $('history-older').addEventListener('click', () => {
    if (offset + PAGE < total) offset += PAGE;
    attempt(refreshHistory);
  });

  return { loadScenarios, refreshHistory, updateStatus };
}
