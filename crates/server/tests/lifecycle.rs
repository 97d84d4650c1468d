//! Consistent lives for experiments and alarms (issue 12, finding 9), against the
//! real daemon: run order equals id order under concurrent POSTs; a stop that loses
//! a race with a delete says what happened; a shutdown (what SIGTERM runs) closes
//! everything it leaves open: the running experiment `stopped`, the queued ones
//! `not_run`, the raised alarm cleared (`"closed_by": "shutdown"`), each with one
//! frame for WebSocket clients (before their close) and one webhook.
//!
//! Every wait polls a condition with a bounded deadline.

use std::path::Path;
use std::time::Instant;

use futures_util::StreamExt;
use serde_json::{Value, json};

mod common;

use common::{Api, Receiver, WAIT, paced};

async fn start_on(setup: motorlab_config::Setup, dir: &Path) -> motorlab_server::Server {
    common::start_on(setup, dir).await.unwrap()
}

// ---------------------------------------------------------------- FIFO

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_posts_run_in_id_order() {
    let d = common::daemon("").await;
    let api = Api::of(&d.server);
    for round in 0..3 {
        let posts: Vec<_> = (0..12)
            .map(|_| {
                let api = api.clone();
                tokio::spawn(async move {
                    api.post_experiment(r#"{"duration_s": 0.2, "faults": []}"#)
                        .await
                })
            })
            .collect();
        let mut ids = Vec::new();
        for p in posts {
            ids.push(p.await.unwrap());
        }
        ids.sort_unstable();
        // The loop tick of each run's first sample: the order they ran in.
        let mut first_ticks = Vec::new();
        for &id in &ids {
            let e = api.wait_final(id).await;
            assert_eq!(e["state"], "finished", "{e}");
            let csv = api
                .http
                .get(format!(
                    "{}/api/experiments/{id}/samples?format=csv",
                    api.base
                ))
                .send()
                .await
                .unwrap()
                .text()
                .await
                .unwrap();
            let loop_tick: u64 = csv
                .lines()
                .nth(1)
                .and_then(|l| l.split(',').nth(1))
                .and_then(|t| t.parse().ok())
                .unwrap_or_else(|| panic!("no first sample for {id}: {csv:.200}"));
            first_ticks.push((loop_tick, id));
        }
        let mut by_run = first_ticks.clone();
        by_run.sort_unstable();
        let ran: Vec<i64> = by_run.iter().map(|&(_, id)| id).collect();
        assert_eq!(ran, ids, "round {round}: run order must be id order");
    }
    d.server.shutdown().await.unwrap();
}

// ---------------------------------------------------------------- races

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stop_or_delete_that_loses_a_race_says_what_happened() {
    let dir = tempfile::tempdir().unwrap();
    let server = start_on(paced(""), dir.path()).await;
    let api = Api::of(&server);
    // A long run ahead keeps each new one queued.
    let blocker = api
        .post_experiment(r#"{"duration_s": 120, "faults": []}"#)
        .await;
    for _ in 0..25 {
        let id = api
            .post_experiment(r#"{"duration_s": 1, "faults": []}"#)
            .await;
        let stop_path = format!("/api/experiments/{id}/stop");
        let delete_path = format!("/api/experiments/{id}");
        let (a, b) = (api.clone(), api.clone());
        let stop = tokio::spawn(async move { a.send("POST", &stop_path, None).await });
        let delete = tokio::spawn(async move { b.send("DELETE", &delete_path, None).await });
        let (stop, delete) = (stop.await.unwrap(), delete.await.unwrap());
        // A delete always wins: a queued experiment leaves the queue, a stopped
        // one goes with its record. The stop either came first (200) or found it
        // gone (404, "no experiment": before its lookup, or "deleted meanwhile":
        // after), never the state read before the race was lost.
        assert_eq!(delete.0, 204, "the delete: {delete:?} (stop {stop:?})");
        let message = stop.1["message"].as_str().unwrap_or("").to_string();
        assert!(
            stop.0 == 200 || (stop.0 == 404 && message.starts_with(&format!("no experiment {id}"))),
            "the stop: {} {message}",
            stop.0
        );
        assert!(!message.contains("is queued"), "the stop says: {message}");
        let (gone, _) = api.get(&format!("/api/experiments/{id}")).await;
        assert_eq!(gone, 404, "experiment {id} is gone");
    }
    let (status, _) = api
        .send("POST", &format!("/api/experiments/{blocker}/stop"), None)
        .await;
    assert_eq!(status, 200);
    server.shutdown().await.unwrap();
}

// ---------------------------------------------------------------- shutdown

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_shutdown_closes_every_experiment_and_alarm_it_leaves_open() {
    let receiver = Receiver::start().await;
    let dir = tempfile::tempdir().unwrap();
    let server = start_on(paced(&receiver.config()), dir.path()).await;
    let api = Api::of(&server);
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{}/ws", server.addr))
        .await
        .unwrap();
    // A band the residual (near 0) stays below: an alarm raised that never clears
    // by itself.
    let (status, band) = api
        .send(
            "PUT",
            "/api/residual",
            Some(r#"{"lower": 1.0, "upper": 2.0}"#),
        )
        .await;
    assert_eq!(status, 200, "{band}");
    let running = api
        .post_experiment(r#"{"duration_s": 60, "faults": []}"#)
        .await;
    let queued = [
        api.post_experiment(r#"{"duration_s": 1, "faults": []}"#)
            .await,
        api.post_experiment(r#"{"duration_s": 1, "faults": []}"#)
            .await,
    ];
    api.wait_for(
        "the run",
        &format!("/api/experiments/{running}"),
        WAIT,
        |_, e| e["phase"] == "running",
    )
    .await;
    api.wait_for("an alarm raised", "/api/status", WAIT, |_, s| {
        s["alarms_raised"].as_u64() >= Some(1)
    })
    .await;

    server.shutdown().await.unwrap();

    // The stream: everything up to the close.
    let mut frames: Vec<Value> = Vec::new();
    let mut closed = None;
    let since = Instant::now();
    while closed.is_none() {
        assert!(since.elapsed() < WAIT, "no close: {frames:?}");
        match tokio::time::timeout(WAIT, ws.next()).await {
            Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Text(t)))) => {
                let v: Value = serde_json::from_str(&t).unwrap();
                if v["type"] != "samples" {
                    frames.push(v);
                }
            }
            Ok(Some(Ok(tokio_tungstenite::tungstenite::Message::Close(c)))) => {
                closed = Some(c.map(|c| u16::from(c.code)));
            }
            Ok(Some(Ok(_))) => {}
            other => panic!("the stream ended without a close: {other:?}; {frames:?}"),
        }
    }
    assert_eq!(closed, Some(Some(1001)), "a going-away close");
    let state_of = |id: i64| {
        frames
            .iter()
            .filter(|f| f["type"] == "experiment" && f["id"] == id)
            .map(|f| f["state"].as_str().unwrap_or("").to_string())
            .collect::<Vec<_>>()
    };
    assert_eq!(
        state_of(running).last().map(String::as_str),
        Some("stopped"),
        "{frames:?}"
    );
    for id in queued {
        assert_eq!(state_of(id), ["not_run"], "{frames:?}");
    }
    let alarms: Vec<&Value> = frames.iter().filter(|f| f["type"] == "alarm").collect();
    let raised = alarms.iter().filter(|f| f["state"] == "raised").count();
    let cleared: Vec<&&Value> = alarms.iter().filter(|f| f["state"] == "cleared").collect();
    assert!(raised >= 1, "{frames:?}");
    assert_eq!(raised, cleared.len(), "one clearing per raise: {alarms:?}");
    assert_eq!(
        cleared.last().map(|f| f["closed_by"].clone()),
        Some(json!("shutdown")),
        "{alarms:?}"
    );

    // The record, and one webhook per end (what the receiver had not got before
    // the exit is delivered by the next start).
    let again = start_on(paced(&receiver.config()), dir.path()).await;
    let api = Api::of(&again);
    let e = api.get(&format!("/api/experiments/{running}")).await.1;
    assert_eq!(e["state"], "stopped", "{e}");
    for id in queued {
        let e = api.get(&format!("/api/experiments/{id}")).await.1;
        assert_eq!(e["state"], "not_run", "{e}");
        assert_eq!(e["message"], "never ran: the daemon stopped", "{e}");
    }
    let ids = [running, queued[0], queued[1]];
    receiver
        .wait_for(
            "an end per experiment and a clearing per raise",
            WAIT,
            |r: &Receiver| {
                let ends = r.of_type("experiment.finished");
                ids.iter()
                    .all(|id| ends.iter().filter(|e| e["id"] == *id).count() == 1)
                    && r.of_type("alarm.raised").len() == r.of_type("alarm.cleared").len()
            },
        )
        .await;
    let ends = receiver.of_type("experiment.finished");
    assert_eq!(ends.len(), 3, "{ends:?}");
    let cleared = receiver.of_type("alarm.cleared");
    assert!(
        cleared.iter().any(|c| c["closed_by"] == "shutdown"),
        "{cleared:?}"
    );
    again.shutdown().await.unwrap();
}
