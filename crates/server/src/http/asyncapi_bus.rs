//! `GET /api/asyncapi-bus.json`: the lab bus ([`crate::bus`], `[nats]`) described
//! in AsyncAPI 3.0: the bench's events, status and samples on the lab's NATS
//! server, and the experiment command it takes (`[nats] commands = true`).
//!
//! Key decision: **a document of its own**, beside `/api/asyncapi.json`, not a
//! `nats` server and channels added to that one. AsyncAPI 3.0 could hold both
//! (two servers, each channel naming its server), but the two describe different
//! places with different readers: `/ws` is on this daemon's own HTTP address, which
//! the WebSocket document leaves to the client (no `servers`), and its reader is a
//! bench's dashboard; the bus is on the lab's server, shared by every bench, and
//! its reader is a lab view or tool that subscribes across benches (`*` for the
//! bench). Each document is then whole for its reader (a NATS code generator or
//! viewer is not handed a WebSocket channel, nor the dashboard a subject), while
//! the schemas are still written once: the event bodies are the webhooks'
//! (`schemas::webhook_events`), a full-rate samples message is the
//! WebSocket's frame (`schemas::samples_frame`), the status's alarms the
//! hello's raises in force, and the experiment command's request and reply are
//! `POST /api/experiments`' body and answers (`schemas::experiment_request`,
//! `schemas::experiment`, `schemas::error`), under the OpenAPI
//! document's own schema names.
//!
//! The command is the one operation the daemon receives: a NATS request (core
//! request-reply), so its reply is an AsyncAPI 3.0 `reply` whose channel has no
//! address (`null`: the requester's inbox, known only at run time). Its messages
//! carry no `type` (the request is REST's body as it is, the reply REST's status
//! and answer): the contract check tells them by their subject and by being the
//! answer to a request.
//!
//! As the WebSocket document: written by hand next to the types it describes
//! ([`crate::bus::messages`]), every object closed and its fields required, held
//! to the daemon by `crates/server/tests/asyncapi_bus.rs` (the official parser on
//! the document, each message a daemon put on a real nats-server checked against
//! its channel's address, its headers and its payload; so are a command's request
//! and its reply, a refused one's too). The subjects are this daemon's (`[nats]
//! subject_prefix`, `motorlab` without `[nats]`), with the bench a parameter; the
//! server's host is a variable whose default is this daemon's `[nats] url`.

use motorlab_config::nats::{NatsSection, Subject};
use serde_json::{Map, Value, json};

use super::asyncapi::message;
use super::schemas::{
    Limits, MSG_ID_PATTERN, all_required, band, error, event_body, experiment, experiment_request,
    fault, frame, mode, raises_in_force, samples_frame, webhook_events,
};

/// The data of `experiment.started`, which only the bus carries (the webhooks'
/// `experiment.finished` says all they need).
fn experiment_started_data() -> Value {
    all_required(json!({
        "id": {"type": "integer", "minimum": 1},
        "state": {"const": "running"},
        "duration_s": {"description": "How long its schedule runs (s).", "type": "number", "exclusiveMinimum": 0},
        "voltage_v": {"description": "The voltage it applies (V), before its actuator faults.", "type": "number"}
    }))
}

/// The headers of an event: its id and its type.
fn event_headers(name: &str) -> Value {
    all_required(json!({
        "Nats-Msg-Id": {"description": "The event's id: its webhooks' webhook-id, the same for every attempt. The stream stores a resend once within its duplicate window; a reader of both the stream and the webhooks dedupes on it.",
            "type": "string", "pattern": MSG_ID_PATTERN},
        "motorlab-event": {"description": "The event's type, as the body's type: to route on without parsing the body.", "const": name}
    }))
}

/// The headers of an experiment command: the daemon's token, as REST takes it.
fn command_headers() -> Value {
    all_required(json!({
        "Authorization": {"description": "Bearer and the daemon's [server] token (MOTORLAB_TOKEN), as REST's Authorization header (the scheme in any case): without it, or with another token, the reply is REST's 401 and nothing is queued.",
            "type": "string", "pattern": "^[Bb][Ee][Aa][Rr][Ee][Rr] .+$"}
    }))
}

