//! The WebSocket clients the daemon lets go, each for its own reason, while a
//! reading client stays: one that reads nothing (its sends stall), one that reads
//! every frame but never answers a ping, and one slower than the stream (gap frames
//! that account for every tick, then a disconnection as too slow).
//!
//! Nothing here is paced by the test's clock: the slow client reads one frame for
//! every eight the daemon broadcasts (counted in-process on the daemon's own
//! channel), during an accelerated run whose frames are full (512 samples), so a
//! fast or a loaded machine changes when things happen, not what. The durations
//! below are failure bounds only.

use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use futures_util::StreamExt;
use serde_json::Value;
use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpSocket, TcpStream};
use tokio_tungstenite::WebSocketStream;
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::protocol::CloseFrame;

mod common;

/// The default configuration, paced in real time: the live 200 Hz stream.
fn live() -> motorlab_config::Setup {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    motorlab_config::parse(&std::fs::read_to_string(&path).unwrap(), &path).unwrap()
}

/// A TCP stream with a small receive buffer whose writes can be silenced: once
/// `mute` is set, everything the client writes (its pongs among it) is swallowed.
struct Muted {
    inner: TcpStream,
    mute: Arc<AtomicBool>,
}

impl AsyncRead for Muted {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_read(cx, buf)
    }
}

