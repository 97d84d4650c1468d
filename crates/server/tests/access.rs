//! Closed by default (issue 12, findings 3 and 8, and the minor items): a web page
//! of another origin cannot drive the bench (415, 403), a rebinding DNS name cannot
//! reach the daemon (421), REST and `/ws` alike; a client cannot make the daemon
//! buffer or hold without bound (partial headers, silent connections, oversized
//! WebSocket messages, one connection too many); and what a request names is read
//! strictly (ids, query parameters, duplicate keys, the bearer scheme).
//!
//! Requests are written by hand on real sockets, so every header is exactly the
//! one a browser (or an attacker) sends. Every wait is bounded.

use std::time::{Duration, Instant};

use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio_tungstenite::tungstenite::Message;

mod common;

/// An answer: status and body.
#[derive(Debug)]
struct Answer {
    status: u16,
    body: String,
}

impl Answer {
    fn json(&self) -> Value {
        serde_json::from_str(&self.body).unwrap_or_else(|e| panic!("{e}: {}", self.body))
    }

    /// Asserts the status and the error code.
    fn refused(&self, status: u16, code: &str) {
        assert_eq!(self.status, status, "{}", self.body);
        assert_eq!(self.json()["error"], code, "{}", self.body);
    }
}

/// One HTTP/1.1 request with exactly `headers` (and `Content-Length` when there
/// is a body), `Connection: close`; the whole answer.
async fn raw(addr: &str, method: &str, path: &str, headers: &[(&str, &str)], body: &str) -> Answer {
    let mut s = TcpStream::connect(addr).await.unwrap();
    let mut req = format!("{method} {path} HTTP/1.1\r\nConnection: close\r\n");
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    if !body.is_empty() {
        req.push_str(&format!("Content-Length: {}\r\n", body.len()));
    }
    req.push_str("\r\n");
    req.push_str(body);
    s.write_all(req.as_bytes()).await.unwrap();
    let mut out = Vec::new();
    tokio::time::timeout(Duration::from_secs(30), s.read_to_end(&mut out))
        .await
        .expect("the daemon answers")
        .unwrap();
    let out = String::from_utf8_lossy(&out).to_string();
    let status = out[9..12].parse().unwrap_or_else(|_| panic!("{out}"));
    let body = out
        .split_once("\r\n\r\n")
        .map_or("", |(_, b)| b)
        .to_string();
    // Connection: close answers are not chunked by hyper when the length is known;
    // a chunked one (a stream) is not asked for here.
    Answer { status, body }
}

fn addr(d: &common::Daemon) -> String {
    d.server.addr.to_string()
}

async fn total(d: &common::Daemon) -> i64 {
    let a = raw(
        &addr(d),
        "GET",
        "/api/experiments",
        &[("Host", &addr(d))],
        "",
    )
    .await;
    a.json()["total"].as_i64().unwrap()
}

