//! Regressions for what schemathesis (crates/motorlab/tests/schemathesis.rs) and the
//! REST fuzzing found, one test per finding, named after it. Each fails without its
//! fix.

use std::time::{Duration, Instant};

use serde_json::Value;

mod common;

use common::Daemon;

async fn daemon() -> Daemon {
    common::daemon("").await
}

impl Daemon {
    async fn call(
        &self,
        method: &str,
        path: &str,
        body: Option<&str>,
    ) -> (u16, reqwest::header::HeaderMap, String) {
        let m = reqwest::Method::from_bytes(method.as_bytes()).unwrap();
        let mut req = self.http.request(m, format!("{}{path}", self.base));
        if let Some(b) = body {
            req = req
                .header("content-type", "application/json")
                .body(b.to_string());
        }
        let r = req.send().await.unwrap();
        let status = r.status().as_u16();
        let headers = r.headers().clone();
        (status, headers, r.text().await.unwrap_or_default())
    }

    async fn json(&self, method: &str, path: &str, body: Option<&str>) -> (u16, Value) {
        let (status, _, text) = self.call(method, path, body).await;
        (status, serde_json::from_str(&text).unwrap_or(Value::Null))
    }

    async fn doc(&self) -> Value {
        self.json("GET", "/api/openapi.json", None).await.1
    }

    async fn wait_state(&self, id: i64, states: &[&str]) -> Value {
        let since = Instant::now();
        loop {
            let (_, e) = self
                .json("GET", &format!("/api/experiments/{id}"), None)
                .await;
            if states.contains(&e["state"].as_str().unwrap_or("")) {
                return e;
            }
            // A failure bound, not a pace: a debug build on a loaded machine
            // records a 600 s unpaced run in well under this.
            assert!(
                since.elapsed() < Duration::from_secs(180),
                "experiment {id} never reached {states:?}: {e}"
            );
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

fn is_error_shape(v: &Value) -> bool {
    v["error"].is_string()
        && v["message"].is_string()
        && (v["field"].is_null() || v["field"].is_string())
}

/// The query parameter `name` of `GET path` in the document.
fn param<'a>(doc: &'a Value, path: &str, name: &str) -> &'a Value {
    doc["paths"][path]["get"]["parameters"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == name)
        .unwrap()
}

// schemathesis ST202 on GET /api/experiments and /api/webhooks/deliveries:
// `offset=93922183468890` is an integer ≥ 0 as documented, and was refused with 400.
// The daemon's offsets are 32-bit: the document now says so.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn offset_above_32_bits_is_documented_as_out_of_range() {
    let d = daemon().await;
    let doc = d.doc().await;
    for path in ["/api/experiments", "/api/webhooks/deliveries"] {
        let max = &param(&doc, path, "offset")["schema"]["maximum"];
        assert_eq!(max.as_u64(), Some(u64::from(u32::MAX)), "{path}: {max}");
        let (status, _) = d
            .json("GET", &format!("{path}?offset={}", u32::MAX), None)
            .await;
        assert_eq!(status, 200, "{path}: the largest documented offset");
        let (status, err) = d
            .json(
                "GET",
                &format!("{path}?offset={}", u64::from(u32::MAX) + 1),
                None,
            )
            .await;
        assert_eq!(status, 400, "{path}: {err}");
        assert!(is_error_shape(&err), "{err}");
    }
    d.server.shutdown().await.unwrap();
}

// schemathesis ST201 on GET /api/webhooks/deliveries: `limit=0` is below the
// documented minimum of 1 and was answered 200 as if it were 1 (clamped).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deliveries_limit_out_of_range_is_refused_not_clamped() {
    let d = daemon().await;
    for limit in [0, 501] {
        let (status, err) = d
            .json(
                "GET",
                &format!("/api/webhooks/deliveries?limit={limit}"),
                None,
            )
            .await;
        assert_eq!(
            (status, err["field"].as_str()),
            (422, Some("limit")),
            "{err}"
        );
    }
    let (status, page) = d
        .json("GET", "/api/webhooks/deliveries?limit=500", None)
        .await;
    assert_eq!((status, page["limit"].as_u64()), (200, Some(500)), "{page}");
    let doc = d.doc().await;
    let limit = &param(&doc, "/api/webhooks/deliveries", "limit")["schema"];
    assert_eq!(
        (limit["maximum"].as_u64(), limit["default"].as_u64()),
        (Some(500), Some(50))
    );
    assert!(doc["paths"]["/api/webhooks/deliveries"]["get"]["responses"]["422"].is_object());
    d.server.shutdown().await.unwrap();
}

