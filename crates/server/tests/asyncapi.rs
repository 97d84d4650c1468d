//! The WebSocket contract: `GET /api/asyncapi.json` is a valid AsyncAPI 3.0
//! document, and every frame a daemon sends, of every type, is what it says.
//!
//! Key decision: the judge is independent of the daemon. `web/contract/asyncapi.mjs`
//! runs the official AsyncAPI parser (`@asyncapi/parser`) on the document, then
//! validates each frame with Ajv against the payload schema of its message (every
//! object closed: a field the document does not list fails), then hands each frame
//! to the dashboard's own `web/src/stream.js` and fails on any field it reads that
//! the document does not have. It needs Node.js and `web/node_modules` (`cargo xtask
//! setup` runs `npm ci` in web/); without them the test fails with one line saying
//! so.
//!
//! The frames are a real daemon's: connect, an experiment with a fault that raises
//! and clears its alarm, a band that raises one for good, a second client asking
//! for ticks no longer kept (a gap), its acknowledgement, a shelving started and
//! ended, and the shutdown (the loop's `stopped`, the alarm's closing); on a daemon
//! that latches, an alarm latched, found by a late client's hello, and released by
//! its acknowledgement. Every wait is on a condition.

use std::collections::BTreeSet;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use futures_util::StreamExt;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

mod common;

/// The frames of one connection, as text, until it closes.
type Frames = Arc<Mutex<Vec<String>>>;

/// Collects the text frames of `ws` until it closes.
fn collect(
    mut ws: tokio_tungstenite::WebSocketStream<
        impl tokio::io::AsyncRead + tokio::io::AsyncWrite + Unpin + Send + 'static,
    >,
) -> (Frames, tokio::task::JoinHandle<()>) {
    let frames: Frames = Arc::default();
    let store = Arc::clone(&frames);
    let task = tokio::spawn(async move {
        while let Some(Ok(m)) = ws.next().await {
            match m {
                Message::Text(t) => store.lock().unwrap().push(t.to_string()),
                Message::Close(_) => break,
                _ => {}
            }
        }
    });
    (frames, task)
}

fn parsed(frames: &Frames) -> Vec<Value> {
    frames
        .lock()
        .unwrap()
        .iter()
        .map(|t| serde_json::from_str(t).unwrap())
        .collect()
}

/// Until `done` holds for the frames received so far (≤ 60 s, a failure bound).
async fn wait_frames(frames: &Frames, what: &str, done: impl Fn(&[Value]) -> bool) -> Vec<Value> {
    common::poll(what, Duration::from_secs(60), async || {
        let got = parsed(frames);
        if done(&got) {
            Ok(got)
        } else {
            Err(format!("{} frames", got.len()))
        }
    })
    .await
}

