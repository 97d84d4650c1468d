//! End-to-end: the `motorlab-wsload` binary against a fake daemon on 127.0.0.1 that
//! speaks the stream protocol (hello, then `samples` frames of 8 samples at 25 frames/s,
//! i.e. a 200 Hz loop), with known losses on one connection and, in the slow-client
//! test, a send timeout that drops clients that do not read.

mod common;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use futures_util::{SinkExt, StreamExt};
use serde_json::Value;
use tokio::net::{TcpSocket, TcpStream};
use tokio::time::{Instant, sleep_until, timeout};
use tokio_tungstenite::accept_async;
use tokio_tungstenite::tungstenite::Message;

use common::{json_of, run_tool};

const SAMPLES_PER_FRAME: u64 = 8;
const PERIOD_S: f64 = 0.005;
const FRAME_PERIOD: Duration = Duration::from_millis(40); // 8 × 5 ms

/// Losses of the first connection: frame k0+5 is dropped silently (8 samples), frames
/// k0+10 and k0+11 are replaced by one gap frame (16 samples).
const SILENT_LOST: u64 = 8;
const GAP_MISSED: u64 = 16;

#[derive(Clone)]
struct FakeConfig {
    /// Drop ticks (as above) on the first connection.
    lossy_first: bool,
    /// Extra bytes in every samples frame (to fill a slow client's buffers quickly).
    pad: usize,
    /// A send that takes longer drops the client.
    send_timeout: Duration,
    /// SO_SNDBUF of the server's sockets (`None`: the kernel's, autotuned up to MiBs).
    send_buffer: Option<u32>,
}

/// The loop's clock: tick 0 at `instant` / `unix_ms`.
#[derive(Clone, Copy)]
struct Epoch {
    instant: Instant,
    unix_ms: f64,
}

/// Starts the fake daemon on its own thread and runtime; returns its address.
fn start_fake(cfg: FakeConfig) -> SocketAddr {
    let (addr_tx, addr_rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let rt = tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async move {
            let socket = TcpSocket::new_v4().unwrap();
            if let Some(size) = cfg.send_buffer {
                // Accepted sockets inherit it (and lose the kernel's autotuning).
                socket.set_send_buffer_size(size).unwrap();
            }
            socket.bind("127.0.0.1:0".parse().unwrap()).unwrap();
            let listener = socket.listen(1024).unwrap();
            addr_tx.send(listener.local_addr().unwrap()).unwrap();
            let epoch = Epoch {
                instant: Instant::now(),
                unix_ms: SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .unwrap()
                    .as_secs_f64()
                    * 1000.0,
            };
            // Spliced in before a samples frame's closing brace.
            let pad: Arc<str> = if cfg.pad == 0 {
                "".into()
            } else {
                format!(r#","pad":"{}""#, "x".repeat(cfg.pad)).into()
            };
            let conns = AtomicU64::new(0);
            loop {
                let Ok((stream, _)) = listener.accept().await else {
                    continue;
                };
                let idx = conns.fetch_add(1, Ordering::Relaxed);
                let lossy = cfg.lossy_first && idx == 0;
                tokio::spawn(serve(
                    stream,
                    epoch,
                    lossy,
                    Arc::clone(&pad),
                    cfg.send_timeout,
                ));
            }
        });
    });
    addr_rx
        .recv_timeout(Duration::from_secs(5))
        .expect("fake daemon did not start")
}

fn samples_frame(k: u64, epoch: Epoch, pad: &str) -> String {
    let first = k * SAMPLES_PER_FRAME;
    let ticks: Vec<u64> = (first..first + SAMPLES_PER_FRAME).collect();
    let t_s: Vec<f64> = ticks.iter().map(|&t| t as f64 * PERIOD_S).collect();
    let y: Vec<f64> = ticks
        .iter()
        .map(|&t| 150.0 + (t % 7) as f64 * 0.1)
        .collect();
    let y_hat: Vec<f64> = y.iter().map(|v| v - 0.05).collect();
    let r: Vec<f64> = y.iter().zip(&y_hat).map(|(a, b)| a - b).collect();
    let v = serde_json::json!({
        "type": "samples",
        "experiment_id": null,
        "first_tick": first,
        // The first sample came out of the loop at its tick's time.
        "unix_ms": epoch.unix_ms + first as f64 * PERIOD_S * 1000.0,
        "t_s": t_s,
        "u_v": vec![6.0; SAMPLES_PER_FRAME as usize],
        "y": y,
        "y_hat": y_hat,
        "r": r,
        "alarm": vec![false; SAMPLES_PER_FRAME as usize],
    });
    let mut s = v.to_string();
    if !pad.is_empty() {
        s.pop(); // the closing brace
        s.push_str(pad);
        s.push('}');
    }
    s
}