// schemathesis ST201 on POST /api/calibrations: `"runs": null` was accepted (null
// means the default) while the document said integer. The document now allows it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn calibration_settings_may_be_null_as_documented() {
    let d = daemon().await;
    let doc = d.doc().await;
    let props = &doc["components"]["schemas"]["CalibrationRequest"]["properties"];
    for key in ["runs", "duration_s", "settle_s", "margin"] {
        let types = props[key]["type"]
            .as_array()
            .unwrap_or_else(|| panic!("{key}: {}", props[key]));
        assert!(
            types.contains(&Value::from("null")),
            "{key}: {}",
            props[key]
        );
    }
    let (status, c) = d
        .json(
            "POST",
            "/api/calibrations",
            Some(r#"{"runs": null, "duration_s": 1, "settle_s": 0, "margin": null}"#),
        )
        .await;
    assert_eq!(status, 201, "{c}");
    assert_eq!(
        c["experiments"].as_array().map(Vec::len),
        Some(5),
        "null runs is the default"
    );
    for id in c["experiments"].as_array().unwrap() {
        d.wait_state(id.as_i64().unwrap(), &["finished"]).await;
    }
    d.server.shutdown().await.unwrap();
}

// schemathesis ST301 (use after free): `DELETE /api/experiments/28` answered 204 and
// the next `GET /api/experiments/28/samples` still answered 200. The recorder
// deletes on its own thread, behind the samples of the running experiment; the 204
// now waits for it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deleted_experiment_is_gone_at_once() {
    let d = daemon().await;
    // A long run keeps the recorder busy while the others are deleted: a day of
    // samples, which takes the recorder minutes at its fastest (SQLite commits at
    // most ~300,000 rows/s here, see README's Performance), while the 20 rounds
    // below take a fraction of a second. That it still runs at the end is checked,
    // not assumed.
    let (status, running) = d
        .json("POST", "/api/experiments", Some(r#"{"duration_s": 86400}"#))
        .await;
    assert_eq!(status, 201, "{running}");
    let running = running["id"].as_i64().unwrap();
    d.wait_state(running, &["running"]).await;
    for _ in 0..20 {
        let (status, e) = d
            .json("POST", "/api/experiments", Some(r#"{"duration_s": 1}"#))
            .await;
        assert_eq!(status, 201, "{e}");
        let id = e["id"].as_i64().unwrap();
        let (status, _, body) = d
            .call("DELETE", &format!("/api/experiments/{id}"), None)
            .await;
        assert_eq!(status, 204, "{body}");
        for path in [
            format!("/api/experiments/{id}"),
            format!("/api/experiments/{id}/samples?format=csv"),
        ] {
            let (status, err) = d.json("GET", &path, None).await;
            assert_eq!(status, 404, "{path} after its DELETE: {err}");
        }
    }
    let (_, long) = d
        .json("GET", &format!("/api/experiments/{running}"), None)
        .await;
    assert_eq!(
        long["state"], "running",
        "the recorder was busy throughout: {long}"
    );
    d.json("POST", &format!("/api/experiments/{running}/stop"), None)
        .await;
    d.server.shutdown().await.unwrap();
}

// schemathesis ST301 (after issue 12): an experiment id deleted while it was the
// last one was given again to the next experiment (SQLite reuses the largest
// rowid), so `GET /api/experiments/{id}/samples` answered 200 after the 204 of its
// DELETE: it read someone else's experiment. An id now names one experiment for
// good, across restarts too.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deleted_experiments_id_is_never_given_again() {
    let dir = tempfile::tempdir().unwrap();
    let server = common::start_on(common::setup(""), dir.path())
        .await
        .unwrap();
    let d = Daemon {
        base: format!("http://{}", server.addr),
        server,
        http: reqwest::Client::new(),
        dir: tempfile::tempdir().unwrap(),
    };
    // One that runs for a day, so that the next ones wait in the queue.
    let (status, running) = d
        .json("POST", "/api/experiments", Some(r#"{"duration_s": 86400}"#))
        .await;
    assert_eq!(status, 201, "{running}");
    let running = running["id"].as_i64().unwrap();
    d.wait_state(running, &["running"]).await;
    let mut given = vec![running];
    for _ in 0..3 {
        let (status, e) = d
            .json("POST", "/api/experiments", Some(r#"{"duration_s": 1}"#))
            .await;
        assert_eq!(status, 201, "{e}");
        let id = e["id"].as_i64().unwrap();
        assert!(!given.contains(&id), "id {id} given twice: {given:?}");
        given.push(id);
        let (status, _, body) = d
            .call("DELETE", &format!("/api/experiments/{id}"), None)
            .await;
        assert_eq!(status, 204, "{body}");
        let (status, _, body) = d
            .call("GET", &format!("/api/experiments/{id}/samples"), None)
            .await;
        assert_eq!(status, 404, "{body}");
    }
    d.json("POST", &format!("/api/experiments/{running}/stop"), None)
        .await;
    d.wait_state(running, &["stopped"]).await;
    d.server.shutdown().await.unwrap();
    // After a restart too: the deleted last id stays taken.
    let server = common::start_on(common::setup(""), dir.path())
        .await
        .unwrap();
    let base = format!("http://{}", server.addr);
    let e: Value = reqwest::Client::new()
        .post(format!("{base}/api/experiments"))
        .header("content-type", "application/json")
        .body(r#"{"duration_s": 1}"#)
        .send()
        .await
        .unwrap()
        .json()
        .await
        .unwrap();
    let id = e["id"].as_i64().unwrap();
    assert!(
        id > *given.iter().max().unwrap(),
        "id {id} after the restart; given before: {given:?}"
    );
    server.shutdown().await.unwrap();
}

// schemathesis ST204: `TRACE /` answered 200 with the dashboard's page; every
// method was served the page. Now 405 in the API's error shape, with `Allow`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_dashboard_answers_only_get_and_head() {
    let d = daemon().await;
    for (method, path) in [
        ("TRACE", "/"),
        ("POST", "/"),
        ("PUT", "/index.html"),
        ("DELETE", "/"),
    ] {
        let (status, headers, body) = d.call(method, path, None).await;
        assert_eq!(status, 405, "{method} {path}: {body}");
        assert_eq!(headers["allow"], "GET,HEAD", "{method} {path}");
        let v: Value = serde_json::from_str(&body).unwrap_or(Value::Null);
        assert!(is_error_shape(&v), "{method} {path}: {body}");
    }
    let (status, _, body) = d.call("GET", "/", None).await;
    assert_eq!(status, 200);
    assert!(body.contains("<html"), "the page itself is still served");
    // A known API path with a method it does not have: 405, JSON, with Allow.
    let (status, headers, body) = d.call("PATCH", "/api/experiments", None).await;
    assert_eq!(status, 405, "{body}");
    assert!(
        headers["allow"].to_str().unwrap().contains("POST"),
        "{headers:?}"
    );
    assert!(
        is_error_shape(&serde_json::from_str(&body).unwrap_or(Value::Null)),
        "{body}"
    );
    d.server.shutdown().await.unwrap();
}

// schemathesis: `{"duration_s": 3.95e306}` was queued; its deadline
// (`Duration::from_secs_f64(duration · 2 + 30)`) panicked in the experiment manager,
// which died: that experiment recorded forever (7 million samples in a minute), and
// every experiment queued after it stayed queued. Now refused above one day.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_huge_duration_is_refused_and_the_queue_keeps_running() {
    let d = daemon().await;
    for duration in ["3.95e306", "86400.5", "1e20"] {
        let (status, err) = d
            .json(
                "POST",
                "/api/experiments",
                Some(&format!(r#"{{"duration_s": {duration}}}"#)),
            )
            .await;
        assert_eq!(
            (status, err["field"].as_str()),
            (422, Some("duration_s")),
            "{duration}: {err}"
        );
    }
    let doc = d.doc().await;
    let schema = &doc["components"]["schemas"]["ExperimentRequest"]["properties"]["duration_s"];
    assert_eq!(schema["maximum"].as_f64(), Some(86_400.0), "{schema}");
    assert_eq!(
        schema["minimum"].as_f64(),
        Some(0.005),
        "at least one period: {schema}"
    );
    // The manager is alive: the next experiment runs to its end.
    let (status, e) = d
        .json("POST", "/api/experiments", Some(r#"{"duration_s": 0.5}"#))
        .await;
    assert_eq!(status, 201, "{e}");
    d.wait_state(e["id"].as_i64().unwrap(), &["finished"]).await;
    d.server.shutdown().await.unwrap();
}

// REST fuzzing: a value of the wrong type (`"duration_s": "five"`) got 422 with
// `field: null`, since serde's message names no key; the field is now the path to
// the value.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_value_of_the_wrong_type_names_its_field() {
    let d = daemon().await;
    for (body, field) in [
        (r#"{"duration_s": "five"}"#, "duration_s"),
        (r#"{"duration_s": 5, "voltage_v": [6]}"#, "voltage_v"),
        (
            r#"{"duration_s": 5, "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 1, "magnitude": 1}, {"kind": "abrupt", "target": "sensor", "start_s": "x", "magnitude": 1}]}"#,
            "faults[1]",
        ),
        (r#"{"duration_s": 5, "faults": {}}"#, "faults"),
        (r#"{"duration_s": 5, "colour": 1}"#, "colour"),
        (r#"{"duration_s": 5, "": 1}"#, "\"\""),
        (r#"{"faults": []}"#, "duration_s"),
        (
            r#"{"duration_s": 5, "faults": [{"kind": "disconnect", "target": "sensor", "start_s": 1}]}"#,
            "faults[0]",
        ),
    ] {
        let (status, err) = d.json("POST", "/api/experiments", Some(body)).await;
        assert_eq!(status, 422, "{body}: {err}");
        let named = err["field"]
            .as_str()
            .unwrap_or_else(|| panic!("{body}: no field: {err}"));
        assert!(
            named.starts_with(field),
            "{body}: field {named}, expected {field}"
        );
    }
    let (status, err) = d
        .json(
            "PUT",
            "/api/residual",
            Some(r#"{"lower": "low", "upper": 1}"#),
        )
        .await;
    assert_eq!(
        (status, err["field"].as_str()),
        (422, Some("lower")),
        "{err}"
    );
    let (status, err) = d
        .json("POST", "/api/calibrations", Some(r#"{"runs": 1.5}"#))
        .await;
    assert_eq!(
        (status, err["field"].as_str()),
        (422, Some("runs")),
        "{err}"
    );
    d.server.shutdown().await.unwrap();
}

// schemathesis: POST /api/experiments and POST /api/calibrations timed out after
// 10 s. A samples download read every sample through the store's one connection
// and built the whole answer in memory: 680,000 samples held that connection for
// over 25 s (other requests waited; a POST took 8.5 s) and grew the daemon to 2 GB.
// Now streamed from a connection of its own: a download its client has stopped
// reading, midway, holds up no other request.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_long_samples_download_holds_up_no_other_request() {
    let d = daemon().await;
    // 360,000 samples, recorded to the end (unpaced, so it takes what the recorder
    // takes): far more CSV than the sockets' buffers hold, checked below.
    let (_, e) = d
        .json("POST", "/api/experiments", Some(r#"{"duration_s": 1800}"#))
        .await;
    let id = e["id"].as_i64().unwrap();
    let e = d.wait_state(id, &["finished"]).await;
    let samples = e["samples"].as_u64().unwrap();
    assert_eq!(samples, 360_000, "{e}");

    // The download, on a socket whose receive buffer is small and fixed (no
    // autotuning), read for its first bytes and then left unread.
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    const RECEIVE_BUFFER: u32 = 64 * 1024;
    let socket = tokio::net::TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(RECEIVE_BUFFER).unwrap();
    let mut download = socket.connect(d.server.addr).await.unwrap();
    download
        .write_all(
            format!(
                "GET /api/experiments/{id}/samples?format=csv HTTP/1.0\r\nHost: {}\r\n\r\n",
                d.server.addr
            )
            .as_bytes(),
        )
        .await
        .unwrap();
    let mut answer = vec![0u8; 4096];
    let n = download.read(&mut answer).await.unwrap();
    answer.truncate(n);
    assert!(
        answer.starts_with(b"HTTP/1.0 200"),
        "{}",
        String::from_utf8_lossy(&answer)
    );
    // The download is under way and its client reads no more: other requests are
    // answered meanwhile, reads of the store and a change. (The bound only turns a
    // request held up for good into a failure instead of a hang.)
    let others = async {
        let (status, e) = d
            .json("POST", "/api/experiments", Some(r#"{"duration_s": 0.1}"#))
            .await;
        assert_eq!(status, 201, "{e}");
        let (status, list) = d.json("GET", "/api/experiments", None).await;
        assert_eq!(status, 200, "{list}");
        assert_eq!(list["total"], 2, "{list}");
        let (status, _) = d.json("GET", &format!("/api/experiments/{id}"), None).await;
        assert_eq!(status, 200);
    };
    tokio::time::timeout(Duration::from_secs(60), others)
        .await
        .expect("requests held up by a download nobody reads");
    download.read_to_end(&mut answer).await.unwrap();
    let answer = String::from_utf8(answer).unwrap();
    let (_, csv) = answer.split_once("\r\n\r\n").unwrap();
    // The daemon cannot have written the whole answer into the sockets' buffers
    // (the kernel's largest send buffer and this socket's receive buffer) while it
    // was not read.
    let send_max: usize = std::fs::read_to_string("/proc/sys/net/ipv4/tcp_wmem")
        .ok()
        .and_then(|t| t.split_whitespace().nth(2)?.parse().ok())
        .unwrap_or(64 << 20);
    let buffers = send_max + 2 * RECEIVE_BUFFER as usize;
    assert!(
        csv.len() > 2 * buffers,
        "the download ({} bytes) outsizes the sockets' buffers ({buffers} bytes)",
        csv.len()
    );
    assert_eq!(
        csv.lines().count() as u64,
        samples + 1,
        "every sample, after the header"
    );
    assert!(csv.starts_with("tick,loop_tick,"));
    d.server.shutdown().await.unwrap();
}