/// The reply to an experiment command: the status and the JSON REST answers to
/// the same `POST /api/experiments` (`crate::bus::commands::Reply`).
fn command_reply() -> Value {
    let mut reply = all_required(json!({
        "status": {"description": "The HTTP status REST answers to the same POST /api/experiments, as /api/openapi.json lists them: 201 queued; 400 malformed JSON, 401 no token or another, 409 the loop has stopped, 413 too large, 422 an invalid schedule (field names the key), 507 the storage cannot be written. (The daemon sets the request's Host and Content-Type itself, and it has no Origin: never 421, 415 or 403.)",
            "type": "integer", "minimum": 100, "maximum": 599},
        "body": {"description": "The JSON REST answers: for 201 the experiment queued (Experiment), else the error (Error), the OpenAPI document's schemas."}
    }));
    reply["description"] =
        json!("What REST answered: the command ran through the daemon's own REST API.");
    reply["if"] = json!({"properties": {"status": {"const": 201}}, "required": ["status"]});
    reply["then"] = json!({"properties": {"body": {"$ref": "#/components/schemas/Experiment"}}});
    reply["else"] = json!({"properties": {"body": {"$ref": "#/components/schemas/Error"}}});
    reply
}

/// `<prefix>.<bench>.status`'s message, also the bench's value in the bucket
/// (`crate::bus::messages::BenchStatus`).
fn status() -> Value {
    let mut experiment = all_required(json!({
        "id": {"type": "integer", "minimum": 1},
        "phase": {"description": "resting: the motor coming to rest before it starts; running.", "enum": ["resting", "running"]}
    }));
    experiment["type"] = json!(["object", "null"]);
    experiment["description"] = json!("The experiment in progress; null when none is.");
    frame(
        "status",
        &[],
        json!({
            "bench": {"description": "The bench ([nats] bench): its subjects' second token, its key in the bucket.", "type": "string", "pattern": motorlab_config::nats::NAME_PATTERN},
            "unix_ms": {"description": "When this was sent (Unix ms). A viewer takes a bench as gone when no status came for a few interval_s.", "type": "number"},
            "interval_s": {"description": "Seconds between status messages ([nats] status_interval_s).", "type": "number", "minimum": motorlab_config::nats::STATUS_INTERVAL_S.0, "maximum": motorlab_config::nats::STATUS_INTERVAL_S.1},
            "version": {"description": "motorlab's version.", "type": "string"},
            "dashboard_url": {"description": "The bench's own dashboard; its REST API (/api/openapi.json) and WebSocket (/api/asyncapi.json) are there too.", "type": "string"},
            "mode": mode(),
            "loop": all_required(json!({
                "running": {"type": "boolean"},
                "stop": {"description": "Why it stopped, once it has; else null.", "type": ["string", "null"]},
                "period_s": {"type": "number", "exclusiveMinimum": 0},
                "ticks": {"description": "Ticks executed.", "type": "integer", "minimum": 0},
                "latency_p99_us": {"description": "The 99th percentile of its wake-up latency (µs).", "type": "number", "minimum": 0},
                "overruns": {"description": "Ticks that woke a period or more late.", "type": "integer", "minimum": 0},
                "missed_periods": {"description": "Sample instants skipped.", "type": "integer", "minimum": 0}
            })),
            "experiment": experiment,
            "queue": {"description": "The queued experiments' ids, in order.", "type": "array", "items": {"type": "integer", "minimum": 1}},
            "band": band(),
            "open_alarms": {"description": "The alarms raised now, latched episodes awaiting their acknowledgement included: their raise frames, without the type.", "type": "array", "items": raises_in_force()},
            "alarms_raised": {"description": "Alarms raised since the daemon started.", "type": "integer", "minimum": 0}
        }),
    )
}

