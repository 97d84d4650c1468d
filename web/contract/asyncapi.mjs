// The WebSocket's and the lab bus's contracts, checked from outside the daemon:
//
//   node contract/asyncapi.mjs [--every] DOCUMENT.json [FRAMES.jsonl]
//   node contract/asyncapi.mjs --bus [--every] DOCUMENT.json [MESSAGES.jsonl]
//
// 1. DOCUMENT (what GET /api/asyncapi.json, or with --bus GET
//    /api/asyncapi-bus.json, served) is parsed and validated by the official
//    AsyncAPI parser (@asyncapi/parser): any diagnostic of severity "error" fails.
// 2. Each line of FRAMES (a frame as the daemon sent it) is validated with Ajv
//    against the payload schema of the message whose `type` it carries: a frame of
//    a type the document lacks, or with a field its schema does not list, fails.
//    With --bus each line is a message as a NATS client received it, `{"subject",
//    "headers", "data"}` (and `"reply"`, a request's reply subject): its data is
//    checked so, its headers against the message's headers schema (none when it
//    has none), and its subject against the address of a channel that carries the
//    message (a parameter is one token). A message without a `type` (a command's
//    request or reply) is told by where it went instead: a request is a message
//    without a type of a channel whose address its subject takes; a reply is a
//    line whose subject is the `reply` of another line, and is checked against
//    that request's operation's reply messages (its channel's address may be null:
//    the requester's inbox, known only at run time).
//    With --every, each message of the document must be among the lines too.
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
const flags = new Set(args.filter((a) => a.startsWith('--')));
const bus = flags.delete('--bus');
const every = flags.delete('--every');
const [docPath, framesPath] = args.filter((a) => !a.startsWith('--'));
if (!docPath || flags.size > 0) {
  console.error('usage: node contract/asyncapi.mjs [--bus] [--every] DOCUMENT.json [FRAMES.jsonl]');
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

// The payload schema of each message, by its id (its key in the document), its
// headers schema, and the id of each `type` constant a payload requires: from the
// parsed document, so frames are checked against what the parser read. Only the
// bus has messages without a type (a command's request and reply).
const schemas = new Map();
const headerSchemas = new Map();
const byType = new Map();
const untyped = new Set();
if (document) {
  for (const m of document.allMessages()) {
    const payload = m.payload()?.json();
    const kind = payload?.properties?.type?.const;
    if (typeof kind === 'string') byType.set(kind, m.id());
    else if (bus) untyped.add(m.id());
    else failures.push(`document: message ${m.id()} has no "type" constant`);
    schemas.set(m.id(), stripParserKeys(payload));
    const headers = m.headers()?.json();
    if (headers) headerSchemas.set(m.id(), stripParserKeys(headers));
  }
}

// The addresses a message may be sent to, by its id: those of the channels that
// carry it, each parameter one subject token (none for a channel whose address is
// null: a reply's, known only at run time).
const addresses = new Map();
if (document) {
  for (const c of document.channels()) {
    const address = c.address();
    const pattern = (address ?? '').split(/(\{[^}]+\})/).map((part) => (/^\{[^}]+\}$/.test(part) ? '[^.]+' : part.replace(/[.*+?^${}()|[\]\\]/g, '\\$&')));
    const re = address == null ? null : new RegExp(`^${pattern.join('')}$`);
    for (const m of c.messages()) {
      if (!addresses.has(m.id())) addresses.set(m.id(), []);
      addresses.get(m.id()).push({ address, re });
    }
  }
}

// The reply messages of each message an operation receives with a reply.
const replies = new Map();
if (document) {
  for (const op of document.operations()) {
    const reply = op.reply();
    if (!reply) continue;
    const answers = reply.messages().length > 0 ? reply.messages().all() : (reply.channel()?.messages().all() ?? []);
    for (const m of op.messages()) replies.set(m.id(), [...(replies.get(m.id()) ?? []), ...answers.map((a) => a.id())]);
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
/** Of the messages `ids`, the one whose payload `f` is: the only one, else the
 * first that validates (the first when none does, to report against). */
const pick = (ids, f) => (ids.length === 1 ? ids[0] : (ids.find((id) => validators.get(id)(f)) ?? ids[0]));
const envelopes = frames.map((line) => JSON.parse(line));
// Each line's subject that another line named as its reply subject: a reply, to
// that request.
const requestOf = new Map();
if (bus) {
  for (const [i, e] of envelopes.entries()) if (typeof e?.reply === 'string') requestOf.set(e.reply, i);
}
const isReply = (i) => bus && requestOf.has(envelopes[i]?.subject) && requestOf.get(envelopes[i].subject) !== i;
// The message each line was checked against, by the line's index: requests
// before their replies.
const matched = new Map();
const order = [...envelopes.keys()].sort((a, b) => isReply(a) - isReply(b));
for (const i of order) {
  const envelope = envelopes[i];
  const line = frames[i];
  const f = bus ? envelope.data : envelope;
  const typed = typeof f?.type === 'string';
  let what = `${bus ? 'message' : 'frame'} ${i} (${typed ? f.type : envelope?.subject})`;
  let id;
  if (isReply(i)) {
    const request = requestOf.get(envelope.subject);
    const asked = matched.get(request);
    const answers = replies.get(asked) ?? [];
    if (answers.length === 0) {
      failures.push(`${what}: a reply to message ${request} (${asked ?? 'not in the document'}), which is answered by no operation's reply`);
      continue;
    }
    id = pick(answers, f);
  } else if (typed || !bus) {
    id = byType.get(f?.type);
    if (!id) {
      failures.push(`${what}: type ${JSON.stringify(f?.type)} is not in the document`);
      continue;
    }
  } else {
    const here = [...untyped].filter((u) => (addresses.get(u) ?? []).some(({ re }) => re?.test(envelope.subject)));
    if (here.length === 0) {
      failures.push(`${what}: no type, and no message without one has a channel whose address its subject takes`);
      continue;
    }
    id = pick(here, f);
  }
  what = `${bus ? 'message' : 'frame'} ${i} (${id})`;
  matched.set(i, id);
  seen.set(id, (seen.get(id) ?? 0) + 1);
  check(validators.get(id), f, what, line);
  if (!bus) continue;
  const places = addresses.get(id) ?? [];
  // A reply goes where its request said; a channel's null address takes that.
  if (!places.some(({ re }) => (re ? re.test(envelope.subject) : isReply(i)))) {
    failures.push(`${what}: subject ${JSON.stringify(envelope.subject)} is none of its channels' addresses (${places.map((p) => p.address).join(', ')})`);
  }
  const headers = envelope.headers ?? null;
  const validateHeaders = headerValidators.get(id);
  if (validateHeaders) check(validateHeaders, headers ?? {}, `${what} headers`, JSON.stringify(headers));
  else if (headers && Object.keys(headers).length > 0) failures.push(`${what}: headers ${JSON.stringify(headers)}, and the document gives it none`);
}
if (every) {
  for (const id of schemas.keys()) if (!seen.has(id)) failures.push(`message ${id} of the document is in none of the lines`);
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
      return watched(f, schemas.get(byType.get(f.type)), f.type);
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
