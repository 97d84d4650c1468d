// Thresholds: the residual band in force, editing it (PUT /api/residual), and the
// paper's calibration (fault-free runs → a proposed band, applied only on request).
import { api, attempt, notify } from './api.js';
import { $, setText, fmt } from './dom.js';

const CALIB_POLL_MS = 1000;

export function initThresholds({ onBand }) {
  let current = null;
  let editing = false; // the user is typing: refreshes must not overwrite the inputs
  let calibId = null;
  let calibTimer = null;

  const inputs = {
    lower: $('band-input-lower'),
    upper: $('band-input-upper'),
    raise_after: $('band-input-raise'),
    clear_after: $('band-input-clear'),
    arm_after_s: $('band-input-arm'),
  };
  const form = $('band-form');
  form.addEventListener('focusin', () => (editing = true));
  form.addEventListener('focusout', () => (editing = false));

  /** A band from anywhere (hello, GET /api/residual, a PUT's answer). */
  function show(r) {
    if (!r || !Number.isFinite(r.lower) || !Number.isFinite(r.upper)) return;
    const changed = !current || current.lower !== r.lower || current.upper !== r.upper;
    current = { ...current, ...r };
    setText($('band-lower'), fmt(r.lower, 4));
    setText($('band-upper'), fmt(r.upper, 4));
    if (!editing) {
      for (const [k, el] of Object.entries(inputs)) {
        if (current[k] !== undefined && current[k] !== null) el.value = String(current[k]);
      }
    }
    if (changed) onBand({ lower: r.lower, upper: r.upper });
  }

  async function refresh() {
    show(await api('GET', '/api/residual'));
  }

  form.addEventListener('submit', (e) => {
    e.preventDefault();
    const body = { lower: Number(inputs.lower.value), upper: Number(inputs.upper.value) };
    for (const k of ['raise_after', 'clear_after', 'arm_after_s']) {
      if (inputs[k].value.trim() !== '') body[k] = Number(inputs[k].value);
    }
    attempt(async () => {
      const r = await api('PUT', '/api/residual', body);
      editing = false;
      show(r && Number.isFinite(r.lower) ? r : body);
      notify(`band set to ${fmt(body.lower, 4)} … ${fmt(body.upper, 4)} rad/s`, 'info');
    });
  });

  // --- calibration -------------------------------------------------------------
  const state = $('calib-state');
  const proposalBox = $('calib-proposal');

  $('calib-form').addEventListener('submit', (e) => {
    e.preventDefault();
    const body = {};
    const runs = $('calib-runs').value.trim();
    const dur = $('calib-duration').value.trim();
    if (runs) body.runs = Number(runs);
    if (dur) body.duration_s = Number(dur);
    attempt(async () => {
      const c = await api('POST', '/api/calibrations', body);
      calibId = c.id;
      proposalBox.hidden = true;
      setText(state, `calibration ${c.id}: ${c.state}, experiments ${(c.experiments || []).map((x) => `#${x}`).join(' ')}`);
      poll();
    });
  });

  function poll() {
    clearTimeout(calibTimer);
    calibTimer = setTimeout(async () => {
      if (calibId === null) return;
      let c;
      try {
        c = await api('GET', `/api/calibrations/${calibId}`);
      } catch (err) {
        setText(state, `calibration ${calibId}: ${err.message}`);
        poll(); // the daemon may be restarting; keep asking
        return;
      }
      const runs = Array.isArray(c.experiments) ? ` (experiments ${c.experiments.map((x) => `#${x}`).join(' ')})` : '';
      setText(state, `calibration ${c.id}: ${c.state}${runs}${c.message ? ` — ${c.message}` : ''}`);
      if (c.state === 'running') {
        poll();
        return;
      }
      const p = c.proposal;
      if (c.state === 'finished' && p) {
        setText(
          $('calib-proposal-text'),
          `proposed band ${fmt(p.lower, 4)} … ${fmt(p.upper, 4)} rad/s (residual ${fmt(p.residual_min, 4)} … ${fmt(p.residual_max, 4)}, margin ${fmt(p.margin_rad_s, 4)}, ${p.samples} samples)`,
        );
        proposalBox.hidden = false;
      } else if (c.state === 'failed') {
        notify(`calibration ${c.id} failed${c.message ? `: ${c.message}` : ''}`);
      }
    }, CALIB_POLL_MS);
  }

  $('calib-apply').addEventListener('click', () => {
    if (calibId === null) return;
    attempt(async () => {
      await api('POST', `/api/calibrations/${calibId}/apply`);
      proposalBox.hidden = true;
      setText(state, `calibration ${calibId}: applied`);
      await refresh();
      notify('calibrated band applied', 'info');
    });
  });

  return { show, refresh };
}