// The audit's request, and its variants a browser can send without a preflight:
// none may change anything.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn cross_site_changes_are_refused_and_change_nothing() {
    let d = common::daemon("").await;
    let a = addr(&d);
    let host = ("Host", a.as_str());
    let evil = ("Origin", "http://evil.example");
    let body = r#"{"duration_s":1}"#;
    // curl -X POST -H 'Origin: http://evil.example' -H 'Content-Type: text/plain' -d …
    raw(
        &a,
        "POST",
        "/api/experiments",
        &[host, evil, ("Content-Type", "text/plain")],
        body,
    )
    .await
    .refused(403, "forbidden_origin");
    // A JSON body from a foreign page: the origin alone refuses it.
    raw(
        &a,
        "POST",
        "/api/experiments",
        &[host, evil, ("Content-Type", "application/json")],
        body,
    )
    .await
    .refused(403, "forbidden_origin");
    // A foreign page whose Origin is hidden but whose fetch metadata says so.
    raw(
        &a,
        "POST",
        "/api/experiments",
        &[
            host,
            ("Sec-Fetch-Site", "cross-site"),
            ("Content-Type", "application/json"),
        ],
        body,
    )
    .await
    .refused(403, "forbidden_origin");
    // A page of the same machine on another port is another origin.
    let other = format!("http://127.0.0.1:{}", d.server.addr.port() + 1);
    raw(
        &a,
        "POST",
        "/api/experiments",
        &[
            host,
            ("Origin", &other),
            ("Content-Type", "application/json"),
        ],
        body,
    )
    .await
    .refused(403, "forbidden_origin");
    // Bodies a form or a no-cors fetch sends, without any Origin: not JSON.
    for ct in [
        "text/plain",
        "application/x-www-form-urlencoded",
        "multipart/form-data; boundary=x",
    ] {
        let r = raw(
            &a,
            "POST",
            "/api/experiments",
            &[host, ("Content-Type", ct)],
            body,
        )
        .await;
        r.refused(415, "unsupported_media_type");
        assert_eq!(r.json()["field"], "Content-Type");
        assert!(
            r.json()["message"]
                .as_str()
                .unwrap()
                .contains("application/json"),
            "{}",
            r.body
        );
    }
    // A body without any Content-Type.
    raw(&a, "POST", "/api/experiments", &[host], body)
        .await
        .refused(415, "unsupported_media_type");
    // The band, calibration, stop, delete and retry the same way.
    raw(
        &a,
        "PUT",
        "/api/residual",
        &[host, ("Content-Type", "text/plain")],
        r#"{"lower":-9,"upper":9}"#,
    )
    .await
    .refused(415, "unsupported_media_type");
    raw(
        &a,
        "POST",
        "/api/calibrations",
        &[host, evil, ("Content-Type", "text/plain")],
        r#"{"runs":1}"#,
    )
    .await
    .refused(403, "forbidden_origin");
    raw(
        &a,
        "POST",
        "/api/calibrations",
        &[host, ("Content-Type", "text/plain")],
        r#"{"runs":1}"#,
    )
    .await
    .refused(415, "unsupported_media_type");
    assert_eq!(total(&d).await, 0, "a refused request queued an experiment");

    // The daemon's own pages (any of its names), and clients that are no browser.
    let own = format!("http://{a}");
    let local = format!("http://localhost:{}", d.server.addr.port());
    for origin in [own.as_str(), local.as_str()] {
        let r = raw(
            &a,
            "POST",
            "/api/experiments",
            &[
                host,
                ("Origin", origin),
                ("Sec-Fetch-Site", "same-origin"),
                ("Content-Type", "application/json"),
            ],
            body,
        )
        .await;
        assert_eq!(r.status, 201, "{origin}: {}", r.body);
    }
    let r = raw(
        &a,
        "POST",
        "/api/experiments",
        &[host, ("Content-Type", "application/json; charset=utf-8")],
        body,
    )
    .await;
    assert_eq!(r.status, 201, "{}", r.body);
    let id = r.json()["id"].as_i64().unwrap();
    // Stop from a foreign page: refused; a bodiless stop from a client: accepted.
    let stop = format!("/api/experiments/{id}/stop");
    raw(&a, "POST", &stop, &[host, evil], "")
        .await
        .refused(403, "forbidden_origin");
    raw(
        &a,
        "POST",
        &stop,
        &[host, ("Content-Type", "text/plain")],
        "",
    )
    .await
    .refused(415, "unsupported_media_type");
    raw(
        &a,
        "DELETE",
        &format!("/api/experiments/{id}"),
        &[host, evil],
        "",
    )
    .await
    .refused(403, "forbidden_origin");
    let r = raw(&a, "POST", &stop, &[host, ("Origin", own.as_str())], "").await;
    assert!(r.status == 200 || r.status == 409, "{}", r.body);
    assert_eq!(total(&d).await, 3);
    d.server.shutdown().await.unwrap();
}