/// `<prefix>.<bench>.samples`'s message with `samples = "decimated"`
/// (`crate::bus::messages::SamplesMinMax`).
fn samples_minmax() -> Value {
    // A bucket without a number (all its samples invalid) has null.
    let column = |description: &str| json!({"description": description, "type": "array", "items": {"type": ["number", "null"]}});
    frame(
        "samples_minmax",
        &[],
        json!({
            "bench": {"description": "The bench ([nats] bench).", "type": "string", "pattern": motorlab_config::nats::NAME_PATTERN},
            "first_tick": {"description": "The loop tick of the first bucket's first sample.", "type": "integer", "minimum": 0},
            "ticks_per_bucket": {"description": "Ticks in a bucket (20 a second: 10 at a 5 ms period); the buckets follow each other without a gap.", "type": "integer", "minimum": 1},
            "unix_ms": {"description": "When this was sent (Unix ms).", "type": "number"},
            "experiment_id": {"description": "The experiment of every bucket; null outside experiments (a message never spans two).", "type": ["integer", "null"], "minimum": 1},
            "t_s": column("Each bucket's first time (s), as the WebSocket's t_s."),
            "r_min": column("Each bucket's least residual (rad/s)."),
            "r_max": column("Its largest residual (rad/s)."),
            "y_min": column("Its least measured speed (rad/s)."),
            "y_max": column("Its largest measured speed (rad/s)."),
            "u_v": column("Its last voltage (V)."),
            "alarm": {"description": "1 where an alarm was raised at some tick of the bucket.", "type": "array", "items": {"enum": [0, 1]}}
        }),
    )
}

/// The schema name of a message: `alarm.raised` → `AlarmRaised`.
fn schema_name(kind: &str) -> String {
    kind.split(['.', '_'])
        .map(|w| {
            let mut c = w.chars();
            c.next()
                .map(|f| f.to_uppercase().chain(c).collect::<String>())
                .unwrap_or_default()
        })
        .collect()
}