/// One client: hello, then every frame of the loop from the next one due.
async fn serve(
    stream: TcpStream,
    epoch: Epoch,
    lossy: bool,
    pad: Arc<str>,
    send_timeout: Duration,
) {
    let Ok(ws) = accept_async(stream).await else {
        return;
    };
    let (mut tx, mut rx) = ws.split();
    // Read what the client sends (pings, close) so the connection stays healthy.
    let reader = tokio::spawn(async move { while let Some(Ok(_)) = rx.next().await {} });
    let hello = r#"{"type":"hello","version":"fake-0","period_s":0.005,"samples_per_frame":8}"#;
    if tx.send(Message::text(hello)).await.is_err() {
        reader.abort();
        return;
    }
    let k0 = (epoch.instant.elapsed().as_secs_f64() / FRAME_PERIOD.as_secs_f64()).floor() as u64;
    let mut k = k0;
    loop {
        sleep_until(epoch.instant + FRAME_PERIOD * (k as u32 + 1)).await;
        let msg = if lossy && (k == k0 + 5 || k == k0 + 10) {
            None
        } else if lossy && k == k0 + 11 {
            let from = (k0 + 10) * SAMPLES_PER_FRAME;
            Some(format!(
                r#"{{"type":"gap","from_tick":{from},"to_tick":{},"missed":{GAP_MISSED}}}"#,
                from + GAP_MISSED - 1
            ))
        } else if k % 20 == 7 {
            // Now and then an event, which the tool only counts.
            let _ = timeout(
                send_timeout,
                tx.send(Message::text(r#"{"type":"alarm","alarm":true,"r":0.4}"#)),
            )
            .await;
            Some(samples_frame(k, epoch, &pad))
        } else {
            Some(samples_frame(k, epoch, &pad))
        };
        k += 1;
        let Some(msg) = msg else { continue };
        match timeout(send_timeout, tx.send(Message::text(msg))).await {
            Ok(Ok(())) => {}
            // Too slow, or gone: drop it (both halves, so the socket closes).
            _ => break,
        }
    }
    reader.abort();
}

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|s| (*s).to_owned()).collect()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap_or_else(|| panic!("not a number: {v}"))
}

fn u(v: &Value) -> u64 {
    v.as_u64().unwrap_or_else(|| panic!("not a count: {v}"))
}

