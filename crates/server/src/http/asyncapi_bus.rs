//! `GET /api/asyncapi-bus.json`: the lab bus ([`crate::bus`], `[nats]`) described
//! in AsyncAPI 3.0: the bench's events, status and samples on the lab's NATS
//! server.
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
//! ([`super::schemas::webhook_events`]), a full-rate samples message is the
//! WebSocket's frame ([`super::schemas::samples_frame`]), the status's alarms the
//! hello's raises in force.
//!
//! As the WebSocket document: written by hand next to the types it describes
//! ([`crate::bus::messages`]), every object closed and its fields required, held
//! to the daemon by `crates/server/tests/asyncapi_bus.rs` (the official parser on
//! the document, each message a daemon put on a real nats-server checked against
//! its channel's address, its headers and its payload). The subjects are this
//! daemon's (`[nats] subject_prefix`, `motorlab` without `[nats]`), with the bench
//! a parameter; the server's host is a variable whose default is this daemon's
//! `[nats] url`.

use motorlab_config::nats::{NatsSection, Subject};
use serde_json::{Map, Value, json};

use super::asyncapi::message;
use super::schemas::{
    MSG_ID_PATTERN, all_required, band, event_body, frame, mode, raises_in_force, samples_frame,
    webhook_events,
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
            "bench": {"description": "The bench ([nats] bench): its subjects' second token, its key in the bucket.", "type": "string", "pattern": "^[A-Za-z0-9_-]+$"},
            "unix_ms": {"description": "When this was sent (Unix ms). A viewer takes a bench as gone when no status came for a few interval_s.", "type": "number"},
            "interval_s": {"description": "Seconds between status messages ([nats] status_interval_s).", "type": "number", "minimum": 0.1, "maximum": 60},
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
            "bench": {"description": "The bench ([nats] bench).", "type": "string", "pattern": "^[A-Za-z0-9_-]+$"},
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

/// One channel of the document: its key, its address, what it is, and its
/// messages (their keys).
struct Channel {
    key: &'static str,
    address: String,
    title: &'static str,
    description: String,
    messages: Vec<&'static str>,
}

/// The document, for this daemon's `[nats]` (`None`: the defaults, no host).
pub fn document(version: &str, nats: Option<&NatsSection>) -> Value {
    // The names, with the bench as the address parameter: the section's own
    // subject(), stream() and bucket(), so that they are the ones it publishes to.
    let mut names: NatsSection = nats.cloned().unwrap_or_else(|| {
        serde_json::from_value(json!({"url": "nats://localhost", "bench": "-"}))
            .expect("[nats] with its defaults")
    });
    names.bench = "{bench}".to_string();
    let stream = names.stream();
    let bucket = names.bucket();

    // Every message: its key (the payload's type), schema, summary, headers.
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

    let at_least_once = format!(
        "JetStream: stored in the stream {stream} (subjects {}), in the order they happened, each event published until the stream acknowledges it (after a bus outage or a restart too: the events wait on the bench's disk), with its id as Nats-Msg-Id, so that a resend is stored once. The bodies are the webhooks' (GET /api/openapi.json, webhooks), with the same ids.",
        names.stream_subjects().join(" and ")
    );
    let channels = [
        Channel {
            key: "alarm",
            address: names.subject(Subject::Alarm),
            title: "The bench's alarm events",
            description: at_least_once.clone(),
            messages: vec![
                "alarm.raised",
                "alarm.cleared",
                "alarm.acknowledged",
                "alarm.diagnosed",
            ],
        },
        Channel {
            key: "experiment",
            address: names.subject(Subject::Experiment),
            title: "The bench's experiment events",
            description: at_least_once,
            messages: vec!["experiment.started", "experiment.finished"],
        },
        Channel {
            key: "status",
            address: names.subject(Subject::Status),
            title: "The bench's heartbeat",
            description: "Core NATS, every [nats] status_interval_s (2 s by default), while the bus is up: a snapshot, never queued (a status not sent is skipped, and the bench goes stale for its viewers).".to_string(),
            messages: vec!["status"],
        },
        Channel {
            key: "benches",
            address: format!("$KV.{bucket}.{{bench}}"),
            title: "The bench's last status, in the key-value bucket",
            description: format!(
                "The key {{bench}} of the JetStream key-value bucket {bucket} (its stream KV_{bucket}, 5 revisions a key): each status is also put there, so that a viewer that starts late reads every bench's last one (a get of the key), or watches the bucket."
            ),
            messages: vec!["status"],
        },
        Channel {
            key: "samples",
            address: names.subject(Subject::Samples),
            title: "The bench's samples",
            description: "Core NATS, live data: nothing is kept while the bus is down, and a bus that cannot keep up loses messages (counted in /api/status). [nats] samples says which message: decimated (the default) samples_minmax, full samples, off none.".to_string(),
            messages: vec!["samples_minmax", "samples"],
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
        .map(|c| {
            let refs: Vec<Value> = c
                .messages
                .iter()
                .map(|m| json!({"$ref": format!("#/channels/{}/messages/{m}", c.key)}))
                .collect();
            let op = json!({
                "action": "send",
                "title": c.title,
                "channel": {"$ref": format!("#/channels/{}", c.key)},
                "messages": refs
            });
            (format!("send_{}", c.key), op)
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
            let channel = json!({
                "address": c.address,
                "title": c.title,
                "description": c.description,
                "parameters": {"bench": {"$ref": "#/components/parameters/bench"}},
                "messages": refs
            });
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

    json!({
        "asyncapi": "3.0.0",
        "info": {
            "title": "motorlab lab bus",
            "version": version,
            "description": format!("What a daemon with [nats] puts on the lab's NATS server, under {prefix}.<bench>. (the bench's [nats] bench): its alarm and experiment events to the JetStream stream {stream}, its status every few seconds (and in the bucket {bucket}), and its samples. Every message is JSON with a type, as the WebSocket's frames and the webhooks' bodies are. The bus never stands in the bench's way: while it is down, events wait on disk and status and samples are dropped. Compatibility is additive: fields may be added, none is removed or renamed. The bench's WebSocket is described in /api/asyncapi.json, its REST API and webhooks in /api/openapi.json.", prefix = names.subject_prefix)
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

    #[test]
    fn a_message_for_every_event_and_bus_message() {
        let doc = document("0", None);
        let mut kinds = motorlab_config::WEBHOOK_EVENTS.to_vec();
        kinds.extend(crate::webhook::BUS_ONLY_EVENTS);
        kinds.extend(["status", "samples_minmax", "samples"]);
        crate::http::asyncapi::assert_messages(&doc, &kinds);
        // The events, and only they, carry their id and type as headers.
        for (kind, m) in doc["components"]["messages"].as_object().unwrap() {
            let events = kind.starts_with("alarm.") || kind.starts_with("experiment.");
            assert_eq!(m["headers"].is_object(), events, "{kind}");
        }
    }

    #[test]
    fn the_addresses_are_the_subjects_the_daemon_publishes_to() {
        let n: NatsSection = serde_json::from_value(json!({
            "url": "tls://nats.lab:4443", "bench": "bench-7", "subject_prefix": "lab"
        }))
        .unwrap();
        let doc = document("0", Some(&n));
        let address = |c: &str| doc["channels"][c]["address"].as_str().unwrap().to_string();
        let bench = |a: String| a.replace("{bench}", &n.bench);
        assert_eq!(bench(address("alarm")), n.subject(Subject::Alarm));
        assert_eq!(bench(address("experiment")), n.subject(Subject::Experiment));
        assert_eq!(bench(address("status")), n.subject(Subject::Status));
        assert_eq!(bench(address("samples")), n.subject(Subject::Samples));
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
        let doc = document("0", None);
        assert_eq!(
            doc["channels"]["alarm"]["address"],
            "motorlab.{bench}.alarm"
        );
        assert!(doc["servers"]["lab"]["variables"]["host"]["default"].is_null());
    }
}