/// What the daemon does on a channel: the operation the channel is in.
enum Action {
    /// It sends the channel's messages (`send_<key>`).
    Send,
    /// It receives them (`receive_<key>`), and replies to each on the channel
    /// with this key.
    ReceiveReplying(&'static str),
    /// None of its own: the reply channel of a `receive`.
    Reply,
}

/// One channel of the document: its key, its address (`None`: known only at run
/// time), what it is, its messages (their keys), and what the daemon does on it.
struct Channel {
    key: &'static str,
    address: Option<String>,
    title: &'static str,
    description: String,
    messages: Vec<&'static str>,
    action: Action,
}

impl Channel {
    /// `#/channels/<key>/messages/<m>` for each of its messages.
    fn message_refs(&self) -> Vec<Value> {
        self.messages
            .iter()
            .map(|m| json!({"$ref": format!("#/channels/{}/messages/{m}", self.key)}))
            .collect()
    }
}

/// The document, for this daemon's `[nats]` (`None`: the defaults, no host) and
/// the bounds of its schedules (the command's payload).
pub fn document(version: &str, nats: Option<&NatsSection>, limits: Limits) -> Value {
    // The names, with the bench as the address parameter: the section's own
    // subject(), stream() and bucket(), so that they are the ones it publishes to.
    let mut names: NatsSection = nats.cloned().unwrap_or_else(|| {
        serde_json::from_value(json!({"url": "nats://localhost", "bench": "-"}))
            .expect("[nats] with its defaults")
    });
    names.bench = "{bench}".to_string();
    let stream = names.stream();
    let bucket = names.bucket();

    // Every message: its key (the payload's type, where it has one), schema,
    // summary, headers.
    let mut messages: Vec<(&str, Value, &str, Option<Value>)> = webhook_events()
        .into_iter()
        .map(|e| (e.name, e.body, e.summary, Some(event_headers(e.name))))
        .collect();
    messages.push((
        "experiment.started",
        event_body("experiment.started", experiment_started_data()),
        "An experiment began, taken from the queue (its motor first comes to rest, then its schedule runs). Only on the bus: no webhook takes it; its experiment.finished follows.",
        Some(event_headers("experiment.started")),
    ));
    messages.push((
        "status",
        status(),
        "The bench's status: what it does, its loop's health, its experiment and queue, its band and open alarms.",
        None,
    ));
    messages.push((
        "samples_minmax",
        samples_minmax(),
        "samples = \"decimated\" (the default): 20 buckets a second, each its min and max of the residual and the speed, its last voltage and its alarm flag, up to 5 buckets a message.",
        None,
    ));
    messages.push((
        "samples",
        samples_frame(),
        "samples = \"full\": every tick, the WebSocket's own samples frame, as it is.",
        None,
    ));
    // The command's request is POST /api/experiments' body, under the OpenAPI
    // document's name (held below with its Fault).
    messages.push((
        "experiment_command",
        json!({"$ref": "#/components/schemas/ExperimentRequest"}),
        "Queue an experiment: the body of POST /api/experiments (a schedule), with the daemon's token. No type: the payload is REST's body as it is.",
        Some(command_headers()),
    ));
    messages.push((
        "experiment_command_reply",
        command_reply(),
        "The answer to an experiment command: the status and the JSON REST answers to the same POST /api/experiments.",
        None,
    ));

    let at_least_once = format!(
        "JetStream: stored in the stream {stream} (subjects {}), in the order they happened, each event published until the stream acknowledges it (after a bus outage or a restart too: the events wait on the bench's disk), with its id as Nats-Msg-Id, so that a resend is stored once. The bodies are the webhooks' (GET /api/openapi.json, webhooks), with the same ids.",
        names.stream_subjects().join(" and ")
    );
    let channels = [
        Channel {
            key: "alarm",
            address: Some(names.subject(Subject::Alarm)),
            title: "The bench's alarm events",
            description: at_least_once.clone(),
            messages: vec![
                "alarm.raised",
                "alarm.cleared",
                "alarm.acknowledged",
                "alarm.diagnosed",
            ],
            action: Action::Send,
        },
        Channel {
            key: "experiment",
            address: Some(names.subject(Subject::Experiment)),
            title: "The bench's experiment events",
            description: at_least_once,
            messages: vec!["experiment.started", "experiment.finished"],
            action: Action::Send,
        },
        Channel {
            key: "status",
            address: Some(names.subject(Subject::Status)),
            title: "The bench's heartbeat",
            description: "Core NATS, every [nats] status_interval_s (2 s by default), while the bus is up: a snapshot, never queued (a status not sent is skipped, and the bench goes stale for its viewers).".to_string(),
            messages: vec!["status"],
            action: Action::Send,
        },
        Channel {
            key: "benches",
            address: Some(format!("$KV.{bucket}.{{bench}}")),
            title: "The bench's last status, in the key-value bucket",
            description: format!(
                "The key {{bench}} of the JetStream key-value bucket {bucket} (its stream KV_{bucket}, 5 revisions a key): each status is also put there, so that a viewer that starts late reads every bench's last one (a get of the key), or watches the bucket."
            ),
            messages: vec!["status"],
            action: Action::Send,
        },
        Channel {
            key: "samples",
            address: Some(names.subject(Subject::Samples)),
            title: "The bench's samples",
            description: "Core NATS, live data: nothing is kept while the bus is down, and a bus that cannot keep up loses messages (counted in /api/status). [nats] samples says which message: decimated (the default) samples_minmax, full samples, off none.".to_string(),
            messages: vec!["samples_minmax", "samples"],
            action: Action::Send,
        },
        Channel {
            key: "experiment_command",
            address: Some(names.subject(Subject::CmdExperiment)),
            title: "The bench's experiment commands",
            description: "Core NATS request-reply, answered only by a daemon with [nats] commands = true (off by default: then nobody answers, and the requester hears no responders). A request queues an experiment as POST /api/experiments does: its payload is that request's body, its Authorization header carries the daemon's [server] token (a daemon that takes commands has one). The daemon runs it through its own REST API, so the checks, the admission and the answer are REST's, and replies once to the request's reply subject. One request at a time, in arrival order; a publish without a reply subject is dropped.".to_string(),
            messages: vec!["experiment_command"],
            action: Action::ReceiveReplying("experiment_command_reply"),
        },
        Channel {
            key: "experiment_command_reply",
            address: None,
            title: "The requester's inbox",
            description: "The reply subject the request named, known only at run time: the requester's own inbox (nats-py and nats.go make one under _INBOX. for each request). One reply per request, without headers.".to_string(),
            messages: vec!["experiment_command_reply"],
            action: Action::Reply,
        },
    ];

    let bench = {
        let mut p = json!({"description": "The bench's name ([nats] bench): letters, digits, - and _, one subject token. A lab view subscribes to every bench's with * in its place (e.g. the alarm events of all: the channel's address with * for {bench})."});
        if let Some(n) = nats {
            p["examples"] = json!([n.bench]);
        }
        p
    };
    let mut host =
        json!({"description": "The lab's NATS server, host:port ([nats] url without its scheme)."});
    if let Some(n) = nats {
        let configured = n.url.split_once("://").map_or(n.url.as_str(), |(_, h)| h);
        host["default"] = json!(configured);
    }

    let ops: Map<String, Value> = channels
        .iter()
        .filter_map(|c| {
            let (action, reply) = match c.action {
                Action::Send => ("send", None),
                Action::ReceiveReplying(key) => ("receive", Some(key)),
                Action::Reply => return None,
            };
            let mut op = json!({
                "action": action,
                "title": c.title,
                "channel": {"$ref": format!("#/channels/{}", c.key)},
                "messages": c.message_refs()
            });
            if let Some(r) = reply.and_then(|k| channels.iter().find(|c| c.key == k)) {
                op["reply"] = json!({
                    "channel": {"$ref": format!("#/channels/{}", r.key)},
                    "messages": r.message_refs()
                });
            }
            Some((format!("{action}_{}", c.key), op))
        })
        .collect();
    let channels: Map<String, Value> = channels
        .into_iter()
        .map(|c| {
            let refs: Map<String, Value> = c
                .messages
                .iter()
                .map(|m| {
                    (
                        m.to_string(),
                        json!({"$ref": format!("#/components/messages/{m}")}),
                    )
                })
                .collect();
            let mut channel = json!({
                "address": c.address,
                "title": c.title,
                "description": c.description,
                "messages": refs
            });
            if c.address.is_some() {
                channel["parameters"] = json!({"bench": {"$ref": "#/components/parameters/bench"}});
            }
            (c.key.to_string(), channel)
        })
        .collect();
    let mut components_messages = Map::new();
    let mut schemas = Map::new();
    for (kind, schema, summary, headers) in messages {
        let name = schema_name(kind);
        let mut m = message(kind, &name, summary);
        if let Some(h) = headers {
            m["headers"] = h;
        }
        components_messages.insert(kind.to_string(), m);
        schemas.insert(name, schema);
    }
    // POST /api/experiments' schemas, which the command's messages refer to.
    for (name, schema) in [
        ("ExperimentRequest", experiment_request(limits)),
        ("Fault", fault()),
        ("Experiment", experiment()),
        ("Error", error()),
    ] {
        schemas.insert(name.to_string(), schema);
    }

    json!({
        "asyncapi": "3.0.0",
        "info": {
            "title": "motorlab lab bus",
            "version": version,
            "description": format!("What a daemon with [nats] puts on the lab's NATS server, under {prefix}.<bench>. (the bench's [nats] bench): its alarm and experiment events to the JetStream stream {stream}, its status every few seconds (and in the bucket {bucket}), and its samples. Every message it sends is JSON with a type, as the WebSocket's frames and the webhooks' bodies are. With [nats] commands = true it also takes experiment commands, requests on {prefix}.<bench>.cmd.experiment answered as POST /api/experiments answers them. The bus never stands in the bench's way: while it is down, events wait on disk and status and samples are dropped. Compatibility is additive: fields may be added, none is removed or renamed. The bench's WebSocket is described in /api/asyncapi.json, its REST API and webhooks in /api/openapi.json.", prefix = names.subject_prefix)
        },
        "defaultContentType": "application/json",
        "servers": {
            "lab": {
                "host": "{host}",
                "protocol": "nats",
                "title": "The lab's NATS server",
                "description": "With JetStream (the events' stream, the bucket). nats:// or, when [nats] url says tls://, TLS; with the credentials it asks for ([nats] user and password, or token).",
                "variables": {"host": host}
            }
        },
        "channels": channels,
        "operations": ops,
        "components": {
            "parameters": {"bench": bench},
            "messages": components_messages,
            "schemas": schemas
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const LIMITS: Limits = Limits {
        period_s: 0.005,
        max_voltage_v: 10.0,
    };

    #[test]
    fn a_message_for_every_event_and_bus_message() {
        let doc = document("0", None, LIMITS);
        let mut kinds = motorlab_config::WEBHOOK_EVENTS.to_vec();
        kinds.extend(crate::webhook::BUS_ONLY_EVENTS);
        kinds.extend(["status", "samples_minmax", "samples"]);
        let commands = ["experiment_command", "experiment_command_reply"];
        crate::http::asyncapi::assert_messages(&doc, &kinds, &commands);
        // The events carry their id and type as headers, the command its token,
        // nothing else any.
        for (kind, m) in doc["components"]["messages"].as_object().unwrap() {
            let events = kind.starts_with("alarm.") || kind.starts_with("experiment.");
            let headers = m["headers"]["properties"].as_object().map(|h| {
                let mut names: Vec<&str> = h.keys().map(String::as_str).collect();
                names.sort_unstable();
                names
            });
            let expected = match kind.as_str() {
                _ if events => Some(vec!["Nats-Msg-Id", "motorlab-event"]),
                "experiment_command" => Some(vec!["Authorization"]),
                _ => None,
            };
            assert_eq!(headers, expected, "{kind}");
        }
    }

    #[test]
    fn the_command_takes_and_answers_what_rest_does() {
        let doc = document("0", None, LIMITS);
        let openapi = crate::http::openapi::document("0", LIMITS);
        // The schedule, its faults and the answers are the OpenAPI document's own
        // schemas, under its names (the schedule's $ref to its Fault resolves in
        // either document).
        for name in ["ExperimentRequest", "Fault", "Experiment", "Error"] {
            assert_eq!(
                doc["components"]["schemas"][name], openapi["components"]["schemas"][name],
                "{name}"
            );
        }
        let post = &openapi["paths"]["/api/experiments"]["post"];
        assert_eq!(
            post["requestBody"]["content"]["application/json"]["schema"]["$ref"],
            "#/components/schemas/ExperimentRequest"
        );
        assert_eq!(
            post["responses"]["201"]["content"]["application/json"]["schema"]["$ref"],
            "#/components/schemas/Experiment"
        );
        assert_eq!(
            doc["components"]["schemas"]["ExperimentCommand"]["$ref"],
            "#/components/schemas/ExperimentRequest"
        );
        let reply = &doc["components"]["schemas"]["ExperimentCommandReply"];
        assert_eq!(
            reply["then"]["properties"]["body"]["$ref"],
            "#/components/schemas/Experiment"
        );
        assert_eq!(
            reply["else"]["properties"]["body"]["$ref"],
            "#/components/schemas/Error"
        );
        // The daemon receives the request and replies to the requester's inbox,
        // whose address is known only at run time.
        let op = &doc["operations"]["receive_experiment_command"];
        assert_eq!(op["action"], "receive");
        assert_eq!(op["channel"]["$ref"], "#/channels/experiment_command");
        assert_eq!(
            op["reply"]["channel"]["$ref"],
            "#/channels/experiment_command_reply"
        );
        let inbox = &doc["channels"]["experiment_command_reply"];
        assert!(inbox["address"].is_null(), "{inbox}");
        assert!(inbox["parameters"].is_null(), "{inbox}");
        // Every other channel is one the daemon sends on.
        for (key, op) in doc["operations"].as_object().unwrap() {
            let sends = key != "receive_experiment_command";
            assert_eq!(op["action"] == "send", sends, "{key}");
        }
    }

    #[test]
    fn the_addresses_are_the_subjects_the_daemon_publishes_to() {
        let n: NatsSection = serde_json::from_value(json!({
            "url": "tls://nats.lab:4443", "bench": "bench-7", "subject_prefix": "lab"
        }))
        .unwrap();
        let doc = document("0", Some(&n), LIMITS);
        let address = |c: &str| doc["channels"][c]["address"].as_str().unwrap().to_string();
        let bench = |a: String| a.replace("{bench}", &n.bench);
        assert_eq!(bench(address("alarm")), n.subject(Subject::Alarm));
        assert_eq!(bench(address("experiment")), n.subject(Subject::Experiment));
        assert_eq!(bench(address("status")), n.subject(Subject::Status));
        assert_eq!(bench(address("samples")), n.subject(Subject::Samples));
        assert_eq!(
            bench(address("experiment_command")),
            n.subject(Subject::CmdExperiment)
        );
        assert_eq!(address("benches"), "$KV.lab_benches.{bench}");
        assert_eq!(
            doc["servers"]["lab"]["variables"]["host"]["default"],
            "nats.lab:4443"
        );
        assert_eq!(
            doc["components"]["parameters"]["bench"]["examples"],
            json!(["bench-7"])
        );
        // Without [nats]: the default prefix, no host.
        let doc = document("0", None, LIMITS);
        assert_eq!(
            doc["channels"]["alarm"]["address"],
            "motorlab.{bench}.alarm"
        );
        assert_eq!(
            doc["channels"]["experiment_command"]["address"],
            "motorlab.{bench}.cmd.experiment"
        );
        assert!(doc["servers"]["lab"]["variables"]["host"]["default"].is_null());
    }
}