#[test]
fn twenty_clients_figures() {
    let addr = start_fake(FakeConfig {
        lossy_first: true,
        pad: 0,
        send_timeout: Duration::from_secs(5),
        send_buffer: None,
    });
    let url = format!("ws://{addr}/ws");
    let pid = std::process::id().to_string();
    let seconds = 2.0;
    let (code, out, err) = run_tool(
        &args(&[
            "--url",
            &url,
            "--clients",
            "20",
            "--seconds",
            "2",
            "--pid",
            &pid,
            "--json",
        ]),
        // A failure bound: the tool ends by itself after its 2 s (and its set-up).
        Duration::from_secs(60),
    );
    assert_eq!(code, Some(0), "stderr: {err}\nstdout: {out}");
    eprintln!("{out}");
    let r = json_of(&out);

    // Connections.
    assert_eq!(u(&r["clients"]), 20);
    assert_eq!(u(&r["connect"]["connected"]), 20, "{r}");
    assert_eq!(u(&r["connect"]["failed"]), 0);
    assert_eq!(u(&r["connect"]["reading"]), 20);
    assert_eq!(u(&r["connect"]["slow"]), 0);
    assert!(f(&r["connect"]["ms_max"]) >= 0.0);
    let duration = f(&r["duration_s"]);
    // It measured what it was asked to (connecting and closing 20 clients adds a
    // little; a loaded machine more).
    assert!(
        duration >= seconds && duration < seconds + 10.0,
        "duration {duration}"
    );

    // Frames and samples: 200 samples/s for about `seconds` each (a client misses
    // what came before it connected), minus the 24 dropped on one of them.
    assert_eq!(u(&r["frames"]["hello"]), 20);
    assert_eq!(u(&r["frames"]["gap"]), 1);
    assert_eq!(u(&r["frames"]["invalid"]), 0);
    assert!(u(&r["frames"]["alarm"]) >= 20, "{r}");
    let samples_frames = u(&r["frames"]["samples"]);
    let total = u(&r["samples"]["total"]);
    assert_eq!(total, samples_frames * SAMPLES_PER_FRAME);
    let max_per_client = 200.0 * seconds + 2.0 * SAMPLES_PER_FRAME as f64;
    let min_per_client = 200.0 * (seconds - 0.5) - (SILENT_LOST + GAP_MISSED) as f64;
    let (pmin, pmax) = (
        u(&r["samples"]["per_client_min"]) as f64,
        u(&r["samples"]["per_client_max"]) as f64,
    );
    assert!(
        pmin >= min_per_client && pmax <= max_per_client,
        "per client {pmin}..{pmax}: {r}"
    );
    assert!(total as f64 >= 20.0 * min_per_client && total as f64 <= 20.0 * max_per_client);
    let rate = f(&r["samples"]["rate_hz_mean"]);
    assert!((160.0..=230.0).contains(&rate), "rate {rate}");

    // Losses: exactly what the fake dropped, on one client.
    assert_eq!(u(&r["lost"]["total"]), SILENT_LOST + GAP_MISSED, "{r}");
    assert_eq!(u(&r["lost"]["per_client_max"]), SILENT_LOST + GAP_MISSED);
    assert_eq!(u(&r["lost"]["clients_with_loss"]), 1);
    assert_eq!(u(&r["lost"]["unannounced"]), SILENT_LOST);
    assert_eq!(u(&r["lost"]["rewinds"]), 0);
    assert_eq!(u(&r["gaps"]["frames"]), 1);
    assert_eq!(u(&r["gaps"]["missed"]), GAP_MISSED);

    // Latency: every frame leaves one frame period (40 ms) after its first sample.
    let l = &r["latency_ms"];
    assert_eq!(u(&l["frames"]), samples_frames);
    let (p50, p99, p999, max) = (f(&l["p50"]), f(&l["p99"]), f(&l["p999"]), f(&l["max"]));
    assert!(f(&l["min"]) >= 0.0 && u(&l["negative"]) == 0, "{l}");
    assert!(
        p50 >= 30.0 && p50 <= p99 && p99 <= p999 && p999 <= max && max < 2000.0,
        "{l}"
    );

    // No disconnects; the "daemon" here is this test process.
    assert_eq!(u(&r["disconnects"]["reading"]["disconnected"]), 0);
    assert_eq!(u(&r["disconnects"]["slow"]["clients"]), 0);
    let d = &r["daemon"];
    assert_eq!(d["pid"].as_u64(), Some(u64::from(std::process::id())));
    assert!(u(&d["samples"]) >= 4, "{d}");
    assert!(f(&d["cpu_percent_avg"]) >= 0.0);
    assert!(f(&d["rss_peak_mib"]) > 0.0 && f(&d["rss_final_mib"]) > 0.0);
    assert!(f(&d["rss_peak_mib"]) >= f(&d["rss_final_mib"]));
    assert_eq!(d["exited"], Value::Bool(false));
}

#[test]
fn slow_clients_are_dropped_and_reported() {
    // 16 KiB frames (400 KB/s) and a small send buffer: a client that does not read
    // fills its buffers within about a second, and the fake drops it when a send
    // blocks for 300 ms.
    let addr = start_fake(FakeConfig {
        lossy_first: false,
        pad: 16 * 1024,
        send_timeout: Duration::from_millis(300),
        send_buffer: Some(16 * 1024),
    });
    let url = format!("ws://{addr}/ws");
    let (code, out, err) = run_tool(
        &args(&[
            "--url",
            &url,
            "--clients",
            "6",
            "--slow",
            "2",
            "--seconds",
            "4",
            "--json",
        ]),
        Duration::from_secs(60),
    );
    assert_eq!(code, Some(0), "stderr: {err}\nstdout: {out}");
    eprintln!("{out}");
    let r = json_of(&out);
    assert_eq!(u(&r["connect"]["connected"]), 6, "{r}");
    assert_eq!(
        (u(&r["connect"]["reading"]), u(&r["connect"]["slow"])),
        (4, 2)
    );
    let slow = &r["disconnects"]["slow"];
    assert_eq!(u(&slow["clients"]), 2);
    assert_eq!(u(&slow["disconnected"]), 2, "{r}");
    let (first, last) = (f(&slow["first_s"]), f(&slow["last_s"]));
    assert!(first > 0.0 && first <= last && last < 4.0, "{slow}");
    assert!(slow["first_reason"].is_string());
    // The readers kept up and lost nothing; slow clients are not in the latency.
    assert_eq!(u(&r["disconnects"]["reading"]["disconnected"]), 0, "{r}");
    assert_eq!(u(&r["lost"]["total"]), 0);
    assert_eq!(u(&r["frames"]["hello"]), 4);
    assert_eq!(u(&r["latency_ms"]["frames"]), u(&r["frames"]["samples"]));
    assert!(
        u(&r["samples"]["per_client_min"]) as f64 >= 200.0 * 3.0,
        "{r}"
    );
    assert_eq!(r["daemon"], Value::Null);
}