/// Runs the contract script on `doc` and `frames`: its report, or a panic with it.
fn check(doc: &Value, frames: &[String]) -> String {
    common::asyncapi_contract(&[], doc, frames, "the WebSocket contract is broken")
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_asyncapi_document_is_served_and_valid() {
    // Public, as openapi.json is: a daemon with a token serves it without one.
    let d = common::daemon("[server]\ntoken = \"a-very-long-lab-token\"").await;
    let (status, doc) = d.send("GET", "/api/asyncapi.json", None).await;
    assert_eq!(status, 200, "{doc}");
    assert_eq!(doc["asyncapi"], "3.0.0");
    assert_eq!(doc["info"]["version"], env!("CARGO_PKG_VERSION"));
    assert_eq!(doc["channels"]["stream"]["address"], "/ws");
    println!("{}", check(&doc, &[]));
    d.server.shutdown().await.unwrap();
}

// The frames are checked where they are sent: a frame that gains a field the
// document does not list, or loses a required one, fails here.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_frame_the_daemon_sends_is_in_the_document() {
    // Paced, as shipped: about 30 frames a second, which a test keeps up with (an
    // unpaced loop's thousands could make it lag, and its gaps vary).
    let d = common::daemon_with(common::paced("")).await;
    let (_, doc) = d.send("GET", "/api/asyncapi.json", None).await;
    let url = format!("ws://{}/ws", d.server.addr);
    let (ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    let (live, live_task) = collect(ws);
    let first = wait_frames(&live, "a hello and samples", |f| {
        f.first().is_some_and(|h| h["type"] == "hello") && f.iter().any(|s| s["type"] == "samples")
    })
    .await;
    let period_s = first[0]["period_s"].as_f64().unwrap();

    // A sensor offset from 1 s to 2 s: the residual alarm raises at its start and
    // clears after its end.
    let e = d
        .run(
            json!({"duration_s": 4.0, "faults": [{"kind": "abrupt", "target": "sensor",
            "start_s": 1.0, "end_s": 2.0, "magnitude": 0.5}]}),
        )
        .await;
    assert_eq!(e["state"], "finished", "{e}");
    let id = e["id"].as_i64().unwrap();
    let got = wait_frames(
        &live,
        "the alarm raised and cleared, the experiment finished",
        |f| {
            let alarm = |state: &str| {
                f.iter().any(|a| {
                    a["type"] == "alarm" && a["state"] == state && a["experiment_id"] == id
                })
            };
            alarm("raised")
                && alarm("cleared")
                && f.iter()
                    .any(|x| x["type"] == "experiment" && x["id"] == id && x["state"] == "finished")
        },
    )
    .await;
    // A clearing names the raise it ends, its side included; the raise's tick is
    // that of the first sample flagged.
    let raise = got
        .iter()
        .find(|a| {
            a["type"] == "alarm"
                && a["state"] == "raised"
                && a["experiment_id"] == id
                && a["detector"] == "band"
        })
        .unwrap();
    let clear = got
        .iter()
        .find(|a| {
            a["type"] == "alarm"
                && a["state"] == "cleared"
                && a["experiment_id"] == id
                && a["detector"] == "band"
        })
        .unwrap();
    assert_eq!(clear["raised_tick"], raise["tick"], "{clear}");
    assert_eq!(clear["raised_side"], raise["side"], "{clear}");
    assert!(raise["side"].is_string(), "{raise}");
    // A sample's flag is any detector's alarm: it rises with the experiment's first
    // raise (the default's GLR and CUSUM raise before the band).
    let tick = got
        .iter()
        .filter(|a| a["type"] == "alarm" && a["state"] == "raised" && a["experiment_id"] == id)
        .filter_map(|a| a["tick"].as_u64())
        .min()
        .unwrap();
    assert!(tick <= raise["tick"].as_u64().unwrap(), "{raise}");
    let flag_at = |t: u64| {
        got.iter().filter(|s| s["type"] == "samples").find_map(|s| {
            let first = s["first_tick"].as_u64()?;
            let i = usize::try_from(t.checked_sub(first)?).ok()?;
            s["alarm"].get(i).cloned()
        })
    };
    assert_eq!(
        flag_at(tick),
        Some(json!(1)),
        "the raise's own sample is flagged"
    );
    assert_eq!(
        flag_at(tick - 1),
        Some(json!(0)),
        "the sample before it is not"
    );

    // A band the residual (near 0) stays below: an alarm raised that never clears.
    let (status, band) = d
        .send(
            "PUT",
            "/api/residual",
            Some(json!({"lower": 1.0, "upper": 2.0})),
        )
        .await;
    assert_eq!(status, 200, "{band}");
    let band_low = |a: &&Value| {
        a["type"] == "alarm"
            && a["state"] == "raised"
            && a["side"] == "lower"
            && a["detector"] == "band"
    };
    let got = wait_frames(&live, "the alarm of the new band", |f| {
        f.iter().any(|a| band_low(&a))
    })
    .await;
    let open = got.iter().find(band_low).unwrap().clone();

    // A client asking for tick 0 after more than the backfill ran gets a gap first;
    // its hello names the alarm in force.
    d.wait_status("/api/status", |_, s| {
        s["loop"]["loop_tick"]
            .as_f64()
            .is_some_and(|t| t * period_s > motorlab_server::daemon::BACKFILL_S + 1.0)
    })
    .await;
    let (ws, _) = tokio_tungstenite::connect_async(format!("{url}?since_tick=0"))
        .await
        .unwrap();
    let (resumed, resumed_task) = collect(ws);
    let r = wait_frames(&resumed, "a hello, a gap and samples", |f| f.len() >= 3).await;
    assert_eq!(r[0]["type"], "hello");
    let mut raise = open.clone();
    raise.as_object_mut().unwrap().remove("type");
    // Among them (a detector's alarm raised at the experiment's end may be too).
    assert!(
        r[0]["alarms"].as_array().unwrap().contains(&raise),
        "{}",
        r[0]
    );
    assert_eq!(r[1]["type"], "gap", "{}", r[1]);
    assert_eq!(r[1]["from_tick"], 0);

    // The open alarm acknowledged (it stays raised: it does not latch), then the
    // alarms shelved and unshelved.
    let alarm_id = open["alarm_id"].as_i64().expect("a raise names its alarm");
    d.ack(alarm_id, json!({"by": "t", "comment": "seen"})).await;
    let (status, shelving) = d
        .send(
            "POST",
            "/api/shelve",
            Some(json!({"for_s": 60, "by": "t", "reason": "the contract test"})),
        )
        .await;
    assert_eq!(status, 200, "{shelving}");
    wait_frames(&live, "the acknowledgement and the shelving", |f| {
        f.iter()
            .any(|a| a["type"] == "alarm_acknowledged" && a["alarm"]["id"] == alarm_id)
            && f.iter()
                .any(|s| s["type"] == "shelving" && s["shelving"].is_object())
    })
    .await;
    let (status, ended) = d.send("DELETE", "/api/shelve", None).await;
    assert_eq!(status, 200, "{ended}");
    wait_frames(&live, "the shelving's end", |f| {
        f.iter()
            .any(|s| s["type"] == "shelving" && s["shelving"].is_null())
    })
    .await;

    // The shutdown: the loop's stop, the alarm closed, then the streams close.
    d.server.shutdown().await.unwrap();
    for task in [live_task, resumed_task] {
        tokio::time::timeout(Duration::from_secs(60), task)
            .await
            .expect("the streams close at the shutdown")
            .unwrap();
    }
    let got = parsed(&live);
    let stopped = got
        .iter()
        .find(|f| f["type"] == "stopped")
        .expect("a stopped frame");
    assert_eq!(stopped["fault"], false, "{stopped}");
    assert_eq!(stopped["severity"], "info", "{stopped}");
    let closing = got
        .iter()
        .find(|a| a["type"] == "alarm" && a["closed_by"] == "shutdown")
        .expect("the open alarm closed");
    assert_eq!(closing["raised_tick"], open["tick"], "{closing}");
    assert_eq!(closing["raised_side"], "lower", "{closing}");

    // Every type documented was seen, and nothing else.
    let mut frames: Vec<String> = live.lock().unwrap().clone();
    frames.extend(resumed.lock().unwrap().iter().cloned());
    let seen: BTreeSet<String> = frames
        .iter()
        .map(|t| {
            serde_json::from_str::<Value>(t).unwrap()["type"]
                .as_str()
                .unwrap()
                .to_string()
        })
        .collect();
    assert_eq!(seen, common::documented_messages(&doc));
    println!("{}", check(&doc, &frames));
}

// A latched alarm: its condition's end is a `latched` frame, a client connecting
// then finds it in its hello, and its acknowledgement sends the held clearing
// (`latched: true`) and an `alarm_acknowledged`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_latched_alarm_s_frames_are_in_the_document() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let text = std::fs::read_to_string(&path).unwrap().replacen(
        "[residual]",
        "[residual]\nlatch = true",
        1,
    );
    let d = common::daemon_with(motorlab_config::parse(&text, &path).unwrap()).await;
    let (_, doc) = d.send("GET", "/api/asyncapi.json", None).await;
    let (_, shipped) = d.send("GET", "/api/residual", None).await;
    let url = format!("ws://{}/ws", d.server.addr);
    let (ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    let (live, live_task) = collect(ws);
    wait_frames(&live, "a hello", |f| {
        f.first().is_some_and(|h| h["type"] == "hello")
    })
    .await;

    // Raised by a band the noise leaves, then the band put back: latched.
    let (status, b) = d
        .send(
            "PUT",
            "/api/residual",
            Some(json!({"lower": -1e-9, "upper": 1e-9})),
        )
        .await;
    assert_eq!(status, 200, "{b}");
    let got = wait_frames(&live, "a raise", |f| {
        f.iter()
            .any(|a| a["type"] == "alarm" && a["state"] == "raised")
    })
    .await;
    let raise = got
        .iter()
        .find(|a| a["type"] == "alarm" && a["state"] == "raised")
        .unwrap()
        .clone();
    let alarm_id = raise["alarm_id"].as_i64().expect("a raise names its alarm");
    let (status, b) = d.send("PUT", "/api/residual", Some(shipped)).await;
    assert_eq!(status, 200, "{b}");
    wait_frames(&live, "the latched frame", |f| {
        f.iter()
            .any(|a| a["type"] == "alarm" && a["state"] == "latched")
    })
    .await;

    // A client connecting now is told of the held episode.
    let (ws, _) = tokio_tungstenite::connect_async(&url).await.unwrap();
    let (late, late_task) = collect(ws);
    let hello = wait_frames(&late, "the late client's hello", |f| !f.is_empty()).await;
    assert!(
        hello[0]["alarms"]
            .as_array()
            .is_some_and(|a| a.iter().any(|r| r["alarm_id"] == alarm_id)),
        "{}",
        hello[0]
    );

    d.ack(alarm_id, json!({"by": "t"})).await;
    let got = wait_frames(&live, "the held clearing and the acknowledgement", |f| {
        f.iter()
            .any(|a| a["type"] == "alarm" && a["state"] == "cleared" && a["alarm_id"] == alarm_id)
            && f.iter()
                .any(|a| a["type"] == "alarm_acknowledged" && a["alarm"]["id"] == alarm_id)
    })
    .await;
    let clearing = got
        .iter()
        .find(|a| a["type"] == "alarm" && a["state"] == "cleared" && a["alarm_id"] == alarm_id)
        .unwrap();
    assert_eq!(clearing["latched"], true, "{clearing}");

    d.server.shutdown().await.unwrap();
    for task in [live_task, late_task] {
        tokio::time::timeout(Duration::from_secs(60), task)
            .await
            .expect("the streams close at the shutdown")
            .unwrap();
    }
    let mut frames: Vec<String> = live.lock().unwrap().clone();
    frames.extend(late.lock().unwrap().iter().cloned());
    println!("{}", check(&doc, &frames));
}
