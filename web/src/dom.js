// Tiny DOM helpers: enough to build rows and lists without a framework.

/** The element with this data-testid (the tests and the code share one naming). */
export function $(testid, root = document) {
  return root.querySelector(`[data-testid="${testid}"]`);
}

/** h('td', {class: 'x', 'data-testid': 'y'}, 'text', child) */
export function h(tag, attrs = {}, ...children) {
  const el = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) {
    if (v === undefined || v === null || v === false) continue;
    if (k.startsWith('on') && typeof v === 'function') el.addEventListener(k.slice(2), v);
    else if (k === 'class') el.className = v;
    else if (v === true) el.setAttribute(k, '');
    else el.setAttribute(k, String(v));
  }
  for (const c of children.flat()) {
    if (c === undefined || c === null || c === false) continue;
    el.append(c instanceof Node ? c : String(c));
  }
  return el;
}

/** Sets textContent only when it changed (status refreshes touch many cells). */
export function setText(el, text) {
  const s = String(text);
  if (el && el.textContent !== s) el.textContent = s;
}

/** A number for display: '–' for null/NaN, else fixed decimals. */
export function fmt(v, digits = 3) {
  return typeof v === 'number' && Number.isFinite(v) ? v.toFixed(digits) : '–';
}

/**
 * An alarm's diagnosis as an operator reads it: "incipient on the sensor, 0.120
 * rad/s per s, from 0.010 s before the raise (confidence 1.00)". '' when there is
 * none (not made yet, or a measurement-invalid alarm).
 */
export function diagnosisText(d) {
  if (!d || typeof d !== 'object' || typeof d.kind !== 'string') return '';
  if (d.kind === 'unknown') return 'unknown: nothing explains it much better than noise';
  const target = d.target === 'sensor' ? 'the sensor' : d.target === 'actuator' ? 'the actuator' : 'sensor or actuator (ambiguous)';
  const unit = d.target === 'actuator' ? 'V' : 'rad/s';
  const size = Number.isFinite(d.magnitude)
    ? `, ${fmt(d.magnitude, 3)} ${unit}`
    : Number.isFinite(d.slope_per_s)
      ? `, ${fmt(d.slope_per_s, 3)} ${unit} per s`
      : '';
  const onset = Number.isFinite(d.onset_before_raise_s) ? `, from ${fmt(d.onset_before_raise_s, 3)} s before the raise` : '';
  const conf = Number.isFinite(d.confidence) ? ` (confidence ${fmt(d.confidence, 2)})` : '';
  return `${d.kind} on ${target}${size}${onset}${conf}`;
}

/** Wall-clock time of a unix_ms, HH:MM:SS.mmm in local time. */
export function clock(ms) {
  if (typeof ms !== 'number' || !Number.isFinite(ms)) return '–';
  const d = new Date(ms);
  const p = (n, w = 2) => String(n).padStart(w, '0');
  return `${p(d.getHours())}:${p(d.getMinutes())}:${p(d.getSeconds())}.${p(d.getMilliseconds(), 3)}`;
}

/** A date and time for lists (history rows, shelving): "Dec 20, 14:05:30" in local time. */
export function when(ms) {
  if (typeof ms !== 'number' || !Number.isFinite(ms)) return '–';
  const d = new Date(ms);
  return d.toLocaleString(undefined, { month: 'short', day: 'numeric', hour: '2-digit', minute: '2-digit', second: '2-digit' });
}

// The operator's name for acknowledgements and shelving, kept across visits (unlike
// the token, it is no secret): a lab PC is mostly one person's at a time.
const NAME_KEY = 'motorlab.by';

export function recallName() {
  try {
    return localStorage.getItem(NAME_KEY) ?? '';
  } catch {
    return ''; // storage disabled
  }
}

/** Keeps the name, and fills it into the page's other name fields left empty. */
export function rememberName(name) {
  if (!name) return;
  try {
    localStorage.setItem(NAME_KEY, name);
  } catch {
    /* storage disabled */
  }
  for (const el of document.querySelectorAll('input.operator-name')) if (!el.value) el.value = name;
}