// DNS rebinding: the page's name resolves to 127.0.0.1, so its requests carry that
// name as Host. The daemon serves only its own names (REST, dashboard, /ws).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_foreign_host_is_misdirected_for_rest_and_the_stream() {
    let d = common::daemon("[server]\nallowed_hosts = [\"bench.lab.example\"]").await;
    let a = addr(&d);
    let port = d.server.addr.port();
    let evil = format!("evil.example:{port}");
    for (method, path) in [
        ("GET", "/api/status"),
        ("GET", "/"),
        ("GET", "/api/experiments"),
    ] {
        let r = raw(&a, method, path, &[("Host", &evil)], "").await;
        r.refused(421, "misdirected_request");
        assert_eq!(r.json()["field"], "Host");
    }
    let r = raw(
        &a,
        "POST",
        "/api/experiments",
        &[
            ("Host", &evil),
            ("Origin", &format!("http://{evil}")),
            ("Content-Type", "application/json"),
        ],
        r#"{"duration_s":1}"#,
    )
    .await;
    r.refused(421, "misdirected_request");
    assert_eq!(total(&d).await, 0);
    // The WebSocket, as a rebinding page opens it: Origin and Host both the
    // attacker's name (they match each other, which the old check accepted).
    let req = |host: &str, origin: &str| {
        let mut r = tokio_tungstenite::tungstenite::client::IntoClientRequest::into_client_request(
            format!("ws://{a}/ws"),
        )
        .unwrap();
        r.headers_mut().insert("host", host.parse().unwrap());
        r.headers_mut().insert("origin", origin.parse().unwrap());
        r
    };
    match tokio_tungstenite::connect_async(req(&evil, &format!("http://{evil}"))).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 421),
        other => panic!("a rebinding page opened the stream: {other:?}"),
    }
    // The daemon's Host, a foreign page's Origin.
    match tokio_tungstenite::connect_async(req(&a, "http://evil.example")).await {
        Err(tokio_tungstenite::tungstenite::Error::Http(r)) => assert_eq!(r.status(), 403),
        other => panic!("a foreign page opened the stream: {other:?}"),
    }
    // Its own names and a configured one are served.
    let (mut ws, _) =
        tokio_tungstenite::connect_async(req(&a, &format!("http://localhost:{port}")))
            .await
            .expect("the dashboard's origin opens the stream");
    let hello = tokio::time::timeout(Duration::from_secs(10), ws.next())
        .await
        .unwrap();
    assert!(matches!(hello, Some(Ok(Message::Text(_)))), "{hello:?}");
    for host in [
        format!("localhost:{port}"),
        format!("[::1]:{port}"),
        format!("bench.lab.example:{port}"),
    ] {
        let r = raw(&a, "GET", "/api/health", &[("Host", &host)], "").await;
        assert_eq!(r.status, 200, "{host}: {}", r.body);
    }
    d.server.shutdown().await.unwrap();
}

/// Reads until the peer closes (EOF or reset); how long that took.
async fn closed_within(s: &mut TcpStream, limit: Duration) -> Duration {
    let since = Instant::now();
    let mut buf = [0u8; 1024];
    loop {
        match tokio::time::timeout(limit.saturating_sub(since.elapsed()), s.read(&mut buf)).await {
            Err(_) => panic!("the connection is still open after {limit:?}"),
            Ok(Ok(0)) | Ok(Err(_)) => return since.elapsed(),
            Ok(Ok(_)) => {} // a 408, if hyper sends one
        }
    }
}

// Slowloris: a connection that sends part of its headers, or nothing, is closed
// after the header timeout, not held for ever.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn partial_headers_and_silent_connections_are_closed() {
    let d = common::daemon("").await;
    let a = addr(&d);
    let mut partial = TcpStream::connect(&a).await.unwrap();
    partial
        .write_all(format!("GET /api/status HTTP/1.1\r\nHost: {a}\r\nX-Slow: 1").as_bytes())
        .await
        .unwrap();
    let mut silent = TcpStream::connect(&a).await.unwrap();
    // A kept-alive connection that goes quiet after one answer.
    let mut idle = TcpStream::connect(&a).await.unwrap();
    idle.write_all(format!("GET /api/health HTTP/1.1\r\nHost: {a}\r\n\r\n").as_bytes())
        .await
        .unwrap();
    let limit = Duration::from_secs(25);
    let (p, s, i) = tokio::join!(
        closed_within(&mut partial, limit),
        closed_within(&mut silent, limit),
        closed_within(&mut idle, limit),
    );
    // Not before the timeout either: a slow but honest client gets its time.
    for t in [p, s, i] {
        assert!(t >= Duration::from_secs(5), "closed after only {t:?}");
    }
    assert_eq!(
        raw(&a, "GET", "/api/health", &[("Host", &a)], "")
            .await
            .status,
        200
    );
    d.server.shutdown().await.unwrap();
}

