// The alarm history: the daemon's alarm log (GET /api/alarms) over the last 24 h,
// a page at a time and filtered by state, each episode acknowledged from its row
// (POST /api/alarms/{id}/ack) with the operator's name and a comment. The live
// frames only say that something changed; the list is always the daemon's, asked
// again a moment after them, so a page opened in the morning shows the night's
// alarms and two pages never disagree about who acknowledged what.
import { api, attempt, errorText, notify } from './api.js';
import { $, h, setText, fmt, when, recallName, rememberName, diagnosisText } from './dom.js';

const PAGE = 20;
const DAY_MS = 24 * 3600 * 1000;
// Frames come in bursts (a raise and its clear, a bulk acknowledgement is one frame
// per episode): one request after the burst instead of one per frame.
const DEBOUNCE_MS = 250;

function sideText(side) {
  return side === 'upper' ? '▲ upper' : side === 'lower' ? '▼ lower' : '–';
}

function kindText(kind) {
  return kind === 'measurement_invalid' ? 'measurement invalid' : kind === 'residual' ? 'residual' : String(kind ?? '–');
}

/** The state as an operator reads it: a latched episode waits for its acknowledgement. */
function stateText(a) {
  if (a.state === 'open') return a.latched && Number.isFinite(a.cleared_unix_ms) ? 'latched: condition ended, awaiting acknowledgement' : '⚠ open';
  if (a.state === 'cleared') return a.closed_by ? `ended (${a.closed_by})` : 'cleared';
  if (a.state === 'interrupted') return 'interrupted (daemon stopped)';
  return String(a.state ?? '–');
}

/**
 * `onContext(record)`: a row was clicked, its record (with `context`) fetched.
 * `onChanged()`: an acknowledgement went through (the header count moves).
 */
