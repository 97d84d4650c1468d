//! The lab bus (`[nats]`) against a real nats-server (Debian's, started per test on
//! loopback ports with JetStream in a temporary directory), read by an independent
//! client (nats-py): every event of every bench in the stream once by its
//! `Nats-Msg-Id`, and the same ids its webhooks carry; the bus stopped, restarted,
//! absent at start-up, refusing the credentials, an acknowledgement lost (the
//! resend stored once); the status heartbeat, the bucket and the decimated samples.

mod common;

use std::collections::{BTreeMap, BTreeSet};
use std::time::{Duration, Instant};

use common::*;
use futures_util::StreamExt;
use motorlab_testkit::nats::{self, Auth, NatsServer, Subscriber};
use serde_json::{Value, json};

/// A sensor step: band, CUSUM and ramp GLR each raise, are diagnosed and clear.
fn step_run(duration_s: f64) -> Value {
    json!({"duration_s": duration_s, "faults": [
        {"kind": "abrupt", "target": "sensor", "start_s": 2.0, "magnitude": 0.5, "end_s": 4.0}
    ]})
}

/// The stream's messages on `bench`'s subjects.
fn stream_of(url: &str, bench: &str) -> Vec<Value> {
    let prefix = format!("motorlab.{bench}.");
    blocking(|| nats::read_stream(url, "motorlab_events", &Auth::None))
        .into_iter()
        .filter(|m| {
            m["subject"]
                .as_str()
                .is_some_and(|s| s.starts_with(&prefix))
        })
        .collect()
}

/// Each message's `Nats-Msg-Id`, asserting that none comes twice.
fn ids_once(messages: &[Value], what: &str) -> BTreeSet<String> {
    let mut seen = BTreeMap::<String, usize>::new();
    for m in messages {
        let id = m["msg_id"]
            .as_str()
            .unwrap_or_else(|| panic!("{what}: no Nats-Msg-Id: {m}"));
        *seen.entry(id.to_string()).or_default() += 1;
    }
    let twice: Vec<_> = seen.iter().filter(|(_, n)| **n > 1).collect();
    assert!(twice.is_empty(), "{what}: ids more than once: {twice:?}");
    seen.into_keys().collect()
}

/// `GET /api/status`'s `bus`.
async fn bus_status(api: &Api) -> Value {
    let (status, s) = api.get("/api/status").await;
    assert_eq!(status, 200, "{s}");
    s["bus"].clone()
}

/// Waits until the bench's events settle: its alarms all closed, every residual
/// raise diagnosed (the receiver saw it), and nothing waiting for the webhooks or
/// the bus.
async fn settled(api: &Api, receiver: &Receiver) {
    poll("the events to settle", WAIT, async || {
        let (_, s) = api.get("/api/status").await;
        let raises = receiver
            .of_type("alarm.raised")
            .iter()
            .filter(|a| a["kind"] == "residual")
            .count();
        let diagnosed = receiver.of_type("alarm.diagnosed").len();
        let settled = s["alarm_log"]["open"] == 0
            && raises > 0
            && diagnosed >= raises
            && s["webhooks"]["queue_depth"] == 0
            && s["bus"]["pending_events"] == 0;
        if settled {
            Ok(())
        } else {
            Err(format!(
                "open {}, raises {raises}, diagnosed {diagnosed}, webhooks waiting {}, bus {}",
                s["alarm_log"]["open"], s["webhooks"]["queue_depth"], s["bus"]
            ))
        }
    })
    .await
}

/// The webhook ids of every event the receiver got.
fn webhook_ids(receiver: &Receiver) -> BTreeSet<String> {
    receiver
        .hooks()
        .iter()
        .map(|h| h.header("webhook-id").to_string())
        .collect()
}

