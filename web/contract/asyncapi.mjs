// The WebSocket contract, checked from outside the daemon:
//
//   node contract/asyncapi.mjs DOCUMENT.json [FRAMES.jsonl]
//
// 1. DOCUMENT (what GET /api/asyncapi.json served) is parsed and validated by the
//    official AsyncAPI parser (@asyncapi/parser): any diagnostic of severity
//    "error" fails.
// 2. Each line of FRAMES (a frame as the daemon sent it) is validated with Ajv
//    against the payload schema of the message whose `type` it carries: a frame of
//    a type the document lacks, or with a field its schema does not list, fails.
// 3. Each frame is handed to the dashboard's own parser (src/stream.js) with every
//    property read recorded: a read of a field the frame's schema does not have
//    fails (the page would be reading something the daemon never sends).
//
// Prints one line per failure and a summary; exits 1 on any failure. Run by
// crates/server/tests/asyncapi.rs.
import { readFileSync } from 'node:fs';
import { Parser } from '@asyncapi/parser';
import Ajv from 'ajv';

const [docPath, framesPath] = process.argv.slice(2);
if (!docPath) {
  console.error('usage: node contract/asyncapi.mjs DOCUMENT.json [FRAMES.jsonl]');
  process.exit(2);
}
const text = readFileSync(docPath, 'utf8');
const failures = [];

// --- 1. the document --------------------------------------------------------
const { document, diagnostics } = await new Parser().parse(text);
const severity = ['error', 'warning', 'info', 'hint'];
for (const d of diagnostics) {
  const line = `${severity[d.severity] ?? d.severity} ${d.code} at ${d.path.join('.')}: ${d.message}`;
  if (d.severity === 0) failures.push(`document: ${line}`);
  else console.log(`document: ${line}`);
}
if (!document) failures.push('document: the parser returned no document');
if (document && document.version() !== '3.0.0') failures.push(`document: AsyncAPI ${document.version()}, not 3.0.0`);

// The payload schema of each message, by the `type` constant it requires: from
// the parsed document, so frames are checked against what the parser read.
const schemas = new Map();
if (document) {
  for (const m of document.allMessages()) {
    const payload = m.payload()?.json();
    const kind = payload?.properties?.type?.const;
    if (typeof kind !== 'string') failures.push(`document: message ${m.id()} has no "type" constant`);
    else schemas.set(kind, stripParserKeys(payload));
  }
}

/** The schema without the `x-parser-*` annotations the parser adds to it. */
function stripParserKeys(s) {
  if (Array.isArray(s)) return s.map(stripParserKeys);
  if (!s || typeof s !== 'object') return s;
  return Object.fromEntries(Object.entries(s).filter(([k]) => !k.startsWith('x-parser-')).map(([k, v]) => [k, stripParserKeys(v)]));
}

// --- 2. the frames ------------------------------------------------------------
const frames = framesPath
  ? readFileSync(framesPath, 'utf8')
      .split('\n')
      .filter((l) => l.length > 0)
  : [];
// Strict: a keyword Ajv does not know (a typo in the document) is an error too.
const ajv = new Ajv({ allErrors: true, strict: true, strictTypes: false });
const validators = new Map([...schemas].map(([k, s]) => [k, ajv.compile(s)]));
const seen = new Map();
for (const [i, line] of frames.entries()) {
  const f = JSON.parse(line);
  seen.set(f.type, (seen.get(f.type) ?? 0) + 1);
  const validate = validators.get(f.type);
  if (!validate) {
    failures.push(`frame ${i}: type ${JSON.stringify(f.type)} is not in the document`);
    continue;
  }
  if (!validate(f)) {
    for (const e of validate.errors) failures.push(`frame ${i} (${f.type}): ${e.instancePath || '/'} ${e.message} ${JSON.stringify(e.params)}: ${line.slice(0, 300)}`);
  }
}

// --- 3. what stream.js reads ------------------------------------------------
if (frames.length > 0) {
  const { Stream } = await import('../src/stream.js');
  const unknown = new Set();
  /** `value` with every read of a property recorded against `schema`. */
  const watched = (value, schema, path) => {
    if (!value || typeof value !== 'object') return value;
    if (Array.isArray(value)) {
      return new Proxy(value, {
        get(target, key, receiver) {
          const v = Reflect.get(target, key, receiver);
          return typeof key === 'string' && /^[0-9]+$/.test(key) ? watched(v, schema?.items, `${path}[]`) : v;
        },
      });
    }
    return new Proxy(value, {
      get(target, key, receiver) {
        if (typeof key === 'string') {
          const sub = schema?.properties?.[key];
          if (!sub) unknown.add(`${path}.${key}`);
          return watched(Reflect.get(target, key, receiver), sub, `${path}.${key}`);
        }
        return Reflect.get(target, key, receiver);
      },
    });
  };
  const parse = JSON.parse;
  const stream = new Stream({});
  try {
    JSON.parse = (t) => {
      const f = parse(t);
      return watched(f, schemas.get(f.type), f.type);
    };
    for (const line of frames) stream.onMessage(line);
  } finally {
    JSON.parse = parse;
  }
  for (const u of unknown) failures.push(`stream.js reads ${u}, which the document does not have`);
  if (stream.malformed > 0) failures.push(`stream.js counted ${stream.malformed} of the frames as malformed`);
}

for (const f of failures) console.log(`FAIL ${f}`);
console.log(
  `${failures.length} failures; ${schemas.size} messages in the document; ${frames.length} frames checked: ${[...seen]
    .map(([k, n]) => `${k} ${n}`)
    .join(', ')}`,
);
process.exit(failures.length ? 1 : 0);
