//! The webhook outbox against a local receiver on 127.0.0.1: signatures, retries,
//! `Retry-After`, 4xx and 410 handling, event filters, manual replay, and pending
//! deliveries surviving a restart while the receiver is down.
//!
//! Every wait is bounded in time (and so in polls); only lower bounds are asserted
//! on timings.

use std::collections::{HashSet, VecDeque};
use std::net::SocketAddr;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use axum::Router;
use axum::body::Bytes;
use axum::extract::State;
use axum::http::{HeaderMap, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::post;
use motorlab_config::WebhookSection;
use motorlab_server::webhook::{
    self, Delivery, DeliveryState, Outbox, WebhookError, run_deliverer,
};
use serde_json::json;
use tokio::sync::watch;
use tokio::task::JoinHandle;

/// The Standard Webhooks example secret.
const SECRET: &str = "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw";
/// Longest wait (a failure bound, generous for a loaded machine) for anything
/// expected to happen within about a second.
const WAIT: Duration = Duration::from_secs(60);

// ---------------------------------------------------------------- receiver

#[derive(Debug, Clone)]
struct Received {
    at: Instant,
    id: String,
    timestamp: String,
    signature: String,
    body: Bytes,
}

#[derive(Debug, Clone)]
struct Reply {
    status: u16,
    headers: Vec<(&'static str, &'static str)>,
}

fn reply(status: u16) -> Reply {
    Reply {
        status,
        headers: Vec::new(),
    }
}

#[derive(Default)]
struct Shared {
    log: Mutex<Vec<Received>>,
    /// Answers in order; 200 once it runs out.
    script: Mutex<VecDeque<Reply>>,
}

/// A webhook receiver that records every request and answers from a script.
struct Receiver {
    addr: SocketAddr,
    shared: Arc<Shared>,
    task: JoinHandle<()>,
}

impl Receiver {
    async fn start(script: Vec<Reply>) -> Receiver {
        Receiver::start_at("127.0.0.1:0".parse().expect("address"), script).await
    }

    async fn start_at(addr: SocketAddr, script: Vec<Reply>) -> Receiver {
        let shared = Arc::new(Shared {
            log: Mutex::new(Vec::new()),
            script: Mutex::new(script.into()),
        });
        let listener = tokio::net::TcpListener::bind(addr)
            .await
            .expect("bind the receiver");
        let addr = listener.local_addr().expect("receiver address");
        let app = Router::new()
            .route("/hook", post(hook))
            .with_state(Arc::clone(&shared));
        let task = tokio::spawn(async move {
            let _ = axum::serve(listener, app).await;
        });
        Receiver { addr, shared, task }
    }

    fn url(&self) -> String {
        format!("http://{}/hook", self.addr)
    }

    fn received(&self) -> Vec<Received> {
        self.shared.log.lock().expect("receiver log").clone()
    }
}

impl Drop for Receiver {
    fn drop(&mut self) {
        self.task.abort();
    }
}

async fn hook(State(shared): State<Arc<Shared>>, headers: HeaderMap, body: Bytes) -> Response {
    let header = |name: &str| {
        headers
            .get(name)
            .and_then(|v| v.to_str().ok())
            .unwrap_or("")
            .to_string()
    };
    shared.log.lock().expect("receiver log").push(Received {
        at: Instant::now(),
        id: header("webhook-id"),
        timestamp: header("webhook-timestamp"),
        signature: header("webhook-signature"),
        body,
    });
    let next = shared.script.lock().expect("receiver script").pop_front();
    let next = next.unwrap_or_else(|| reply(200));
    let status = StatusCode::from_u16(next.status).expect("scripted status");
    let mut response = (status, "scripted answer").into_response();
    for (name, value) in next.headers {
        response
            .headers_mut()
            .insert(name, HeaderValue::from_static(value));
    }
    response
}

// ---------------------------------------------------------------- outbox harness

fn endpoint(url: &str, events: &[&str]) -> WebhookSection {
    WebhookSection {
        url: url.to_string(),
        secret: SECRET.to_string(),
        events: events.iter().map(|e| e.to_string()).collect(),
        detectors: None,
        timeout_s: 2.0,
    }
}

const ALL: &[&str] = &["alarm.raised", "alarm.cleared", "experiment.finished"];

/// An outbox with its deliverer running.
struct Running {
    outbox: Arc<Outbox>,
    stop: watch::Sender<bool>,
    task: JoinHandle<()>,
}

impl Running {
    fn start(db: &Path, endpoints: &[WebhookSection]) -> Running {
        let outbox = Arc::new(Outbox::open(db, endpoints).expect("open the outbox"));
        Running::with(outbox)
    }

    fn with(outbox: Arc<Outbox>) -> Running {
        let (stop, rx) = watch::channel(false);
        let task = tokio::spawn(run_deliverer(Arc::clone(&outbox), rx));
        Running { outbox, stop, task }
    }

    /// Stops the deliverer and waits until it has returned (its in-flight attempts
    /// recorded), then hands back the outbox.
    async fn stop(self) -> Arc<Outbox> {
        let _ = self.stop.send(true);
        tokio::time::timeout(WAIT, self.task)
            .await
            .expect("deliverer stops in time")
            .expect("deliverer task");
        self.outbox
    }
}

async fn wait_for<T>(what: &str, limit: Duration, mut probe: impl FnMut() -> Option<T>) -> T {
    let deadline = Instant::now() + limit;
    loop {
        if let Some(v) = probe() {
            return v;
        }
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

fn delivery(outbox: &Outbox, id: i64) -> Delivery {
    outbox
        .delivery(id)
        .expect("read the delivery")
        .expect("delivery exists")
}

async fn wait_state(outbox: &Outbox, id: i64, state: DeliveryState) -> Delivery {
    wait_for(&format!("delivery {id} to be {state:?}"), WAIT, || {
        let d = delivery(outbox, id);
        (d.state == state).then_some(d)
    })
    .await
}

async fn wait_received(receiver: &Receiver, n: usize) -> Vec<Received> {
    wait_for(&format!("{n} requests at the receiver"), WAIT, || {
        let got = receiver.received();
        (got.len() >= n).then_some(got)
    })
    .await
}

fn now_s() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .expect("clock after 1970")
        .as_secs() as i64
}

fn verifies(r: &Received) -> bool {
    let ts: i64 = r.timestamp.parse().expect("numeric webhook-timestamp");
    webhook::verify(SECRET, &r.id, ts, &r.body, &r.signature, now_s(), 300)
}

fn only_id(ids: Vec<i64>) -> i64 {
    assert_eq!(ids.len(), 1, "one subscribed endpoint: {ids:?}");
    ids[0]
}

// ---------------------------------------------------------------- tests

#[test]
fn sign_and_verify() {
    let body = br#"{"type":"alarm.raised"}"#;
    let sig = webhook::sign(SECRET, "msg_1", 1_700_000_000, body).expect("sign");
    assert!(sig.starts_with("v1,"), "{sig}");
    assert!(webhook::verify(
        SECRET,
        "msg_1",
        1_700_000_000,
        body,
        &sig,
        1_700_000_010,
        300
    ));
    // A tampered body, id or timestamp, or another secret, does not verify.
    let tampered = br#"{"type":"alarm.cleared"}"#;
    assert!(!webhook::verify(
        SECRET,
        "msg_1",
        1_700_000_000,
        tampered,
        &sig,
        1_700_000_010,
        300
    ));
    assert!(!webhook::verify(
        SECRET,
        "msg_2",
        1_700_000_000,
        body,
        &sig,
        1_700_000_010,
        300
    ));
    assert!(!webhook::verify(
        SECRET,
        "msg_1",
        1_700_000_001,
        body,
        &sig,
        1_700_000_010,
        300
    ));
    let other = "whsec_c2VjcmV0LXR3by1zZWNyZXQtdHdv";
    assert!(!webhook::verify(
        other,
        "msg_1",
        1_700_000_000,
        body,
        &sig,
        1_700_000_010,
        300
    ));
    // Outside the tolerance, even a good signature is refused (replay protection).
    assert!(!webhook::verify(
        SECRET,
        "msg_1",
        1_700_000_000,
        body,
        &sig,
        1_700_000_400,
        300
    ));
    // Several signatures (key rotation): one good one suffices.
    let rotated = format!("v1,AAAA {sig}");
    assert!(webhook::verify(
        SECRET,
        "msg_1",
        1_700_000_000,
        body,
        &rotated,
        1_700_000_000,
        300
    ));
    assert!(!webhook::verify(
        SECRET,
        "msg_1",
        1_700_000_000,
        body,
        "v1,AAAA",
        1_700_000_000,
        300
    ));
    // The Standard Webhooks test vector.
    assert_eq!(
        webhook::sign(
            SECRET,
            "msg_p5jXN8AQM9LWM0D4loKWxJek",
            1_614_265_330,
            br#"{"test": 2432232314}"#
        )
        .expect("sign"),
        "v1,g0hM9SsE+OTPJTGt/tmIKtSyZlE3uFJELVlNIOLJ1OE="
    );
    assert!(matches!(
        webhook::sign("whsec_!!not base64!!", "msg_1", 0, body),
        Err(WebhookError::Secret(_))
    ));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn delivers_a_signed_event_promptly() {
    let dir = tempfile::tempdir().expect("tempdir");
    let receiver = Receiver::start(Vec::new()).await;
    let run = Running::start(&dir.path().join("m.db"), &[endpoint(&receiver.url(), ALL)]);

    let t0 = Instant::now();
    let id = only_id(
        run.outbox
            .enqueue(
                "alarm.raised",
                json!({"tick": 42, "side": "upper", "residual": 0.31}),
            )
            .expect("enqueue"),
    );
    let got = wait_received(&receiver, 1).await;
    eprintln!("enqueue -> first attempt: {:?}", got[0].at - t0);

    let r = &got[0];
    assert!(r.id.starts_with("msg_"), "{}", r.id);
    assert!(verifies(r), "signature verifies");
    let mut tampered = r.body.to_vec();
    tampered.extend_from_slice(b" ");
    let ts: i64 = r.timestamp.parse().expect("timestamp");
    assert!(!webhook::verify(
        SECRET,
        &r.id,
        ts,
        &tampered,
        &r.signature,
        now_s(),
        300
    ));
    assert!((now_s() - ts).abs() <= 5, "timestamp of the attempt");

    let body: serde_json::Value = serde_json::from_slice(&r.body).expect("JSON body");
    assert_eq!(body["type"], "alarm.raised");
    assert_eq!(
        body["data"],
        json!({"tick": 42, "side": "upper", "residual": 0.31})
    );
    let stamp = body["timestamp"].as_str().expect("timestamp string");
    assert!(
        stamp.ends_with('Z') && stamp.len() == 24 && &stamp[10..11] == "T",
        "{stamp}"
    );

    let d = wait_state(&run.outbox, id, DeliveryState::Delivered).await;
    assert_eq!(d.webhook_id, r.id);
    assert_eq!(d.attempts, 1);
    assert_eq!(d.last_status, Some(200));
    assert_eq!(d.url, receiver.url());
    assert_eq!(d.event_type, "alarm.raised");
    assert!(d.delivered_ms.is_some() && d.next_attempt_ms.is_none());
    assert_eq!(run.outbox.pending().expect("pending"), 0);
    let stats = run.outbox.stats();
    assert_eq!((stats.delivered, stats.attempts, stats.retried), (1, 1, 0));
    let json = serde_json::to_value(&d).expect("Delivery serializes");
    assert_eq!(json["state"], "delivered");
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_503_is_retried_with_the_same_webhook_id() {
    let dir = tempfile::tempdir().expect("tempdir");
    let receiver = Receiver::start(vec![reply(503), reply(200)]).await;
    let run = Running::start(&dir.path().join("m.db"), &[endpoint(&receiver.url(), ALL)]);

    let id = only_id(
        run.outbox
            .enqueue("alarm.cleared", json!({"tick": 7}))
            .expect("enqueue"),
    );
    let d = wait_state(&run.outbox, id, DeliveryState::Delivered).await;
    assert_eq!(d.attempts, 2);
    assert_eq!(d.last_status, Some(200));
    let got = receiver.received();
    assert_eq!(got.len(), 2);
    assert_eq!(got[0].id, got[1].id, "webhook-id stable across retries");
    assert_eq!(got[0].body, got[1].body);
    assert!(got.iter().all(verifies), "every attempt is signed");
    let stats = run.outbox.stats();
    assert_eq!((stats.delivered, stats.attempts, stats.retried), (1, 2, 1));
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_429_waits_for_retry_after() {
    let dir = tempfile::tempdir().expect("tempdir");
    let throttled = Reply {
        status: 429,
        headers: vec![("retry-after", "1")],
    };
    let receiver = Receiver::start(vec![throttled, reply(200)]).await;
    let run = Running::start(&dir.path().join("m.db"), &[endpoint(&receiver.url(), ALL)]);

    let id = only_id(
        run.outbox
            .enqueue("alarm.raised", json!({}))
            .expect("enqueue"),
    );
    let d = wait_state(&run.outbox, id, DeliveryState::Delivered).await;
    assert_eq!(d.attempts, 2);
    let got = receiver.received();
    assert_eq!(got.len(), 2);
    let gap = got[1].at - got[0].at;
    assert!(
        gap >= Duration::from_millis(900),
        "Retry-After: 1 honoured, waited {gap:?}"
    );
    assert_eq!(got[0].id, got[1].id);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_400_fails_without_retry() {
    let dir = tempfile::tempdir().expect("tempdir");
    let receiver = Receiver::start(vec![reply(400)]).await;
    let run = Running::start(&dir.path().join("m.db"), &[endpoint(&receiver.url(), ALL)]);

    let id = only_id(
        run.outbox
            .enqueue("experiment.finished", json!({"id": 3}))
            .expect("enqueue"),
    );
    let d = wait_state(&run.outbox, id, DeliveryState::Failed).await;
    assert_eq!(d.attempts, 1);
    assert_eq!(d.last_status, Some(400));
    let error = d.last_error.expect("an error is logged");
    assert!(error.contains("400"), "{error}");
    assert!(d.next_attempt_ms.is_none());
    assert_eq!(run.outbox.pending().expect("pending"), 0);
    // Longer than the first backoff step: no second attempt comes.
    tokio::time::sleep(Duration::from_millis(1500)).await;
    assert_eq!(receiver.received().len(), 1, "no retry after a 400");
    assert_eq!(run.outbox.stats().failed, 1);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_410_disables_the_endpoint_for_good() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("m.db");
    let gone = Receiver::start(vec![reply(410)]).await;
    let fine = Receiver::start(Vec::new()).await;
    let endpoints = [endpoint(&gone.url(), ALL), endpoint(&fine.url(), ALL)];
    let run = Running::start(&db, &endpoints);

    let ids = run
        .outbox
        .enqueue("alarm.raised", json!({"n": 1}))
        .expect("enqueue");
    assert_eq!(ids.len(), 2);
    let d = wait_state(&run.outbox, ids[0], DeliveryState::Disabled).await;
    assert_eq!(d.last_status, Some(410));
    wait_state(&run.outbox, ids[1], DeliveryState::Delivered).await;

    // Later events: nothing more for the disabled endpoint, the other one still gets them.
    let later = run
        .outbox
        .enqueue("alarm.cleared", json!({"n": 2}))
        .expect("enqueue");
    assert_eq!(
        delivery(&run.outbox, later[0]).state,
        DeliveryState::Disabled
    );
    wait_state(&run.outbox, later[1], DeliveryState::Delivered).await;
    assert!(matches!(
        run.outbox.retry(later[0]),
        Err(WebhookError::EndpointDisabled(_))
    ));
    tokio::time::sleep(Duration::from_millis(500)).await;
    assert_eq!(gone.received().len(), 1, "nothing sent after the 410");
    assert_eq!(fine.received().len(), 2);
    assert_eq!(run.outbox.stats().disabled_endpoints, 1);
    drop(run.stop().await);

    // Still disabled after a restart.
    let run = Running::start(&db, &endpoints);
    let again = run
        .outbox
        .enqueue("alarm.raised", json!({"n": 3}))
        .expect("enqueue");
    assert_eq!(
        delivery(&run.outbox, again[0]).state,
        DeliveryState::Disabled
    );
    wait_state(&run.outbox, again[1], DeliveryState::Delivered).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_eq!(gone.received().len(), 1, "still nothing after a restart");
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_are_filtered_per_endpoint() {
    let dir = tempfile::tempdir().expect("tempdir");
    let alarms = Receiver::start(Vec::new()).await;
    let results = Receiver::start(Vec::new()).await;
    let run = Running::start(
        &dir.path().join("m.db"),
        &[
            endpoint(&alarms.url(), &["alarm.raised"]),
            endpoint(&results.url(), &["experiment.finished"]),
        ],
    );

    let a = only_id(
        run.outbox
            .enqueue("alarm.raised", json!({}))
            .expect("enqueue"),
    );
    let r = only_id(
        run.outbox
            .enqueue("experiment.finished", json!({"id": 1}))
            .expect("enqueue"),
    );
    assert!(
        run.outbox
            .enqueue("alarm.cleared", json!({}))
            .expect("enqueue")
            .is_empty()
    );
    assert!(matches!(
        run.outbox.enqueue("alarm.exploded", json!({})),
        Err(WebhookError::UnknownEvent(_))
    ));
    assert_eq!(delivery(&run.outbox, a).url, alarms.url());
    assert_eq!(delivery(&run.outbox, r).url, results.url());
    wait_state(&run.outbox, a, DeliveryState::Delivered).await;
    wait_state(&run.outbox, r, DeliveryState::Delivered).await;
    tokio::time::sleep(Duration::from_millis(300)).await;
    let type_of = |got: &Received| {
        let v: serde_json::Value = serde_json::from_slice(&got.body).expect("JSON");
        v["type"].as_str().unwrap_or_default().to_string()
    };
    let got_a = alarms.received();
    let got_r = results.received();
    assert_eq!(got_a.len(), 1);
    assert_eq!(got_r.len(), 1);
    assert_eq!(type_of(&got_a[0]), "alarm.raised");
    assert_eq!(type_of(&got_r[0]), "experiment.finished");
    run.stop().await;
}

// An endpoint with `detectors` gets only those detectors' alarm events (raise,
// clearing, acknowledgement, diagnosis: each names its detector); other events
// are not filtered. The deliveries an enqueue makes are the proof: one per
// endpoint that takes the event.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn alarm_events_are_filtered_by_detector() {
    let dir = tempfile::tempdir().expect("tempdir");
    let all = Receiver::start(Vec::new()).await;
    let band = Receiver::start(Vec::new()).await;
    let events = ["alarm.raised", "alarm.diagnosed", "experiment.finished"];
    let band_only = WebhookSection {
        detectors: Some(vec!["band".to_string(), "validity".to_string()]),
        ..endpoint(&band.url(), &events)
    };
    let run = Running::start(
        &dir.path().join("m.db"),
        &[endpoint(&all.url(), &events), band_only],
    );
    let urls = |ids: Vec<i64>| -> Vec<String> {
        let mut u: Vec<String> = ids
            .iter()
            .map(|&id| delivery(&run.outbox, id).url)
            .collect();
        u.sort();
        u
    };
    let mut both = vec![all.url(), band.url()];
    both.sort();
    let enqueue =
        |kind: &str, data: serde_json::Value| run.outbox.enqueue(kind, data).expect("enqueue");
    assert_eq!(
        urls(enqueue("alarm.raised", json!({"detector": "ramp"}))),
        [all.url()]
    );
    assert_eq!(
        urls(enqueue("alarm.raised", json!({"detector": "band"}))),
        both
    );
    assert_eq!(
        urls(enqueue(
            "alarm.diagnosed",
            json!({"id": 3, "detector": "cusum"})
        )),
        [all.url()]
    );
    assert_eq!(
        urls(enqueue(
            "alarm.diagnosed",
            json!({"id": 4, "detector": "validity"})
        )),
        both
    );
    assert_eq!(urls(enqueue("experiment.finished", json!({"id": 1}))), both);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn retry_replays_a_delivered_message() {
    let dir = tempfile::tempdir().expect("tempdir");
    let receiver = Receiver::start(Vec::new()).await;
    let run = Running::start(&dir.path().join("m.db"), &[endpoint(&receiver.url(), ALL)]);

    let id = only_id(
        run.outbox
            .enqueue("alarm.raised", json!({"k": 1}))
            .expect("enqueue"),
    );
    wait_state(&run.outbox, id, DeliveryState::Delivered).await;
    assert!(run.outbox.retry(id).expect("retry"));
    let got = wait_received(&receiver, 2).await;
    assert_eq!(got[0].id, got[1].id, "a replay keeps the webhook-id");
    assert!(got.iter().all(verifies));
    let d = wait_for("the replay to be recorded", WAIT, || {
        let d = delivery(&run.outbox, id);
        (d.state == DeliveryState::Delivered && d.attempts == 2).then_some(d)
    })
    .await;
    assert_eq!(d.webhook_id, got[0].id);
    assert!(!run.outbox.retry(987_654).expect("retry of no delivery"));
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pending_counts_the_queue_and_the_log_pages() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("m.db");
    let receiver = Receiver::start(Vec::new()).await;
    let endpoints = [endpoint(&receiver.url(), ALL)];
    // No deliverer yet: everything stays pending.
    let outbox = Arc::new(Outbox::open(&db, &endpoints).expect("open"));
    let mut ids = Vec::new();
    for n in 0..3 {
        ids.push(only_id(
            outbox
                .enqueue("alarm.raised", json!({"n": n}))
                .expect("enqueue"),
        ));
    }
    assert_eq!(outbox.pending().expect("pending"), 3);
    let log = outbox.deliveries(10, 0).expect("log");
    assert_eq!(
        log.iter().map(|d| d.id).collect::<Vec<_>>(),
        vec![ids[2], ids[1], ids[0]]
    );
    assert!(
        log.iter()
            .all(|d| d.state == DeliveryState::Pending && d.attempts == 0)
    );
    let page = outbox.deliveries(1, 1).expect("log page");
    assert_eq!(page.len(), 1);
    assert_eq!(page[0].id, ids[1]);
    // Distinct events get distinct webhook-ids.
    let distinct: HashSet<_> = log.iter().map(|d| d.webhook_id.clone()).collect();
    assert_eq!(distinct.len(), 3);

    let run = Running::with(outbox);
    wait_for("an empty queue", WAIT, || {
        (run.outbox.pending().ok() == Some(0)).then_some(())
    })
    .await;
    assert_eq!(wait_received(&receiver, 3).await.len(), 3);
    run.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn pending_deliveries_survive_a_restart_while_the_receiver_is_down() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("m.db");
    // A port with nothing listening on it: attempts are refused at once.
    let addr = {
        let probe = std::net::TcpListener::bind("127.0.0.1:0").expect("probe port");
        probe.local_addr().expect("probe address")
    };
    let endpoints = [endpoint(&format!("http://{addr}/hook"), ALL)];

    let run = Running::start(&db, &endpoints);
    let mut ids = Vec::new();
    for n in 0..5 {
        let event = if n % 2 == 0 {
            "alarm.raised"
        } else {
            "alarm.cleared"
        };
        ids.push(only_id(
            run.outbox.enqueue(event, json!({"n": n})).expect("enqueue"),
        ));
    }
    // Down for a while: every delivery fails twice (first attempt, one retry).
    wait_for("two failed attempts each", WAIT, || {
        ids.iter()
            .all(|&id| {
                let d = delivery(&run.outbox, id);
                d.state == DeliveryState::Pending && d.attempts >= 2 && d.last_error.is_some()
            })
            .then_some(())
    })
    .await;
    let msg_ids: HashSet<String> = ids
        .iter()
        .map(|&id| delivery(&run.outbox, id).webhook_id)
        .collect();
    assert_eq!(msg_ids.len(), 5);
    // "Restart": the deliverer stops (it waits for its in-flight attempts, which are
    // refused at once, so none is left half-done) and the outbox is dropped.
    let outbox = run.stop().await;
    assert_eq!(
        Arc::strong_count(&outbox),
        1,
        "nothing else holds the outbox"
    );
    drop(outbox);

    let run = Running::start(&db, &endpoints);
    assert_eq!(
        run.outbox.pending().expect("pending"),
        5,
        "the queue was persisted"
    );
    let receiver = Receiver::start_at(addr, Vec::new()).await;
    wait_for("every delivery delivered", Duration::from_secs(60), || {
        ids.iter()
            .all(|&id| delivery(&run.outbox, id).state == DeliveryState::Delivered)
            .then_some(())
    })
    .await;
    // Give a stray duplicate the chance to show up before counting.
    tokio::time::sleep(Duration::from_millis(300)).await;
    let got = receiver.received();
    let seen: HashSet<String> = got.iter().map(|r| r.id.clone()).collect();
    assert_eq!(seen, msg_ids, "every message arrived");
    assert_eq!(got.len(), 5, "exactly once per webhook-id");
    assert!(got.iter().all(verifies));
    for &id in &ids {
        assert!(delivery(&run.outbox, id).attempts >= 3);
    }
    assert_eq!(run.outbox.pending().expect("pending"), 0);
    run.stop().await;
}

/// A full disk does not lose an alarm: events the outbox tables cannot take wait in
/// memory, in order, are counted, and are written and delivered, each once and in
/// the order they happened, as soon as the database takes writes again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn events_wait_for_a_full_disk_and_are_delivered_in_order_when_it_has_room() {
    let dir = tempfile::tempdir().expect("tempdir");
    let receiver = Receiver::start(Vec::new()).await;
    let db_path = dir.path().join("m.db");
    let run = Running::start(&db_path, &[endpoint(&receiver.url(), ALL)]);
    // The file may not grow: the next delivery row does not fit (SQLITE_FULL, the
    // error a full disk gives).
    let size = std::fs::metadata(&db_path).expect("db").len();
    run.outbox.limit_bytes(size.max(4096)).expect("limit");
    let big = "x".repeat(64 * 1024);
    let mut deferred = 0;
    for n in 0..3 {
        match run
            .outbox
            .enqueue("alarm.raised", json!({"n": n, "pad": big}))
        {
            Err(WebhookError::Deferred { waiting, reason }) => {
                deferred += 1;
                assert_eq!(waiting, n + 1, "{reason}");
                assert!(reason.contains("full"), "{reason}");
            }
            other => panic!("event {n} was not deferred: {other:?}"),
        }
    }
    assert_eq!(deferred, 3);
    assert_eq!(run.outbox.stats().unwritten, 3);
    assert!(
        receiver.received().is_empty(),
        "nothing sent before it is durable"
    );

    // Space returns: the deliverer writes them (its retry is 1 s) and sends them.
    run.outbox.limit_bytes(1 << 30).expect("lift the limit");
    let got = wait_received(&receiver, 3).await;
    assert!(got.iter().all(verifies));
    let mut sent: Vec<i64> = got
        .iter()
        .map(|r| {
            let body: serde_json::Value = serde_json::from_slice(&r.body).expect("JSON");
            body["data"]["n"].as_i64().expect("n")
        })
        .collect();
    sent.sort_unstable();
    assert_eq!(sent, vec![0, 1, 2], "each one once");
    // Written in the order they happened (deliveries run concurrently, so arrival
    // order is the receiver's to restore, from the log's order or the timestamps).
    let log = run.outbox.deliveries(10, 0).expect("log");
    let mut written: Vec<(i64, i64)> = log.iter().map(|d| (d.id, d.created_ms)).collect();
    written.sort_unstable();
    assert_eq!(written.len(), 3);
    assert!(
        written.windows(2).all(|w| w[0].1 <= w[1].1),
        "delivery rows in event order: {written:?}"
    );
    let stats = run.outbox.stats();
    assert_eq!((stats.unwritten, stats.lost), (0, 0));
    // A new event goes straight to disk again.
    only_id(
        run.outbox
            .enqueue("alarm.cleared", json!({"n": 3}))
            .expect("enqueue"),
    );
    wait_received(&receiver, 4).await;
    run.stop().await;
    assert_eq!(receiver.received().len(), 4, "each once");
}