/// Every raise in the stream comes before the clearing of the same alarm.
fn raises_before_clearings(messages: &[Value]) {
    let mut raised = BTreeSet::new();
    for m in messages {
        let d = &m["data"];
        let id = d["data"]["alarm_id"].as_i64();
        match (d["type"].as_str(), id) {
            (Some("alarm.raised"), Some(id)) => {
                raised.insert(id);
            }
            (Some("alarm.cleared"), Some(id)) => {
                assert!(
                    raised.contains(&id),
                    "alarm {id} cleared before its raise: {messages:#?}"
                )
            }
            _ => {}
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn three_benches_put_every_event_on_the_bus_once() {
    let server = blocking(NatsServer::start);
    let url = server.url();
    let live = blocking(|| Subscriber::start(&url, "motorlab.*.alarm", &Auth::None));
    let mut benches = Vec::new();
    for bench in ["bench-a", "bench-b", "bench-c"] {
        let receiver = Receiver::start().await;
        let extra = format!(
            "{}{}",
            receiver.config_for(&motorlab_config::WEBHOOK_EVENTS),
            nats_toml(&url, bench, "")
        );
        let d = daemon_with(setup(&extra)).await;
        benches.push((bench, d, receiver));
    }
    let runs = benches.iter().map(|(_, d, _)| d.run(step_run(6.0)));
    for e in futures_util::future::join_all(runs).await {
        assert_eq!(e["state"], "finished", "{e}");
    }
    let mut alarm_ids = BTreeSet::new();
    for (bench, d, receiver) in &benches {
        settled(&d.api(), receiver).await;
        let stream = stream_of(&url, bench);
        let ids = ids_once(&stream, &format!("{bench}'s stream"));
        // The stream has every event the webhooks got, under the same id, and the
        // experiment's start, which only the bus carries.
        let hooks = webhook_ids(receiver);
        assert!(hooks.len() >= 8, "{bench}: {} webhook events", hooks.len());
        let bus_only: Vec<&Value> = stream
            .iter()
            .filter(|m| !hooks.contains(m["msg_id"].as_str().unwrap_or("")))
            .collect();
        assert_eq!(
            bus_only
                .iter()
                .map(|m| m["data"]["type"].as_str())
                .collect::<Vec<_>>(),
            [Some("experiment.started")],
            "{bench}: events in the stream that its webhooks did not get"
        );
        assert!(
            hooks.is_subset(&ids),
            "{bench}: webhook events missing from the stream"
        );
        for m in &stream {
            let kind = m["data"]["type"].as_str().unwrap_or("");
            let subject = if kind.starts_with("experiment.") {
                "experiment"
            } else {
                "alarm"
            };
            assert_eq!(m["subject"], format!("motorlab.{bench}.{subject}"), "{m}");
            assert_eq!(m["headers"]["motorlab-event"], kind, "{m}");
        }
        raises_before_clearings(&stream);
        let raises = stream
            .iter()
            .filter(|m| m["data"]["type"] == "alarm.raised")
            .count();
        let (_, s) = d.api().get("/api/status").await;
        assert_eq!(
            raises as u64,
            s["alarms_raised"].as_u64().unwrap(),
            "{bench}"
        );
        alarm_ids.extend(
            stream
                .iter()
                .filter(|m| m["subject"].as_str().unwrap().ends_with(".alarm"))
                .map(|m| m["msg_id"].as_str().unwrap().to_string()),
        );
    }
    // A live subscriber of every bench's alarm subject got each alarm event once.
    let got = blocking(|| live.wait_for(alarm_ids.len(), WAIT));
    let live_ids: BTreeSet<String> = got
        .iter()
        .map(|m| m["headers"]["Nats-Msg-Id"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(got.len(), alarm_ids.len(), "a live alarm more than once");
    assert_eq!(live_ids, alarm_ids);
    for (_, d, _) in benches {
        d.server.shutdown().await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn alarms_during_a_20_s_bus_outage_reach_the_stream_once_it_is_back() {
    let mut server = blocking(NatsServer::start);
    let url = server.url();
    let receiver = Receiver::start().await;
    let extra = format!(
        "{}{}",
        receiver.config_for(&motorlab_config::WEBHOOK_EVENTS),
        nats_toml(&url, "bench-1", "")
    );
    // Paced: the loop keeps its real 5 ms period through the outage.
    let d = daemon_with(paced(&extra)).await;
    let api = d.api();
    poll("the bus to be connected", WAIT, async || {
        let b = bus_status(&api).await;
        (b["state"] == "connected" && b["stream_ready"] == true)
            .then_some(())
            .ok_or(b.to_string())
    })
    .await;
    // A WebSocket client keeps each samples frame's ticks: what it got of the
    // stream, tick by tick.
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", d.server.addr))
        .await
        .unwrap();
    let ws_ticks: std::sync::Arc<std::sync::Mutex<Vec<(u64, u64)>>> = Default::default();
    let kept = std::sync::Arc::clone(&ws_ticks);
    let ws_task = tokio::spawn(async move {
        while let Some(Ok(m)) = ws.next().await {
            let Ok(f) = serde_json::from_str::<Value>(m.to_text().unwrap_or("")) else {
                continue;
            };
            if let (Some("samples"), Some(first), Some(n)) = (
                f["type"].as_str(),
                f["first_tick"].as_u64(),
                f["r"].as_array().map(Vec::len),
            ) {
                kept.lock().unwrap().push((first, first + n as u64));
            }
        }
    });
    let loop_tick = async || -> u64 {
        let (_, s) = api.get("/api/status").await;
        s["loop"]["loop_tick"].as_u64().unwrap()
    };

    let dropped_before = bus_status(&api).await["samples_dropped"].as_u64().unwrap();
    blocking(|| server.stop());
    let down_at = Instant::now();
    poll("the daemon to see the bus go", WAIT, async || {
        let b = bus_status(&api).await;
        (b["state"] != "connected")
            .then_some(())
            .ok_or(b.to_string())
    })
    .await;
    let outage_tick = loop_tick().await;
    let (status, e) = d
        .send("POST", "/api/experiments", Some(step_run(6.0)))
        .await;
    assert_eq!(status, 201, "{e}");
    let id = e["id"].as_i64().unwrap();
    // At least twenty seconds of outage, and until the run has ended and its
    // alarms have fired: every status request is answered meanwhile (each within
    // a failure bound no healthy machine comes near).
    let mut answered = 0;
    let mut slowest = Duration::ZERO;
    loop {
        let asked = Instant::now();
        let (status, s) = api.get("/api/status").await;
        slowest = slowest.max(asked.elapsed());
        assert_eq!(status, 200, "{s}");
        assert_ne!(s["bus"]["state"], "connected", "{}", s["bus"]);
        answered += 1;
        let (_, e) = api.get(&format!("/api/experiments/{id}")).await;
        let over = !["queued", "running"].contains(&e["state"].as_str().unwrap_or(""));
        if over && down_at.elapsed() >= Duration::from_secs(20) {
            assert_eq!(e["state"], "finished", "{e}");
            break;
        }
        assert!(down_at.elapsed() < WAIT, "the run did not end: {e}");
        tokio::time::sleep(Duration::from_millis(250)).await;
    }
    assert!(
        slowest < Duration::from_secs(10),
        "a status took {slowest:?} while the bus was down"
    );
    eprintln!("{answered} status answers while the bus was down, the slowest {slowest:?}");
    let b = bus_status(&api).await;
    let waiting = b["pending_events"].as_u64().unwrap();
    assert!(waiting >= 8, "the run's events wait for the bus: {b}");
    // The WebSocket got every tick of the outage the loop made.
    let end_tick = loop_tick().await;
    poll(
        "the WebSocket to reach the outage's last tick",
        WAIT,
        async || {
            let got = ws_ticks.lock().unwrap().last().map_or(0, |t| t.1);
            (got >= end_tick)
                .then_some(())
                .ok_or(format!("up to tick {got}"))
        },
    )
    .await;
    let missed = api.get("/api/status").await.1["loop"]["missed_periods"]
        .as_u64()
        .unwrap();
    {
        let got = ws_ticks.lock().unwrap();
        let during: Vec<&(u64, u64)> = got
            .iter()
            .filter(|(a, b)| *b > outage_tick && *a < end_tick)
            .collect();
        assert!(
            during.first().is_some_and(|t| t.0 <= outage_tick),
            "{during:?}"
        );
        // A hole is a period the loop itself missed (a loaded machine), never a
        // frame the WebSocket lost: there are at most as many as the loop counts.
        let holes: u64 = during.windows(2).map(|w| w[1].0 - w[0].1).sum();
        assert!(
            during.windows(2).all(|w| w[1].0 >= w[0].1),
            "ticks out of order: {during:?}"
        );
        assert!(
            holes <= missed,
            "the WebSocket missed {holes} ticks of the outage; the loop missed {missed} periods"
        );
    }

    // The samples of the outage were dropped, not kept to be sent in a burst
    // when the bus is back (the status and samples are snapshots).
    let dropped = bus_status(&api).await["samples_dropped"].as_u64().unwrap();
    assert!(
        dropped > dropped_before,
        "no samples messages dropped while the bus was down ({dropped_before} → {dropped})"
    );
    blocking(|| server.restart());
    settled(&api, &receiver).await;
    let stream = stream_of(&url, "bench-1");
    let ids = ids_once(&stream, "the stream");
    let hooks = webhook_ids(&receiver);
    assert!(hooks.is_subset(&ids), "events lost in the outage");
    assert_eq!(
        ids.len(),
        hooks.len() + 1,
        "the webhooks' events and the run's start"
    );
    raises_before_clearings(&stream);

    let (_, s) = api.get("/api/status").await;
    let overruns = s["loop"]["overruns"].as_u64().unwrap();
    if s["loop"]["realtime"] == true {
        assert_eq!(
            overruns, 0,
            "the loop overran with the bus down: {}",
            s["loop"]
        );
    } else {
        // Without real-time scheduling a loaded machine alone can make a tick
        // late; the bus is then not what is measured.
        eprintln!("loop not real-time here: {overruns} overruns not asserted");
    }
    ws_task.abort();
    d.server.shutdown().await.unwrap();
}

/// The bus rows the daemon kept in its database: their event ids, in order.
fn outbox_ids(dir: &std::path::Path) -> Vec<String> {
    let db = rusqlite::Connection::open(dir.join(motorlab_server::store::DB_FILE)).unwrap();
    let mut stmt = db
        .prepare("SELECT msg_id FROM bus_events ORDER BY id")
        .unwrap();
    stmt.query_map([], |r| r.get(0))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bus_down_at_start_and_a_restart_meanwhile_lose_no_event() {
    // The server's address is taken, then it stops: nothing listens there.
    let mut server = blocking(NatsServer::start);
    blocking(|| server.stop());
    let url = server.url();
    let dir = tempfile::tempdir().unwrap();
    let s = || setup(&nats_toml(&url, "bench-1", ""));
    let first = start_on(s(), dir.path()).await.unwrap();
    let api = Api::of(&first);
    let b = poll("the daemon to report the bus down", WAIT, async || {
        let b = bus_status(&api).await;
        b["last_error"]
            .as_str()
            .is_some_and(|e| e.contains("cannot reach nats://127.0.0.1"))
            .then_some(b.clone())
            .ok_or(b.to_string())
    })
    .await;
    assert_eq!(b["state"], "connecting", "{b}");
    let metrics = api.text("/metrics").await;
    assert!(
        metrics.contains("\nmotorlab_bus_connected 0\n"),
        "{metrics}"
    );
    let (status, e) = api
        .send("POST", "/api/experiments", Some(&step_run(6.0).to_string()))
        .await;
    assert_eq!(status, 201, "{e}");
    let id = e["id"].as_i64().unwrap();
    let e = api.wait_final(id).await;
    assert_eq!(e["state"], "finished", "{e}");
    first.shutdown().await.unwrap();
    let kept = outbox_ids(dir.path());
    assert!(kept.len() >= 8, "the run's events are kept: {kept:?}");

    // A new daemon on the same storage, the bus still down: they still wait.
    let second = start_on(s(), dir.path()).await.unwrap();
    let api = Api::of(&second);
    let b = bus_status(&api).await;
    assert!(
        b["pending_events"].as_u64().unwrap() >= kept.len() as u64,
        "{b}"
    );

    blocking(|| server.restart());
    poll("the waiting events to reach the stream", WAIT, async || {
        let b = bus_status(&api).await;
        (b["state"] == "connected" && b["pending_events"] == 0)
            .then_some(())
            .ok_or(b.to_string())
    })
    .await;
    let metrics = api.text("/metrics").await;
    assert!(
        metrics.contains("\nmotorlab_bus_connected 1\n"),
        "{metrics}"
    );
    let stream = stream_of(&url, "bench-1");
    let ids: Vec<String> = stream
        .iter()
        .map(|m| m["msg_id"].as_str().unwrap().to_string())
        .collect();
    ids_once(&stream, "the stream");
    // In the order they happened; the second daemon's own end events after them.
    assert_eq!(
        ids[..kept.len()],
        kept[..],
        "the first daemon's events, in order"
    );
    assert_eq!(ids, outbox_ids(dir.path()), "every event of both daemons");
    second.shutdown().await.unwrap();
}

// The stream stored the last events, but the daemon died before it recorded their
// acknowledgements (here: those rows are set back to waiting, as a crash between
// the stream's answer and the database's commit leaves them). The next daemon
// sends them again under the same `Nats-Msg-Id`: the stream stores none twice, and
// answers with the sequences it gave them the first time, which the daemon records
// as resends.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_resent_after_a_lost_acknowledgement_are_stored_once() {
    const LOST: i64 = 3;
    let server = blocking(NatsServer::start);
    let url = server.url();
    let dir = tempfile::tempdir().unwrap();
    let s = || setup(&nats_toml(&url, "bench-1", ""));
    let first = start_on(s(), dir.path()).await.unwrap();
    let api = Api::of(&first);
    let (status, e) = api
        .send("POST", "/api/experiments", Some(&step_run(6.0).to_string()))
        .await;
    assert_eq!(status, 201, "{e}");
    let e = api.wait_final(e["id"].as_i64().unwrap()).await;
    assert_eq!(e["state"], "finished", "{e}");
    poll("every event to be acknowledged", WAIT, async || {
        let b = bus_status(&api).await;
        (b["pending_events"] == 0 && b["events_acked"].as_u64() > Some(LOST as u64))
            .then_some(())
            .ok_or(b.to_string())
    })
    .await;
    first.shutdown().await.unwrap();
    let before = stream_of(&url, "bench-1");
    let seq_of = |messages: &[Value]| -> BTreeMap<String, u64> {
        messages
            .iter()
            .map(|m| {
                (
                    m["msg_id"].as_str().unwrap().to_string(),
                    m["seq"].as_u64().unwrap(),
                )
            })
            .collect()
    };
    let db = rusqlite::Connection::open(dir.path().join(motorlab_server::store::DB_FILE)).unwrap();
    let lost: Vec<(String, u64)> = {
        let mut stmt = db
            .prepare("SELECT msg_id, stream_seq FROM bus_events ORDER BY id DESC LIMIT ?1")
            .unwrap();
        stmt.query_map([LOST], |r| Ok((r.get(0)?, r.get::<_, i64>(1)? as u64)))
            .unwrap()
            .collect::<Result<_, _>>()
            .unwrap()
    };
    let changed = db
        .execute(
            "UPDATE bus_events SET acked_ms = NULL, stream_seq = NULL, duplicate = NULL
             WHERE id IN (SELECT id FROM bus_events ORDER BY id DESC LIMIT ?1)",
            [LOST],
        )
        .unwrap();
    assert_eq!(changed as i64, LOST);
    drop(db);

    let second = start_on(s(), dir.path()).await.unwrap();
    let api = Api::of(&second);
    let b = poll("the resends to be acknowledged", WAIT, async || {
        let b = bus_status(&api).await;
        (b["pending_events"] == 0 && b["events_acked"].as_u64() >= Some(LOST as u64))
            .then_some(b.clone())
            .ok_or(b.to_string())
    })
    .await;
    assert_eq!(b["events_duplicate"], LOST, "{b}");
    second.shutdown().await.unwrap();
    let after = stream_of(&url, "bench-1");
    ids_once(&after, "the stream after the resends");
    // Nothing stored anew: the second daemon ran no experiment, so the stream is
    // as the first one left it.
    assert_eq!(
        seq_of(&after),
        seq_of(&before),
        "the stream after the resends"
    );
    let db = rusqlite::Connection::open(dir.path().join(motorlab_server::store::DB_FILE)).unwrap();
    for (msg_id, seq) in lost {
        let (again, duplicate): (i64, bool) = db
            .query_row(
                "SELECT stream_seq, duplicate FROM bus_events WHERE msg_id = ?1",
                [&msg_id],
                |r| Ok((r.get(0)?, r.get(1)?)),
            )
            .unwrap();
        assert_eq!(
            again as u64, seq,
            "{msg_id}: the sequence it was first stored at"
        );
        assert!(duplicate, "{msg_id}: recorded as a resend");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn refused_credentials_are_reported_and_the_daemon_runs_on() {
    let server = blocking(|| NatsServer::builder().user("bench", "s3cret").start());
    let extra = nats_toml(
        &server.url(),
        "bench-1",
        "user = \"bench\"\npassword = \"wrong\"",
    );
    let d = daemon_with(setup(&extra)).await;
    let api = d.api();
    let b = poll("the bus to refuse the credentials", WAIT, async || {
        let b = bus_status(&api).await;
        (b["state"] == "refused")
            .then_some(b.clone())
            .ok_or(b.to_string())
    })
    .await;
    let e = b["last_error"].as_str().unwrap();
    assert!(
        e.contains("authorization violation") && e.contains("nats.user and nats.password"),
        "{e}"
    );
    assert!(!e.contains("wrong"), "the password is shown: {e}");
    // The daemon serves and runs experiments all the same.
    let run = d.run(step_run(6.0)).await;
    assert_eq!(run["state"], "finished", "{run}");
    d.server.shutdown().await.unwrap();

    // The right ones: connected.
    let extra = nats_toml(
        &server.url(),
        "bench-1",
        "user = \"bench\"\npassword = \"s3cret\"",
    );
    let d = daemon_with(setup(&extra)).await;
    let api = d.api();
    poll("the bus to take the credentials", WAIT, async || {
        let b = bus_status(&api).await;
        (b["state"] == "connected")
            .then_some(())
            .ok_or(b.to_string())
    })
    .await;
    d.server.shutdown().await.unwrap();
}

#[test]
fn bad_nats_settings_are_one_clear_error_each() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text = std::fs::read_to_string(&path).unwrap();
    for (nats, key, says) in [
        (
            "url = \"http://127.0.0.1:4222\"\nbench = \"b\"",
            "nats.url",
            "nats:// or tls://",
        ),
        (
            "url = \"nats://127.0.0.1:4222/x\"\nbench = \"b\"",
            "nats.url",
            "one server",
        ),
        (
            "url = \"nats://127.0.0.1:4222\"\nbench = \"bench 1\"",
            "nats.bench",
            "letters, digits",
        ),
        (
            "url = \"nats://127.0.0.1:4222\"\nbench = \"a.b\"",
            "nats.bench",
            "letters, digits",
        ),
        (
            "url = \"nats://127.0.0.1:4222\"\nbench = \"b\"\nsubject_prefix = \"lab.x\"",
            "nats.subject_prefix",
            "letters",
        ),
        (
            "url = \"nats://127.0.0.1:4222\"\nbench = \"b\"\nuser = \"u\"",
            "nats.user",
            "needs nats.password",
        ),
        (
            "url = \"nats://127.0.0.1:4222\"\nbench = \"b\"\nsamples = \"some\"",
            "samples",
            "off",
        ),
        (
            "url = \"nats://127.0.0.1:4222\"\nbenches = \"b\"",
            "benches",
            "unknown field",
        ),
    ] {
        let e = motorlab_config::parse(&format!("{text}\n[nats]\n{nats}\n"), &path)
            .expect_err(nats)
            .to_string();
        assert!(e.contains(key) && e.contains(says), "{nats}: {e}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_status_heartbeat_the_bucket_and_the_samples_are_on_the_bus() {
    let server = blocking(NatsServer::start);
    let url = server.url();
    let status = blocking(|| Subscriber::start(&url, "motorlab.bench-1.status", &Auth::None));
    let samples = blocking(|| Subscriber::start(&url, "motorlab.bench-1.samples", &Auth::None));
    let d = daemon_with(paced(&nats_toml(
        &url,
        "bench-1",
        "status_interval_s = 0.5",
    )))
    .await;
    let beats = blocking(|| status.wait_for(3, WAIT));
    for b in &beats {
        let s = &b["data"];
        assert_eq!(s["type"], "status", "{s}");
        assert_eq!(s["bench"], "bench-1");
        assert_eq!(s["mode"], "monitoring");
        assert_eq!(s["loop"]["running"], true);
        assert_eq!(s["interval_s"], 0.5);
        assert_eq!(s["band"]["upper"], 0.05, "the configured band");
        assert_eq!(s["dashboard_url"], format!("http://{}/", d.server.addr));
    }
    let t: Vec<f64> = beats
        .iter()
        .map(|b| b["data"]["unix_ms"].as_f64().unwrap())
        .collect();
    assert!(t.windows(2).all(|w| w[1] > w[0]), "{t:?}");
    // A late viewer reads the bench's last status from the bucket (written with
    // the status: already there).
    let kv = blocking(|| nats::kv_entries(&url, "motorlab_benches", &Auth::None));
    assert_eq!(kv["bench-1"]["type"], "status", "{kv}");
    assert_eq!(kv["bench-1"]["bench"], "bench-1", "{kv}");

    // 20 Hz of min/max at a 5 ms period: 10 ticks a bucket, buckets back to back.
    let got = blocking(|| samples.wait_for(8, WAIT));
    let mut next = None;
    for m in &got {
        let s = &m["data"];
        assert_eq!(s["type"], "samples_minmax", "{s}");
        assert_eq!(s["ticks_per_bucket"], 10);
        let n = s["t_s"].as_array().unwrap().len() as u64;
        assert!((1..=5).contains(&n), "{s}");
        for (lo, hi) in s["r_min"]
            .as_array()
            .unwrap()
            .iter()
            .zip(s["r_max"].as_array().unwrap())
        {
            assert!(num(lo) <= num(hi), "{s}");
        }
        let first = s["first_tick"].as_u64().unwrap();
        if let Some(expected) = next {
            assert_eq!(first, expected, "a bucket missing between messages");
        }
        next = Some(first + n * 10);
    }
    d.server.shutdown().await.unwrap();
}

// With `[residual] latch = true`, an alarm whose residual is back in the band
// stays open until someone acknowledges it: the bench's status keeps it among its
// open alarms (what the lab view's tile shows), as the WebSocket's `hello` does,
// and drops it once it is acknowledged.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_latched_alarm_stays_in_the_status_until_acknowledged() {
    let server = blocking(NatsServer::start);
    let url = server.url();
    let status = blocking(|| Subscriber::start(&url, "motorlab.bench-1.status", &Auth::None));
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replacen("[residual]", "[residual]\nlatch = true", 1)
        .replacen("[loop]", "[loop]\npace = \"free\"", 1);
    let nats = nats_toml(&url, "bench-1", "status_interval_s = 0.2");
    let d = daemon_with(motorlab_config::parse(&format!("{text}\n{nats}"), &path).unwrap()).await;
    let e = d.run(step_run(6.0)).await;
    assert_eq!(e["state"], "finished", "{e}");
    // The run is over and every detector's condition has cleared; the episodes
    // are open, latched.
    let (_, page) = d.send("GET", "/api/alarms?state=open", None).await;
    let items = page["items"].as_array().unwrap();
    assert!(!items.is_empty(), "{page}");
    assert!(
        items.iter().all(|a| a["cleared_tick"].is_u64()),
        "each condition has cleared: {page}"
    );
    let open: BTreeSet<i64> = items.iter().map(|a| a["id"].as_i64().unwrap()).collect();
    let shown = |m: &Value| -> BTreeSet<i64> {
        m["data"]["open_alarms"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a["alarm_id"].as_i64().unwrap())
            .collect()
    };
    // The next status to arrive (each is sent after what came before it).
    let next_beat = || {
        let n = status.received().len();
        blocking(|| status.wait_for(n + 1, WAIT)).pop().unwrap()
    };
    let beat = next_beat();
    assert_eq!(
        shown(&beat),
        open,
        "the latched alarms in the status: {beat}"
    );

    let (code, acked) = d
        .send(
            "POST",
            "/api/alarms/ack",
            Some(json!({"by": "bench tester", "comment": "seen"})),
        )
        .await;
    assert_eq!(code, 200, "{acked}");
    poll(
        "a status without the acknowledged alarms",
        WAIT,
        async || {
            let m = next_beat();
            shown(&m).is_empty().then_some(()).ok_or(m.to_string())
        },
    )
    .await;
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_samples_are_the_websockets_frames() {
    let server = blocking(NatsServer::start);
    let url = server.url();
    let samples = blocking(|| Subscriber::start(&url, "motorlab.bench-1.samples", &Auth::None));
    let d = daemon_with(paced(&nats_toml(&url, "bench-1", "samples = \"full\""))).await;
    // A WebSocket client beside it, its samples frames by first tick: live ones
    // only (a since_tick ahead of the stream asks for no backfill, whose frames
    // are cut anew from the kept samples, not the ones broadcast).
    let (mut ws, _) = tokio_tungstenite::connect_async(format!(
        "ws://{}/ws?since_tick={}",
        d.server.addr,
        1u64 << 60
    ))
    .await
    .unwrap();
    let got = blocking(|| samples.wait_for(5, WAIT));
    let mut next = None;
    for m in &got {
        let s = &m["data"];
        assert_eq!(s["type"], "samples", "{s}");
        let first = s["first_tick"].as_u64().unwrap();
        let n = s["r"].as_array().unwrap().len() as u64;
        if let Some(expected) = next {
            assert_eq!(first, expected, "every tick, in order");
        }
        next = Some(first + n);
    }
    // Each bus message is the WebSocket's frame of the same ticks, field for field
    // (the client connected before the bus messages read: it has them all).
    let last = got.last().unwrap()["data"]["first_tick"].as_u64().unwrap();
    let mut frames = std::collections::HashMap::new();
    while !frames.contains_key(&last) {
        let m = tokio::time::timeout(WAIT, ws.next())
            .await
            .expect("the WebSocket's frames")
            .expect("the WebSocket open")
            .unwrap();
        let f: Value = serde_json::from_str(m.to_text().unwrap_or("")).unwrap_or(Value::Null);
        if f["type"] == "samples" {
            frames.insert(f["first_tick"].as_u64().unwrap(), f);
        }
    }
    for m in &got {
        let first = m["data"]["first_tick"].as_u64().unwrap();
        if let Some(f) = frames.get(&first) {
            assert_eq!(&m["data"], f, "the bus's message and the WebSocket's frame");
        } else {
            // Only before the client's first live frame (it connected a moment
            // after the bus's first message).
            assert!(
                frames.keys().all(|&k| k > first),
                "no frame for ticks from {first}"
            );
        }
    }
    assert!(frames.contains_key(&last));
    d.server.shutdown().await.unwrap();
}

/// A lab controller's request on `subject` (nats-py): the reply's JSON, or
/// `"no responders"` when no daemon takes the subject.
fn command(url: &str, subject: &str, token: Option<&str>, body: &Value) -> Value {
    let bearer = token.map(|t| format!("Bearer {t}"));
    let headers: Vec<(&str, &str)> = bearer
        .iter()
        .map(|b| ("Authorization", b.as_str()))
        .collect();
    let timeout = Duration::from_secs(10);
    blocking(|| {
        nats::request(
            url,
            &Auth::None,
            subject,
            &headers,
            &body.to_string(),
            timeout,
        )
    })
    .map_or(json!("no responders"), |m| m["data"].clone())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn experiment_commands_over_the_bus_are_checked_as_rest_checks_them() {
    const TOKEN: &str = "lab-controller-token-0123456789";
    let server = blocking(NatsServer::start);
    let url = server.url();
    let on = daemon_with(setup(
        &format!("{}commands = true\n", nats_toml(&url, "bench-1", "")).replacen(
            "[nats]",
            &format!("[server]\ntoken = \"{TOKEN}\"\n\n[nats]"),
            1,
        ),
    ))
    .await;
    let off = daemon_with(setup(&nats_toml(&url, "bench-2", ""))).await;
    poll("both benches on the bus", WAIT, async || {
        let (a, b) = (bus_status(&on.api()).await, bus_status(&off.api()).await);
        (a["state"] == "connected" && b["state"] == "connected")
            .then_some(())
            .ok_or(format!("{a} {b}"))
    })
    .await;
    // The command task subscribes after the connection: wait for it, or the first
    // request could find no responder.
    blocking(|| server.wait_subscribed("motorlab.bench-1.cmd.experiment", 1, WAIT));
    let run = step_run(3.0);
    // Off by default: nobody answers on bench-2's subject.
    let r = command(&url, "motorlab.bench-2.cmd.experiment", Some(TOKEN), &run);
    assert_eq!(r, "no responders");
    // The token is REST's: without it, or with another, 401 and nothing queued.
    for token in [None, Some("not-the-token-of-this-bench")] {
        let r = command(&url, "motorlab.bench-1.cmd.experiment", token, &run);
        assert_eq!(r["status"], 401, "{r}");
        assert_eq!(r["body"]["error"], "unauthorized", "{r}");
    }
    // A bad schedule gets REST's 422 naming the key.
    let r = command(
        &url,
        "motorlab.bench-1.cmd.experiment",
        Some(TOKEN),
        &json!({"duration_s": -1}),
    );
    assert_eq!(r["status"], 422, "{r}");
    assert!(
        r["body"]["field"]
            .as_str()
            .is_some_and(|f| f.contains("duration_s")),
        "{r}"
    );
    let (_, list) = on.api().get("/api/experiments").await;
    assert_eq!(list["items"].as_array().map(Vec::len), Some(0), "{list}");
    // With it: queued, as REST queues it, and run.
    let r = command(&url, "motorlab.bench-1.cmd.experiment", Some(TOKEN), &run);
    assert_eq!(r["status"], 201, "{r}");
    let id = r["body"]["id"].as_i64().unwrap();
    let e = on.api().wait_final(id).await;
    assert_eq!(e["state"], "finished", "{e}");
    assert_eq!(e["schedule"], r["body"]["schedule"]);
    on.server.shutdown().await.unwrap();
    off.server.shutdown().await.unwrap();
}

/// The lab's shipped `config/nats/auth.conf`, with these passwords.
fn shipped_lab_server() -> NatsServer {
    let auth = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/nats/auth.conf");
    blocking(|| {
        NatsServer::builder()
            .include(&auth.canonicalize().unwrap())
            .env("MOTORLAB_NATS_BENCH_PASSWORD", "bench-secret")
            .env("MOTORLAB_NATS_VIEWER_PASSWORD", "viewer-secret")
            .env("MOTORLAB_NATS_CONTROLLER_PASSWORD", "controller-secret")
            .start()
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_shipped_permissions_let_a_bench_publish_and_a_viewer_only_read() {
    let server = shipped_lab_server();
    let url = server.url();
    const TOKEN: &str = "lab-controller-token-0123456789";
    let receiver = Receiver::start().await;
    let extra = format!(
        "[server]\ntoken = \"{TOKEN}\"\n\n{}{}",
        receiver.config_for(&motorlab_config::WEBHOOK_EVENTS),
        // One status a minute: the bucket's history (5 revisions) then still holds
        // every write made while the viewer tries its own below. Commands on, so
        // that only the permissions keep a viewer's command out.
        nats_toml(
            &url,
            "bench-1",
            "user = \"bench\"\npassword = \"bench-secret\"\nstatus_interval_s = 60\ncommands = true"
        )
    );
    let d = daemon_with(setup(&extra)).await;
    blocking(|| server.wait_subscribed("motorlab.bench-1.cmd.experiment", 1, WAIT));
    // The controller may command: its run is queued, as REST would queue it.
    let r = blocking(|| {
        nats::request(
            &url,
            &Auth::user("controller", "controller-secret"),
            "motorlab.bench-1.cmd.experiment",
            &[("Authorization", &format!("Bearer {TOKEN}"))],
            &step_run(6.0).to_string(),
            WAIT,
        )
    })
    .expect("the bench answers the controller");
    assert_eq!(r["data"]["status"], 201, "{r}");
    // The bench creates the stream and the bucket, and the run's events all land.
    let e = d
        .api()
        .wait_final(r["data"]["body"]["id"].as_i64().unwrap())
        .await;
    assert_eq!(e["state"], "finished", "{e}");
    settled(&d.api(), &receiver).await;
    let b = bus_status(&d.api()).await;
    assert_eq!(b["event_failures"], 0, "{b}");
    assert!(b["last_error"].is_null(), "{b}");

    let viewer = Auth::user("viewer", "viewer-secret");
    // A viewer reads the stream and the bucket...
    let stream = blocking(|| nats::read_stream(&url, "motorlab_events", &viewer));
    assert_eq!(
        ids_once(&stream, "the stream").len(),
        webhook_ids(&receiver).len() + 1
    );
    let kv = blocking(|| nats::kv_entries(&url, "motorlab_benches", &viewer));
    assert_eq!(kv["bench-1"]["bench"], "bench-1", "{kv}");
    // ...and may change nothing: a forged alarm is dropped by the server (a core
    // publish gets no answer: the stream, read below, shows it did not land)...
    blocking(|| {
        nats::python(
            &url,
            &viewer,
            "await nc.publish('motorlab.bench-1.alarm', b'{}'); await nc.flush()",
        )
    });
    // ...and no bucket write, deletion or command gets through: whatever the
    // client says (a denied publish is only reported asynchronously, so a write
    // that waits for its acknowledgement just times out), nothing changed.
    for code in [
        "kv = await js.key_value('motorlab_benches'); await kv.put('bench-1', b'{}')",
        "await js.delete_stream('motorlab_events')",
        "await js.purge_stream('motorlab_events')",
    ] {
        let _ = blocking(|| nats::try_python(&url, &viewer, code));
    }
    // A viewer's command, with the bench's own token: the server drops it (no
    // reply comes; the list of runs below shows that none was queued).
    let _ = blocking(|| {
        nats::try_python(
            &url,
            &viewer,
            &format!(
                "await nc.request('motorlab.bench-1.cmd.experiment', b'{{\"duration_s\": 1}}', timeout=3, headers={{'Authorization': 'Bearer {TOKEN}'}})"
            ),
        )
    });
    let writes = blocking(|| nats::read_stream(&url, "KV_motorlab_benches", &viewer));
    assert!(!writes.is_empty());
    for w in &writes {
        assert_eq!(
            w["data"]["type"], "status",
            "the viewer wrote the bucket: {w}"
        );
    }
    let (_, list) = d.api().get("/api/experiments").await;
    assert_eq!(
        list["items"].as_array().map(Vec::len),
        Some(1),
        "a viewer queued a run (the controller's only): {list}"
    );
    let after = blocking(|| nats::read_stream(&url, "motorlab_events", &viewer));
    assert_eq!(after.len(), stream.len(), "the viewer changed the stream");
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_stream_is_made_with_the_configured_limits_and_a_foreign_one_is_reported() {
    // Made by the first daemon: file storage, the bench subjects, [nats]'s limits.
    let server = blocking(NatsServer::start);
    let extra = "stream_max_age_h = 48\nstream_max_bytes = 2097152\nduplicate_window_s = 90\nsamples = \"off\"\nstatus_interval_s = 0.2";
    let d = daemon_with(setup(&nats_toml(&server.url(), "bench-1", extra))).await;
    let api = d.api();
    let b = poll(
        "the stream ready and three statuses sent",
        WAIT,
        async || {
            let b = bus_status(&api).await;
            (b["stream_ready"] == true && b["status_sent"].as_u64() >= Some(3))
                .then_some(b.clone())
                .ok_or(b.to_string())
        },
    )
    .await;
    // samples = "off": the heartbeat went out three times, not one samples message.
    assert_eq!(b["samples_sent"], 0, "{b}");
    let config =
        blocking(|| server.stream("motorlab_events")).expect("the stream")["config"].clone();
    assert_eq!(config["storage"], "file", "{config}");
    assert_eq!(
        config["subjects"],
        json!(["motorlab.*.alarm", "motorlab.*.experiment"])
    );
    assert_eq!(config["max_age"], 48 * 3600 * 1_000_000_000_u64, "{config}");
    assert_eq!(config["max_bytes"], 2_097_152, "{config}");
    assert_eq!(
        config["duplicate_window"],
        90 * 1_000_000_000_u64,
        "{config}"
    );
    d.server.shutdown().await.unwrap();

    // A stream of that name that does not take this bench's subjects: the daemon
    // says so, and sends nothing there.
    let other = blocking(NatsServer::start);
    blocking(|| {
        nats::python(
            &other.url(),
            &Auth::None,
            "await js.add_stream(name='motorlab_events', subjects=['elsewhere.>'])",
        )
    });
    let d = daemon_with(setup(&nats_toml(&other.url(), "bench-1", ""))).await;
    let api = d.api();
    let b = poll("the foreign stream reported", WAIT, async || {
        let b = bus_status(&api).await;
        b["last_error"]
            .as_str()
            .is_some_and(|e| e.contains("does not take motorlab.bench-1.alarm"))
            .then_some(b.clone())
            .ok_or(b.to_string())
    })
    .await;
    assert_eq!(b["stream_ready"], false, "{b}");
    assert!(
        b["last_error"].as_str().unwrap().contains("elsewhere.>"),
        "{b}"
    );
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_without_a_token_are_refused_at_start() {
    // The file's check passed (it had a token); the daemon is started without
    // one, as a program may start it: one error, nothing started.
    let mut s = setup(&format!(
        "[server]\ntoken = \"a-token-of-sixteen-or-more\"\n\n{}commands = true\n",
        nats_toml("nats://127.0.0.1:4222", "bench-1", "")
    ));
    s.config.server.token = None;
    let dir = tempfile::tempdir().unwrap();
    let e = start_on(s, dir.path())
        .await
        .expect_err("started without a token");
    assert!(
        e.to_string()
            .starts_with("nats.commands = true needs a token"),
        "{e}"
    );
}