impl AsyncWrite for Muted {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<std::io::Result<usize>> {
        let me = self.get_mut();
        if me.mute.load(Ordering::Relaxed) {
            Poll::Ready(Ok(buf.len()))
        } else {
            Pin::new(&mut me.inner).poll_write(cx, buf)
        }
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<std::io::Result<()>> {
        Pin::new(&mut self.get_mut().inner).poll_shutdown(cx)
    }
}

/// A WebSocket client on a socket with a receive buffer of `recv_buffer` bytes, so
/// that a client that reads slowly or not at all stalls the daemon's sends within a
/// few kilobytes.
async fn client(
    addr: std::net::SocketAddr,
    recv_buffer: u32,
    mute: &Arc<AtomicBool>,
) -> WebSocketStream<Muted> {
    let socket = TcpSocket::new_v4().unwrap();
    socket.set_recv_buffer_size(recv_buffer).unwrap();
    let stream = Muted {
        inner: socket.connect(addr).await.unwrap(),
        mute: Arc::clone(mute),
    };
    let (ws, _) = tokio_tungstenite::client_async(format!("ws://{addr}/ws"), stream)
        .await
        .unwrap();
    ws
}

/// A client that reads everything, in a task of its own; true if it was still
/// connected when stopped.
fn reader(addr: std::net::SocketAddr) -> (Arc<AtomicBool>, tokio::task::JoinHandle<bool>) {
    let stop = Arc::new(AtomicBool::new(false));
    let done = Arc::clone(&stop);
    let task = tokio::spawn(async move {
        let (mut ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws"))
            .await
            .unwrap();
        while !done.load(Ordering::Relaxed) {
            match tokio::time::timeout(Duration::from_millis(100), ws.next()).await {
                Ok(Some(Ok(_))) | Err(_) => {}
                Ok(_) => return false,
            }
        }
        true
    });
    (stop, task)
}

/// Waits until the daemon counts `n` clients (≤ `limit`, a failure bound).
async fn wait_clients(d: &common::Daemon, n: usize, limit: Duration) {
    let since = Instant::now();
    loop {
        let now = d.server.daemon.ws_clients.load(Ordering::Relaxed);
        if now == n {
            return;
        }
        assert!(
            since.elapsed() < limit,
            "{now} clients connected, waited for {n}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Reads until the daemon closes the connection; the close frame.
async fn until_closed(ws: &mut WebSocketStream<Muted>) -> Option<CloseFrame> {
    loop {
        match tokio::time::timeout(Duration::from_secs(60), ws.next()).await {
            Ok(Some(Ok(Message::Close(c)))) => return c,
            Ok(Some(Ok(_))) => {}
            Ok(Some(Err(e))) => panic!("the connection failed instead of closing: {e}"),
            Ok(None) => return None,
            Err(_) => panic!("not closed within 60 s of silence"),
        }
    }
}

// A client that reads nothing stalls the daemon's sends: it is disconnected (a
// send that does not complete, or the pings it does not answer), while a reading
// client stays.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_reads_nothing_is_disconnected() {
    let d = common::daemon_with(live()).await;
    let addr = d.server.addr;
    let _stalled = client(addr, 2048, &Arc::new(AtomicBool::new(false))).await;
    let (stop, read) = reader(addr);
    wait_clients(&d, 2, Duration::from_secs(30)).await;
    wait_clients(&d, 1, Duration::from_secs(90)).await;
    stop.store(true, Ordering::Relaxed);
    assert!(read.await.unwrap(), "the reading client stayed connected");
    d.server.shutdown().await.unwrap();
}

// A client that reads every frame but never answers a ping (its pongs are
// swallowed) is disconnected for that, and not before the pong timeout (15 s).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_that_never_answers_pings_is_disconnected() {
    let d = common::daemon_with(live()).await;
    let addr = d.server.addr;
    let mute = Arc::new(AtomicBool::new(false));
    let since = Instant::now();
    let mut ws = client(addr, 64 * 1024, &mute).await;
    mute.store(true, Ordering::Relaxed);
    let (stop, read) = reader(addr);
    let close = until_closed(&mut ws).await.expect("a close frame");
    assert_eq!(u16::from(close.code), 1008, "{close:?}");
    assert_eq!(close.reason.as_str(), "not reading: no answer to pings");
    assert!(
        since.elapsed() >= Duration::from_secs(15),
        "closed after {:?}, before the pong timeout",
        since.elapsed()
    );
    wait_clients(&d, 1, Duration::from_secs(30)).await;
    stop.store(true, Ordering::Relaxed);
    assert!(read.await.unwrap(), "the reading client stayed connected");
    d.server.shutdown().await.unwrap();
}

// During an accelerated run, a client that takes one frame for every eight the
// daemon broadcasts falls more than the daemon's buffer behind (the kernel's
// buffers hold a few of these frames: the daemon bounds them): it is told so in
// `gap` frames that name exactly the ticks it missed (the stream it sees, with its
// gaps, has no other hole than the periods the loop itself missed), and once it
// has lagged more than three times within the lag window it is disconnected as too
// slow. A reading client stays.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_slower_than_the_stream_gets_gaps_then_is_disconnected() {
    const EVERY: usize = 8;
    let d = common::daemon("").await;
    let addr = d.server.addr;
    let mut broadcast = d.server.daemon.frames.subscribe();
    // A receive buffer of 64 KiB, not the 2 KiB of the client that reads nothing:
    // with a window that small, Linux's receiver withholds the window updates of a
    // client that does read (silly-window avoidance), and the daemon's sends wait
    // on TCP's persist timer, seconds apart, until its 5 s send timeout drops the
    // connection without a close. 64 KiB is still nothing beside the daemon's
    // channel (FRAME_BUFFER frames of ~40 kB), so the lag happens there.
    let mut ws = client(addr, 64 * 1024, &Arc::new(AtomicBool::new(false))).await;
    let (stop, read) = reader(addr);
    wait_clients(&d, 2, Duration::from_secs(30)).await;
    // A day of samples, unpaced: far longer than the test needs.
    let r = d
        .http
        .post(format!("{}/api/experiments", d.base))
        .header("content-type", "application/json")
        .body(r#"{"duration_s": 86400}"#)
        .send()
        .await
        .unwrap();
    assert_eq!(r.status().as_u16(), 201);

    let mut last_tick: Option<u64> = None;
    let mut holes = 0;
    let mut gaps: Vec<Value> = Vec::new();
    let mut broadcast_frames = 0;
    let close = loop {
        // A failure bound: the disconnection comes a few times FRAME_BUFFER frames in.
        assert!(
            broadcast_frames < 100 * motorlab_server::daemon::FRAME_BUFFER,
            "still connected after {broadcast_frames} frames, {} gaps",
            gaps.len()
        );
        broadcast_frames += EVERY;
        for _ in 0..EVERY {
            match tokio::time::timeout(Duration::from_secs(60), broadcast.recv()).await {
                Ok(Ok(_)) => {}
                // The test's own subscriber fell behind: those frames were sent too.
                Ok(Err(tokio::sync::broadcast::error::RecvError::Lagged(_))) => {}
                other => panic!("the daemon's stream ended: {other:?}"),
            }
        }
        let m = match tokio::time::timeout(Duration::from_secs(60), ws.next()).await {
            Ok(Some(Ok(m))) => m,
            other => panic!(
                "the slow client's stream ended without a close: {other:?}; gaps {gaps:?}, last tick {last_tick:?}"
            ),
        };
        let text = match m {
            Message::Text(t) => t,
            Message::Close(c) => break c.expect("a close frame with a reason"),
            _ => continue,
        };
        let v: Value = serde_json::from_str(&text).unwrap();
        match v["type"].as_str() {
            Some("gap") => {
                assert_eq!(v["reason"], "this client fell behind", "{v}");
                assert!(v["missed_frames"].as_u64() > Some(0), "{v}");
                if let Some(l) = last_tick {
                    assert_eq!(
                        v["from_tick"],
                        l + 1,
                        "the gap starts after the last tick seen: {v}"
                    );
                }
                let (from, to) = (
                    v["from_tick"].as_u64().unwrap(),
                    v["to_tick"].as_u64().unwrap(),
                );
                assert_eq!(v["missed"], to + 1 - from, "{v}");
                last_tick = Some(to);
                gaps.push(v);
            }
            Some("samples") => {
                let first = v["first_tick"].as_u64().unwrap();
                let n = v["t_s"].as_array().unwrap().len() as u64;
                if let Some(l) = last_tick {
                    assert!(first > l, "ticks go forward: {first} after {l}");
                    holes += first - (l + 1);
                }
                last_tick = Some(first + n - 1);
            }
            _ => {}
        }
    };
    assert_eq!(u16::from(close.code), 1008, "{close:?}");
    assert_eq!(
        close.reason.as_str(),
        "too slow: the stream stays ahead of this client"
    );
    // Three lags are allowed, each told in a gap frame; the fourth disconnects.
    assert_eq!(gaps.len(), 3, "{gaps:?}");
    let missed = d.server.daemon.status.snapshot().missed_periods;
    assert!(
        holes <= missed,
        "{holes} ticks missing besides the gaps; the loop missed {missed} periods"
    );
    wait_clients(&d, 1, Duration::from_secs(30)).await;
    stop.store(true, Ordering::Relaxed);
    assert!(read.await.unwrap(), "the reading client stayed connected");
    d.server.shutdown().await.unwrap();
}