// The daemon reads nothing from a WebSocket client but pongs and its close: a
// message above a few KiB closes the connection with 1009, and 15 MiB does not
// make the daemon buffer it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_oversized_websocket_message_closes_the_connection_with_1009() {
    let d = common::daemon("").await;
    let a = addr(&d);
    let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{a}/ws"))
        .await
        .unwrap();
    ws.send(Message::Text("x".repeat(8 * 1024).into()))
        .await
        .unwrap();
    let since = Instant::now();
    let code = loop {
        assert!(since.elapsed() < Duration::from_secs(20), "still open");
        match tokio::time::timeout(Duration::from_secs(20), ws.next())
            .await
            .unwrap()
        {
            Some(Ok(Message::Close(Some(f)))) => break u16::from(f.code),
            Some(Ok(_)) => continue,
            other => panic!("no close frame: {other:?}"),
        }
    };
    assert_eq!(code, 1009);
    // 15 MiB in one message: the daemon drops the client at the frame's header.
    let (mut big, _) = tokio_tungstenite::connect_async(format!("ws://{a}/ws"))
        .await
        .unwrap();
    let sent = tokio::time::timeout(
        Duration::from_secs(20),
        big.send(Message::Binary(vec![0u8; 15 * 1024 * 1024].into())),
    )
    .await;
    if let Ok(Ok(())) = sent {
        let since = Instant::now();
        loop {
            assert!(
                since.elapsed() < Duration::from_secs(20),
                "still open after 15 MiB"
            );
            match tokio::time::timeout(Duration::from_secs(20), big.next())
                .await
                .unwrap()
            {
                Some(Ok(Message::Close(_))) | None | Some(Err(_)) => break,
                Some(Ok(_)) => {}
            }
        }
    }
    // Both clients are let go by the daemon (not just closed on this side).
    let since = Instant::now();
    while d
        .server
        .daemon
        .ws_clients
        .load(std::sync::atomic::Ordering::Relaxed)
        > 0
    {
        assert!(
            since.elapsed() < Duration::from_secs(20),
            "the daemon still serves them"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert_eq!(
        raw(&a, "GET", "/api/health", &[("Host", &a)], "")
            .await
            .status,
        200
    );
    d.server.shutdown().await.unwrap();
}

// `[server] max_connections`: one connection more is told so (503) and closed;
// when one closes, a new one is served again.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn one_connection_too_many_is_refused_with_503() {
    let d = common::daemon("[server]\nmax_connections = 3").await;
    let a = addr(&d);
    let mut held = Vec::new();
    for _ in 0..3 {
        let mut s = TcpStream::connect(&a).await.unwrap();
        // A full answer proves the daemon accepted and serves it; keep-alive
        // keeps it.
        s.write_all(format!("GET /api/health HTTP/1.1\r\nHost: {a}\r\n\r\n").as_bytes())
            .await
            .unwrap();
        let mut buf = vec![0u8; 4096];
        let n = tokio::time::timeout(Duration::from_secs(10), s.read(&mut buf))
            .await
            .unwrap()
            .unwrap();
        assert!(String::from_utf8_lossy(&buf[..n]).starts_with("HTTP/1.1 200"));
        held.push(s);
    }
    let r = raw(&a, "GET", "/api/health", &[("Host", &a)], "").await;
    r.refused(503, "too_many_connections");
    assert!(
        r.json()["message"]
            .as_str()
            .unwrap()
            .contains("max_connections"),
        "{}",
        r.body
    );
    held.pop();
    let since = Instant::now();
    loop {
        let r = raw(&a, "GET", "/api/health", &[("Host", &a)], "").await;
        if r.status == 200 {
            break;
        }
        assert!(
            since.elapsed() < Duration::from_secs(10),
            "no place freed: {}",
            r.body
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    d.server.shutdown().await.unwrap();
}

// The minor items, one test each: query errors name their parameter; `name` is
// counted in characters; ids are plain decimals; a key twice is refused; `bearer`
// is the Bearer scheme.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn query_errors_name_their_parameter() {
    let d = common::daemon("").await;
    let a = addr(&d);
    for (path, field) in [
        ("/api/experiments?limit=abc", "limit"),
        ("/api/experiments?offset=-1", "offset"),
        ("/api/experiments?bogus=1", "bogus"),
        ("/api/webhooks/deliveries?limit=x", "limit"),
        ("/api/experiments/1/samples?format=csv&x=1", "x"),
    ] {
        let r = raw(&a, "GET", path, &[("Host", &a)], "").await;
        r.refused(400, "invalid_query");
        assert_eq!(r.json()["field"], field, "{path}: {}", r.body);
    }
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn names_are_limited_in_characters_not_bytes() {
    let d = common::daemon("").await;
    let a = addr(&d);
    let hs = [("Host", a.as_str()), ("Content-Type", "application/json")];
    let name = "é".repeat(200);
    let r = raw(
        &a,
        "POST",
        "/api/experiments",
        &hs,
        &format!(r#"{{"duration_s": 0.2, "name": "{name}"}}"#),
    )
    .await;
    assert_eq!(r.status, 201, "200 characters (400 bytes): {}", r.body);
    assert_eq!(r.json()["name"], name);
    let r = raw(
        &a,
        "POST",
        "/api/experiments",
        &hs,
        &format!(r#"{{"duration_s": 0.2, "name": "{name}é"}}"#),
    )
    .await;
    r.refused(422, "invalid");
    assert_eq!(r.json()["field"], "name");
    assert_eq!(total(&d).await, 1);
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ids_are_plain_decimals() {
    let d = common::daemon("").await;
    let a = addr(&d);
    let hs = [("Host", a.as_str()), ("Content-Type", "application/json")];
    let r = raw(
        &a,
        "POST",
        "/api/experiments",
        &hs,
        r#"{"duration_s": 0.2}"#,
    )
    .await;
    let id = r.json()["id"].as_i64().unwrap();
    for bad in [format!("+{id}"), format!("0{id}"), format!("-{id}")] {
        for path in [
            format!("/api/experiments/{bad}"),
            format!("/api/experiments/{bad}/provenance"),
        ] {
            let r = raw(&a, "GET", &path, &hs[..1], "").await;
            r.refused(400, "invalid_id");
            assert_eq!(r.json()["field"], "id");
        }
    }
    assert_eq!(
        raw(&a, "GET", &format!("/api/experiments/{id}"), &hs[..1], "")
            .await
            .status,
        200
    );
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn duplicate_json_keys_are_refused() {
    let d = common::daemon("").await;
    let a = addr(&d);
    let hs = [("Host", a.as_str()), ("Content-Type", "application/json")];
    for (method, path, body, field) in [
        (
            "POST",
            "/api/experiments",
            r#"{"duration_s": 0.2, "duration_s": 3600}"#,
            "duration_s",
        ),
        (
            "POST",
            "/api/experiments",
            r#"{"duration_s": 1, "faults": [{"kind": "abrupt", "target": "sensor", "start_s": 0.5, "magnitude": 0.1, "magnitude": 5}]}"#,
            "faults[0].magnitude",
        ),
        (
            "PUT",
            "/api/residual",
            r#"{"lower": -1, "upper": 1, "upper": 2}"#,
            "upper",
        ),
        (
            "POST",
            "/api/calibrations",
            r#"{"runs": 1, "runs": 50}"#,
            "runs",
        ),
    ] {
        let r = raw(&a, method, path, &hs, body).await;
        r.refused(422, "invalid");
        assert_eq!(r.json()["field"], field, "{body}: {}", r.body);
    }
    assert_eq!(total(&d).await, 0);
    d.server.shutdown().await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_bearer_scheme_is_case_insensitive() {
    const TOKEN: &str = "a-long-enough-lab-token";
    let d = common::daemon(&format!("[server]\ntoken = \"{TOKEN}\"")).await;
    let a = addr(&d);
    let json = ("Content-Type", "application/json");
    for scheme in ["Bearer", "bearer", "BEARER"] {
        let auth = format!("{scheme} {TOKEN}");
        let r = raw(
            &a,
            "POST",
            "/api/experiments",
            &[("Host", &a), json, ("Authorization", &auth)],
            r#"{"duration_s": 0.2}"#,
        )
        .await;
        assert_eq!(r.status, 201, "{scheme}: {}", r.body);
    }
    let r = raw(
        &a,
        "POST",
        "/api/experiments",
        &[
            ("Host", &a),
            json,
            ("Authorization", &format!("Basic {TOKEN}")),
        ],
        r#"{"duration_s": 0.2}"#,
    )
    .await;
    r.refused(401, "unauthorized");
    d.server.shutdown().await.unwrap();
}