export function initAlarms({ onContext, onChanged }) {
  let offset = 0;
  let total = 0;
  let seq = 0;
  let timer = null;
  let selected = null; // id of the row whose context is on the charts
  const drafts = new Map(); // id → comment being typed: a refresh must not lose it
  const filter = $('alarm-filter');
  const byInput = $('alarm-ack-by');
  byInput.value = recallName();

  /** Something changed in the log (a frame, a reconnection): ask again shortly. */
  function changed() {
    clearTimeout(timer);
    timer = setTimeout(() => attempt(refresh), DEBOUNCE_MS);
  }

  async function refresh() {
    clearTimeout(timer);
    const my = ++seq;
    const q = new URLSearchParams({ from_unix_ms: String(Date.now() - DAY_MS), limit: String(PAGE), offset: String(offset) });
    if (filter.value) q.set('state', filter.value);
    const page = await api('GET', `/api/alarms?${q}`);
    if (my !== seq) return; // a newer request is under way
    const items = page && Array.isArray(page.items) ? page.items : [];
    total = page && Number.isFinite(page.total) ? page.total : items.length;
    // The page emptied under us (acknowledged, aged out of the 24 h): the last one.
    if (items.length === 0 && offset > 0 && total > 0) {
      offset = Math.max(0, Math.floor((total - 1) / PAGE) * PAGE);
      return refresh();
    }
    render(items);
  }

  function render(items) {
    const rows = $('alarm-rows');
    // The comment being typed keeps its focus and caret across the re-render.
    const active = document.activeElement;
    const focusId = active && active.dataset && active.dataset.testid === 'alarm-ack-comment' ? active.closest('tr')?.dataset.alarmId : null;
    const caret = focusId ? active.selectionStart : null;
    rows.replaceChildren(...items.map(row));
    if (focusId) {
      const el = rows.querySelector(`tr[data-alarm-id="${focusId}"] [data-testid=alarm-ack-comment]`);
      if (el) {
        el.focus();
        if (caret !== null) el.setSelectionRange(caret, caret);
      }
    }
    const what = filter.value ? `${filter.value} ` : '';
    $('alarm-history-empty').hidden = items.length > 0;
    setText($('alarm-history-empty'), filter.value ? `No ${filter.value} alarm in the last 24 h.` : 'No alarm in the last 24 h.');
    setText(
      $('alarm-history-total'),
      total === 0 ? '' : `${total} ${what}alarm${total === 1 ? '' : 's'} in the last 24 h${total > PAGE ? `, ${offset + 1}–${offset + items.length}` : ''}`,
    );
    $('alarm-newer').disabled = offset === 0;
    $('alarm-older').disabled = offset + PAGE >= total;
  }

  function row(a) {
    const id = a.id;
    const open = a.state === 'open';
    const tr = h(
      'tr',
      {
        'data-testid': 'alarm-row',
        'data-alarm-id': id,
        'data-state': a.state,
        'data-acknowledged': String(a.acknowledged === true),
        class: `clickable alarm-${a.state}${a.acknowledged ? '' : ' unack'}${selected === id ? ' selected' : ''}`,
        title: 'Show its samples in the charts',
        onclick: (e) => {
          // Typing a comment or pressing Acknowledge is not a request for the charts.
          if (e.target.closest('input, button, form')) return;
          attempt(() => showContext(id));
        },
      },
      h('td', {}, `#${id}`),
      h('td', { 'data-testid': 'alarm-raised' }, when(a.raised_unix_ms), Number.isFinite(a.experiment_id) ? h('div', { class: 'muted' }, `exp #${a.experiment_id}`) : null),
      h('td', { 'data-testid': 'alarm-detector' }, String(a.detector ?? '–')),
      h(
        'td',
        {},
        kindText(a.kind),
        diagnosis(a),
        a.shelved ? h('div', { class: 'muted', title: 'raised while shelved: no webhooks' }, 'shelved') : null,
      ),
      h('td', {}, sideText(a.side)),
      h('td', { class: open ? 'alarm-state-open' : '' }, stateText(a)),
      h('td', { class: 'num' }, fmt(a.peak_abs_r, 4)),
      h('td', { class: 'ack' }, a.acknowledged ? ackInfo(a) : ackForm(a)),
    );
    return tr;
  }

  /** The diagnosis under the kind: pending for the first 1.5 s of a residual alarm. */
  function diagnosis(a) {
    const text = diagnosisText(a.diagnosis);
    if (text) return h('div', { class: 'diagnosis', 'data-testid': 'alarm-diagnosis' }, text);
    if (a.kind === 'residual' && a.diagnosis == null) return h('div', { class: 'muted', 'data-testid': 'alarm-diagnosis-pending' }, 'diagnosis pending');
    return null;
  }

  function ackInfo(a) {
    return h(
      'div',
      { 'data-testid': 'alarm-ack-info' },
      h('span', {}, `✓ ${a.acknowledged_by ?? '?'}, ${when(a.acknowledged_unix_ms)}`),
      a.comment ? h('div', { class: 'comment', 'data-testid': 'alarm-ack-text' }, a.comment) : null,
    );
  }

  function ackForm(a) {
    const id = a.id;
    const comment = h('input', {
      type: 'text',
      maxlength: 1000,
      placeholder: 'comment (optional)',
      'aria-label': `comment on alarm #${id}`,
      'data-testid': 'alarm-ack-comment',
      oninput: () => drafts.set(id, comment.value),
    });
    comment.value = drafts.get(id) ?? '';
    const error = h('div', { class: 'form-error', 'data-testid': 'alarm-ack-error', role: 'alert', hidden: true });
    const button = h('button', { type: 'submit', 'data-testid': 'alarm-ack-button' }, 'Acknowledge');
    return h(
      'form',
      {
        class: 'ack-form',
        onsubmit: async (e) => {
          e.preventDefault();
          button.disabled = true;
          error.hidden = true;
          try {
            await acknowledge(id, comment.value);
          } catch (err) {
            setText(error, errorText(err));
            error.hidden = false;
            if (err && err.field === 'by') byInput.focus();
            // 409: someone else was first. The list is asked again and shows their
            // acknowledgement (the row, and this message with it, is redrawn): the
            // notice area keeps the message.
            if (err && err.status === 409) {
              notify(errorText(err), 'info');
              changed();
            }
          } finally {
            button.disabled = false;
          }
        },
      },
      comment,
      button,
      error,
    );
  }

  async function acknowledge(id, text) {
    const by = byInput.value.trim();
    const body = { by };
    if (text.trim()) body.comment = text.trim();
    await api('POST', `/api/alarms/${id}/ack`, body);
    rememberName(by);
    drafts.delete(id);
    onChanged();
    // The answer is this row's new record, but the filter or the page may no longer
    // hold it: the list is asked again, as after any frame.
    await refresh();
  }

  async function showContext(id) {
    const a = await api('GET', `/api/alarms/${id}`);
    if (!a || !a.context || !Number.isFinite(a.context.from_unix_ms) || !Number.isFinite(a.context.to_unix_ms)) {
      throw new Error(`alarm #${id}: the daemon gave no context range`);
    }
    onContext(a); // first: entering the look-back deselects whatever was shown
    selected = id;
    for (const tr of $('alarm-rows').children) tr.classList.toggle('selected', Number(tr.dataset.alarmId) === id);
  }

  /** The header's count of unacknowledged episodes, from the daemon's status. */
  function noteStatus(s) {
    const n = s && s.alarm_log && s.alarm_log.unacknowledged;
    const el = $('unack-count');
    setText(el, Number.isFinite(n) ? n : '–');
    el.classList.toggle('attention', Number.isFinite(n) && n > 0);
  }

  filter.addEventListener('change', () => {
    offset = 0;
    attempt(refresh);
  });
  $('alarm-newer').addEventListener('click', () => {
    offset = Math.max(0, offset - PAGE);
    attempt(refresh);
  });
  $('alarm-older').addEventListener('click', () => {
    if (offset + PAGE < total) offset += PAGE;
    attempt(refresh);
  });
  byInput.addEventListener('change', () => rememberName(byInput.value.trim()));
  // Every unacknowledged episode at once (POST /api/alarms/ack): the morning after a
  // noisy night, one name for what the header counts.
  const ackAll = $('alarm-ack-all');
  ackAll.addEventListener('click', async () => {
    ackAll.disabled = true;
    try {
      const by = byInput.value.trim();
      const done = await api('POST', '/api/alarms/ack', { by });
      rememberName(by);
      const n = done && Array.isArray(done.acknowledged) ? done.acknowledged.length : 0;
      notify(`${n} alarm${n === 1 ? '' : 's'} acknowledged as ${by}`, 'info');
      onChanged();
      await refresh();
    } catch (err) {
      notify(errorText(err));
      if (err && err.field === 'by') byInput.focus();
    } finally {
      ackAll.disabled = false;
    }
  });

  return {
    refresh,
    changed,
    noteStatus,
    /** The charts went back to live (or elsewhere): no row is shown any more. */
    deselect() {
      selected = null;
      for (const tr of $('alarm-rows').children) tr.classList.remove('selected');
    },
  };
}
