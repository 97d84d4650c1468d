// REST client of the daemon: JSON in and out, its error shape turned into messages
// for the notice area, and the bearer token asked for on a 401 and kept for the tab.
import { $, h } from './dom.js';

const TOKEN_KEY = 'motorlab.token';

/** A failed request; `message` is the daemon's own message, fit for the user. */
export class ApiError extends Error {
  constructor(status, body) {
    super(body && typeof body.message === 'string' ? body.message : `HTTP ${status}`);
    this.status = status;
    this.code = body && body.error;
    this.field = body && body.field;
  }
}

/** An error for the form it belongs to, naming the field the daemon refused. */
export function errorText(e) {
  const msg = e instanceof Error ? e.message : String(e);
  return e && e.field && !msg.includes(e.field) ? `${e.field}: ${msg}` : msg;
}

function readToken() {
  try {
    return sessionStorage.getItem(TOKEN_KEY);
  } catch {
    return null; // storage disabled: ask each time
  }
}

function writeToken(t) {
  try {
    if (t) sessionStorage.setItem(TOKEN_KEY, t);
    else sessionStorage.removeItem(TOKEN_KEY);
  } catch {
    /* storage disabled */
  }
}

// One pending question at a time; concurrent 401s share the answer.
let asking = null;

/** Shows the in-page token form (no window.prompt: tests and kiosks can fill it). */
function askToken(reason) {
  if (asking) return asking;
  const form = $('token-form');
  const input = $('token-input');
  $('token-reason').textContent = reason;
  form.hidden = false;
  input.value = '';
  input.focus();
  asking = new Promise((resolve) => {
    const done = (value) => {
      form.hidden = true;
      form.removeEventListener('submit', onSubmit);
      $('token-cancel').removeEventListener('click', onCancel);
      asking = null;
      resolve(value);
    };
    const onSubmit = (e) => {
      e.preventDefault();
      done(input.value.trim() || null);
    };
    const onCancel = () => done(null);
    form.addEventListener('submit', onSubmit);
    $('token-cancel').addEventListener('click', onCancel);
  });
  return asking;
}

/**
 * One request. Resolves with the parsed JSON (null for 204), rejects with ApiError.
 * A mutating request answered 401 asks for the token and is sent again with it.
 * `opts.signal` (an AbortController's) cancels it: it then rejects with the
 * browser's AbortError, not an ApiError, so a superseded request is not reported.
 */
export async function api(method, path, body, opts = {}) {
  for (let attempt = 0; ; attempt++) {
    const headers = { Accept: 'application/json' };
    if (body !== undefined) headers['Content-Type'] = 'application/json';
    const token = readToken();
    if (token && method !== 'GET') headers.Authorization = `Bearer ${token}`;
    let res;
    try {
      res = await fetch(path, {
        method,
        headers,
        body: body === undefined ? undefined : JSON.stringify(body),
        cache: 'no-store',
        signal: opts.signal,
      });
    } catch (e) {
      if (e && e.name === 'AbortError') throw e;
      throw new ApiError(0, { error: 'network', message: `the daemon does not answer (${method} ${path})` });
    }
    if (res.status === 401 && method !== 'GET' && attempt < 3) {
      if (token) writeToken(null);
      const t = await askToken(token ? 'The token was refused; enter it again' : 'This daemon needs a token');
      if (!t) throw new ApiError(401, { error: 'unauthorized', message: 'no token given: nothing was changed' });
      writeToken(t);
      continue;
    }
    if (res.status === 204) return null;
    const text = await res.text(); // an abort while reading rejects here, as AbortError
    let data = null;
    try {
      data = text ? JSON.parse(text) : null;
    } catch {
      data = null;
    }
    if (!res.ok) {
      throw new ApiError(res.status, data && typeof data === 'object' ? data : { message: `HTTP ${res.status}: ${text.slice(0, 200) || res.statusText}` });
    }
    return data;
  }
}

// --- the notice area -------------------------------------------------------------

const MAX_NOTICES = 5;

/** Shows a message; errors stay until dismissed, information fades after 6 s. */
export function notify(message, kind = 'error') {
  const area = $('notice');
  const item = h(
    'div',
    { class: `notice notice-${kind}`, 'data-testid': 'notice-message', 'data-kind': kind, role: kind === 'error' ? 'alert' : 'status' },
    h('span', {}, kind === 'error' ? '✖ ' : 'ℹ ', message),
    h('button', { type: 'button', class: 'link', 'aria-label': 'dismiss', onclick: () => remove() }, '×'),
  );
  const remove = () => {
    item.remove();
    area.hidden = area.childElementCount === 0;
  };
  area.prepend(item);
  while (area.childElementCount > MAX_NOTICES) area.lastElementChild.remove();
  area.hidden = false;
  if (kind !== 'error') setTimeout(remove, 6000);
}

/** Runs an action, showing its failure in the notice area instead of throwing. */
export async function attempt(fn) {
  try {
    return await fn();
  } catch (e) {
    notify(e instanceof Error ? e.message : String(e));
    return undefined;
  }
}
