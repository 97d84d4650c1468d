//! The lab bus's contract: `GET /api/asyncapi-bus.json` is a valid AsyncAPI 3.0
//! document, and every message a daemon with `[nats]` puts on a real nats-server,
//! of every kind, is what it says: on a subject its channel's address takes, with
//! the headers and the payload its message's schemas give; and so is every
//! experiment command it takes and its reply.
//!
//! Key decision: judged as the WebSocket's frames are (tests/asyncapi.rs), from
//! outside the daemon: `web/contract/asyncapi.mjs --bus` runs the official
//! AsyncAPI parser on the document, then checks each message with Ajv (every
//! object closed: a field the document does not list fails). The messages are
//! read by an independent client, nats-py (`motorlab_testkit::nats`): the stream's
//! events through a consumer of their JetStream stream, the status, the bucket's
//! puts, the samples and the commands' requests by subscriptions made before the
//! daemon starts, a command's reply as its requester got it. A request and its
//! reply carry no `type`: the script tells them by their subject and by the
//! request's reply subject, and says which message of the document each line
//! is, so that it also checks that every one of them was seen.
//!
//! The run: a paced daemon (the loop at its shipped 5 ms) runs an experiment with
//! a sensor step, whose alarms raise, are diagnosed and clear; one of them is then
//! acknowledged; its heartbeat and decimated samples flow meanwhile. A second
//! daemon sends its samples in full and takes experiment commands (`[server]
//! token`, `[nats] commands = true`): one is queued, one with another token
//! refused (401). Every wait is on a condition, bounded.

mod common;

use std::collections::BTreeSet;

use common::*;
use motorlab_testkit::nats::{self, Auth, NatsServer, Subscriber};
use serde_json::{Value, json};

/// Runs the contract script on `doc` and `messages` (as nats-py read them:
/// `subject`, `reply`, `headers`, `data`), and when there are messages, checks
/// that every message of the document is among them: its report, or a panic with
/// it.
fn check(doc: &Value, messages: &[Value]) -> String {
    let lines: Vec<String> = messages.iter().map(Value::to_string).collect();
    let args: &[&str] = if messages.is_empty() {
        &["--bus"]
    } else {
        &["--bus", "--every"]
    };
    asyncapi_contract(args, doc, &lines, "the lab bus's contract is broken")
}