#[test]
fn text_report() {
    let addr = start_fake(FakeConfig {
        lossy_first: false,
        pad: 0,
        send_timeout: Duration::from_secs(5),
        send_buffer: None,
    });
    let url = format!("ws://{addr}/ws");
    let (code, out, err) = run_tool(
        &args(&["--url", &url, "--clients", "3", "--seconds", "1"]),
        Duration::from_secs(10),
    );
    assert_eq!(code, Some(0), "stderr: {err}");
    eprintln!("{out}");
    for want in [
        "3 connected (3 reading, 0 slow), 0 failed",
        "latency     p50 ",
        "lost        0 samples",
        "daemon      -",
    ] {
        assert!(out.contains(want), "no {want:?} in:\n{out}");
    }
}

/// One line on stderr, `motorlab-wsload: error: …`, exit status 1.
fn assert_one_error_line(code: Option<i32>, err: &str, what: &str) {
    assert_eq!(code, Some(1), "{what}: {err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "{what}: {err}");
    assert!(
        lines[0].starts_with("motorlab-wsload: error: "),
        "{what}: {err}"
    );
}

#[test]
fn no_server_is_an_error() {
    // A port nobody listens on.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let url = format!("ws://127.0.0.1:{port}/ws");
    let (code, out, err) = run_tool(
        &args(&["--url", &url, "--clients", "3", "--seconds", "1", "--json"]),
        Duration::from_secs(10),
    );
    assert_one_error_line(code, &err, "no server");
    assert!(err.contains("no client could connect"), "{err}");
    assert!(out.is_empty());
}

#[test]
fn bad_arguments_are_errors() {
    let cases: &[&[&str]] = &[
        &["--clients", "0"],
        &["--clients", "10001"],
        &["--clients", "2", "--slow", "3"],
        &["--seconds", "0"],
        &["--seconds", "3601"],
        &["--seconds", "abc"],
        &["--url", "http://127.0.0.1:1/ws"],
        &["--url", "wss://127.0.0.1:1/ws"],
        &["--url", "ws://"],
        &["--pid", "4294967295"],
        &["--frobnicate"],
    ];
    for case in cases {
        let (code, out, err) = run_tool(&args(case), Duration::from_secs(10));
        assert_one_error_line(code, &err, &format!("{case:?}"));
        assert!(out.is_empty(), "{case:?}: {out}");
    }
    let (code, out, _) = run_tool(&args(&["--help"]), Duration::from_secs(10));
    assert_eq!(code, Some(0));
    assert!(out.contains("--slow"));
}

/// Scale check, not run by default (heavy for CI): `cargo test --release -p
/// motorlab-wsload --test fake_daemon -- --ignored`.
#[test]
#[ignore = "heavy: 2000 clients"]
fn two_thousand_clients() {
    let addr = start_fake(FakeConfig {
        lossy_first: false,
        pad: 0,
        send_timeout: Duration::from_secs(5),
        send_buffer: None,
    });
    let url = format!("ws://{addr}/ws");
    let (code, out, err) = run_tool(
        &args(&[
            "--url",
            &url,
            "--clients",
            "2000",
            "--slow",
            "100",
            "--seconds",
            "5",
            "--json",
        ]),
        Duration::from_secs(30),
    );
    assert_eq!(code, Some(0), "stderr: {err}\nstdout: {out}");
    eprintln!("{out}");
    let r = json_of(&out);
    assert_eq!(u(&r["connect"]["connected"]), 2000, "{r}");
    assert_eq!(u(&r["connect"]["slow"]), 100);
    assert_eq!(u(&r["lost"]["total"]), 0);
    assert_eq!(u(&r["disconnects"]["reading"]["disconnected"]), 0);
}
