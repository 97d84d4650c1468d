// Shelving (Phoebus's term): for a while, alarms are still detected, logged and
// streamed but send no webhooks: a known-noisy bench during maintenance does not
// page anyone. POST /api/shelve starts (or replaces) it for a chosen duration with
// who and why, DELETE /api/shelve ends it early; it also ends by itself. What is in
// force comes from the daemon only (hello, `shelving` frames, the polled status),
// never from this page's own clock, so every page shows the same shelving.
import { api, errorText } from './api.js';
import { $, setText, when, recallName, rememberName } from './dom.js';

export function initShelve() {
  const form = $('shelve-form');
  const by = $('shelve-by');
  const reason = $('shelve-reason');
  const duration = $('shelve-duration');
  const error = $('shelve-error');
  const submit = $('shelve-submit');
  const unshelve = $('unshelve-button');
  by.value = recallName();
  let current = null;

  /** The shelving in force (a Shelving, or null), from anywhere the daemon says it. */
  function show(s) {
    const valid = s && typeof s === 'object' && Number.isFinite(s.until_unix_ms);
    current = valid ? s : null;
    const status = $('shelve-status');
    status.dataset.shelved = String(!!current);
    setText(
      $('shelve-text'),
      current ? `Shelved until ${when(current.until_unix_ms)} by ${current.by ?? '?'}: ${current.reason ?? ''}` : 'Not shelved: alarms send their webhooks.',
    );
    unshelve.hidden = !current;
    submit.textContent = current ? 'Replace shelving' : 'Shelve alarms';
    $('shelved-pill').hidden = !current;
    document.body.classList.toggle('shelved', !!current);
  }

  function fail(e) {
    setText(error, errorText(e));
    error.hidden = false;
  }

  form.addEventListener('submit', async (e) => {
    e.preventDefault();
    error.hidden = true;
    submit.disabled = true;
    try {
      const name = by.value.trim();
      const s = await api('POST', '/api/shelve', { for_s: Number(duration.value), by: name, reason: reason.value.trim() });
      rememberName(name);
      show(s);
    } catch (err) {
      fail(err);
    } finally {
      submit.disabled = false;
    }
  });

  unshelve.addEventListener('click', async () => {
    error.hidden = true;
    unshelve.disabled = true;
    try {
      await api('DELETE', '/api/shelve');
      show(null);
    } catch (err) {
      // 404: it had already ended (expired, or someone else unshelved it).
      if (err && err.status === 404) show(null);
      else fail(err);
    } finally {
      unshelve.disabled = false;
    }
  });

  return { show, current: () => current };
}