/// The `type` of each message.
fn types(messages: &[Value]) -> BTreeSet<String> {
    messages
        .iter()
        .filter_map(|m| m["data"]["type"].as_str().map(str::to_string))
        .collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bus_document_is_served_and_valid() {
    // Public, as the other documents are; without [nats], the default subjects.
    let d = daemon("[server]\ntoken = \"a-very-long-lab-token\"").await;
    let (status, doc) = d.send("GET", "/api/asyncapi-bus.json", None).await;
    assert_eq!(status, 200, "{doc}");
    assert_eq!(doc["asyncapi"], "3.0.0");
    assert_eq!(doc["info"]["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(doc["servers"]["lab"]["protocol"], "nats");
    assert_eq!(
        doc["channels"]["alarm"]["address"],
        "motorlab.{bench}.alarm"
    );
    println!("{}", check(&doc, &[]));
    d.server.shutdown().await.unwrap();
}

// The messages are checked where they are sent: one that gains a field the
// document does not list, loses a required one, or goes to another subject fails
// here.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_message_the_daemon_puts_on_the_bus_is_in_the_document() {
    let server = blocking(NatsServer::start);
    let url = server.url();
    let subscribe = |subject: &str| blocking(|| Subscriber::start(&url, subject, &Auth::None));
    let status = subscribe("motorlab.bench-1.status");
    let bucket = subscribe("$KV.motorlab_benches.bench-1");
    let samples = subscribe("motorlab.bench-1.samples");
    let d = daemon_with(paced(&nats_toml(
        &url,
        "bench-1",
        "status_interval_s = 0.5",
    )))
    .await;
    let (_, doc) = d.send("GET", "/api/asyncapi-bus.json", None).await;
    let host = url.trim_start_matches("nats://");
    assert_eq!(
        doc["servers"]["lab"]["variables"]["host"]["default"], host,
        "the host of [nats] url"
    );

    // A sensor step from 2 s to 4 s: band, CUSUM and ramp GLR raise, are
    // diagnosed and clear; then one episode is acknowledged.
    let e = d
        .run(json!({"duration_s": 6.0, "faults": [
            {"kind": "abrupt", "target": "sensor", "start_s": 2.0, "magnitude": 0.5, "end_s": 4.0}
        ]}))
        .await;
    assert_eq!(e["state"], "finished", "{e}");
    let (_, page) = d.send("GET", "/api/alarms?limit=1", None).await;
    let alarm_id = page["items"][0]["id"].as_i64().expect("an alarm episode");
    d.ack(alarm_id, json!({"by": "t", "comment": "the bus contract"}))
        .await;
    // Every kind of event in the stream (a diagnosis comes 1.5 s after its raise).
    let kinds = [
        "alarm.raised",
        "alarm.cleared",
        "alarm.acknowledged",
        "alarm.diagnosed",
        "experiment.started",
        "experiment.finished",
    ];
    let mut messages = poll("every kind of event in the stream", WAIT, async || {
        let stream = blocking(|| nats::read_stream(&url, "motorlab_events", &Auth::None));
        let seen = types(&stream);
        let missing: Vec<&str> = kinds.into_iter().filter(|k| !seen.contains(*k)).collect();
        if missing.is_empty() {
            Ok(stream)
        } else {
            Err(format!("none of {missing:?} yet"))
        }
    })
    .await;
    messages.extend(blocking(|| status.wait_for(2, WAIT)));
    messages.extend(blocking(|| bucket.wait_for(2, WAIT)));
    messages.extend(blocking(|| samples.wait_for(3, WAIT)));
    d.server.shutdown().await.unwrap();

    // A second bench sends its samples in full, the WebSocket's frames, and takes
    // experiment commands: each request as a lab's subscriber sees it, each reply
    // as its requester got it.
    const TOKEN: &str = "lab-controller-token-0123456789";
    let full = subscribe("motorlab.bench-2.samples");
    let requests = subscribe("motorlab.bench-2.cmd.>");
    let bus = nats_toml(&url, "bench-2", "samples = \"full\"\ncommands = true");
    let d = daemon_with(paced(&format!("[server]\ntoken = \"{TOKEN}\"\n\n{bus}"))).await;
    messages.extend(blocking(|| full.wait_for(3, WAIT)));
    let subject = "motorlab.bench-2.cmd.experiment";
    blocking(|| server.wait_subscribed(subject, 1, WAIT));
    let schedule = json!({"name": "the bus contract", "duration_s": 1.0, "faults": [
        {"kind": "abrupt", "target": "sensor", "start_s": 0.5, "magnitude": 0.5}
    ]});
    let command = |token: &str| {
        let bearer = format!("Bearer {token}");
        let headers = [("Authorization", bearer.as_str())];
        blocking(|| {
            nats::request(
                &url,
                &Auth::None,
                subject,
                &headers,
                &schedule.to_string(),
                WAIT,
            )
        })
        .expect("bench-2 takes commands")
    };
    let queued = command(TOKEN);
    assert_eq!(queued["data"]["status"], 201, "{queued}");
    let refused = command("not-the-token-of-this-bench");
    assert_eq!(refused["data"]["status"], 401, "{refused}");
    let asked = blocking(|| requests.wait_for(2, WAIT));
    assert_eq!(asked.len(), 2, "{asked:?}");
    messages.extend(asked);
    messages.extend([queued, refused]);
    d.server.shutdown().await.unwrap();

    // Every kind documented was seen, and nothing else: the script tells which
    // message of the document each one is (a command's request and reply have no
    // type) and fails on one that is none, or on a message none of them is.
    println!("{}", check(&doc, &messages));
}
