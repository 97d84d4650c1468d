// The WebSocket's and the lab bus's contracts, checked from outside the daemon:
//
//   node contract/asyncapi.mjs DOCUMENT.json [FRAMES.jsonl]
//   node contract/asyncapi.mjs --bus DOCUMENT.json [MESSAGES.jsonl]
//
// 1. DOCUMENT (what GET /api/asyncapi.json, or with --bus GET
//    /api/asyncapi-bus.json, served) is parsed and validated by the official
//    AsyncAPI parser (@asyncapi/parser): any diagnostic of severity "error" fails.
// 2. Each line of FRAMES (a frame as the daemon sent it) is validated with Ajv
//    against the payload schema of the message whose `type` it carries: a frame of
//    a type the document lacks, or with a field its schema does not list, fails.
//    With --bus each line is a message as a NATS client received it, `{"subject",
//    "headers", "data"}`: its data is checked so, its headers against the
//    message's headers schema (none when it has none), and its subject against the
//    address of a channel that carries the message (a parameter is one token).
// 3. Each frame is handed to the dashboard's own parser (src/stream.js) with every
//    property read recorded: a read of a field the frame's schema does not have
//    fails (the page would be reading something the daemon never sends). Not with
//    --bus: the dashboard does not read the bus.
//
// Prints one line per failure and a summary; exits 1 on any failure. Run by
// crates/server/tests/asyncapi.rs and crates/server/tests/asyncapi_bus.rs.
import { readFileSync } from 'node:fs';
import { Parser } from '@asyncapi/parser';
import Ajv from 'ajv';
import addFormats from 'ajv-formats';

const args = process.argv.slice(2);
const bus = args[0] === '--bus';
const [docPath, framesPath] = bus ? args.slice(1) : args;
if (!docPath) {
  console.error('usage: node contract/asyncapi.mjs [--bus] DOCUMENT.json [FRAMES.jsonl]');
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

// The payload schema of each message, by the `type` constant it requires, and its
// headers schema: from the parsed document, so frames are checked against what
// the parser read.
const schemas = new Map();
const headerSchemas = new Map();
if (document) {
  for (const m of document.allMessages()) {
    const payload = m.payload()?.json();
    const kind = payload?.properties?.type?.const;
    if (typeof kind !== 'string') failures.push(`document: message ${m.id()} has no "type" constant`);
    else {
      schemas.set(kind, stripParserKeys(payload));
      const headers = m.headers()?.json();
      if (headers) headerSchemas.set(kind, stripParserKeys(headers));
    }
  }
}

// The addresses a message may be sent to, by its type: those of the channels that
// carry it, each parameter one subject token.
const addresses = new Map();
if (document) {
  for (const c of document.channels()) {
    const address = c.address() ?? '';
    const pattern = address.split(/(\{[^}]+\})/).map((part) => (/^\{[^}]+\}$/.test(part) ? '[^.]+' : part.replace(/[.*+?^${}()|[\]\\]/g, '\\$&')));
    const re = new RegExp(`^${pattern.join('')}$`);
    for (const m of c.messages()) {
      const kind = m.payload()?.json()?.properties?.type?.const;
      if (!addresses.has(kind)) addresses.set(kind, []);
      addresses.get(kind).push({ address, re });
    }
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
// Formats (an event's date-time timestamp) are checked, not ignored.
const ajv = new Ajv({ allErrors: true, strict: true, strictTypes: false });
addFormats(ajv);
const validators = new Map([...schemas].map(([k, s]) => [k, ajv.compile(s)]));
const headerValidators = new Map([...headerSchemas].map(([k, s]) => [k, ajv.compile(s)]));
const seen = new Map();
/** Pushes a failure per error of `validate` on `value`. */
const check = (validate, value, what, line) => {
  if (!validate(value)) {
    for (const e of validate.errors) failures.push(`${what}: ${e.instancePath || '/'} ${e.message} ${JSON.stringify(e.params)}: ${line.slice(0, 300)}`);
  }
};
for (const [i, line] of frames.entries()) {
  const envelope = JSON.parse(line);
  const f = bus ? envelope.data : envelope;
  seen.set(f?.type, (seen.get(f?.type) ?? 0) + 1);
  const what = `${bus ? 'message' : 'frame'} ${i} (${f?.type})`;
  const validate = validators.get(f?.type);
  if (!validate) {
    failures.push(`${what}: type ${JSON.stringify(f?.type)} is not in the document`);
    continue;
  }
  check(validate, f, what, line);
  if (!bus) continue;
  const places = addresses.get(f.type) ?? [];
  if (!places.some(({ re }) => re.test(envelope.subject))) {
    failures.push(`${what}: subject ${JSON.stringify(envelope.subject)} is none of its channels' addresses (${places.map((p) => p.address).join(', ')})`);
  }
  const headers = envelope.headers ?? null;
  const validateHeaders = headerValidators.get(f.type);
  if (validateHeaders) check(validateHeaders, headers ?? {}, `${what} headers`, JSON.stringify(headers));
  else if (headers && Object.keys(headers).length > 0) failures.push(`${what}: headers ${JSON.stringify(headers)}, and the document gives it none`);
}

// --- 3. what stream.js reads ------------------------------------------------
if (frames.length > 0 && !bus) {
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
  `${failures.length} failures; ${schemas.size} messages in the document; ${frames.length} ${bus ? 'messages' : 'frames'} checked: ${[...seen]
    .map(([k, n]) => `${k} ${n}`)
    .join(', ')}`,
);
process.exit(failures.length ? 1 : 0);
