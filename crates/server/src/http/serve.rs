//! The HTTP server's accept loop: bounded in time and in number.
//!
//! `axum::serve` gives no way to set hyper's header-read timeout, so a client that
//! sent part of its headers (slowloris) or nothing at all held its connection for
//! ever, and it accepts without limit. This loop serves each connection with
//! hyper's HTTP/1.1 builder directly:
//!
//! - **header timeout** [`HEADER_TIMEOUT`]: a request's headers must arrive whole
//!   within it; hyper starts that clock when the connection opens and again each
//!   time it goes idle after an answer, so the same bound is also the idle
//!   timeout of a kept-alive connection that sends nothing;
//! - **connection cap** `[server] max_connections`: one more is answered
//!   `503 {"error": "too_many_connections", ..}` and closed (a client sees why;
//!   the log says so, at most once a second). A WebSocket counts as long as it
//!   is open: the permit travels with the socket into the upgrade.
//!
//! The key decision: HTTP/1.1 only (no h2c). Browsers never speak cleartext
//! HTTP/2, and every bound above is then one well-understood hyper setting.
//! Each accepted socket gets the small send buffer of [`SEND_BUFFER_BYTES`];
//! shutdown stops accepting and lets requests in flight finish.

use std::io;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};

/// The kernel's send buffer for each connection (`SO_SNDBUF`; Linux doubles it).
/// Left to itself Linux grows it to `net.ipv4.tcp_wmem`'s maximum (4 MiB by
/// default) per client: a WebSocket client that falls behind would then hide behind
/// megabytes of stream already handed to the kernel, its pings queued after them,
/// instead of showing in the daemon's own accounting (gap frames, a lag
/// disconnection). 128 KiB still keeps a download on a LAN near wire speed.
pub const SEND_BUFFER_BYTES: usize = 128 * 1024;

/// How long a client may take to send a request's headers, and how long a
/// kept-alive connection may stay silent.
pub const HEADER_TIMEOUT: Duration = Duration::from_secs(10);

/// A socket that holds its place among the connections until it is dropped.
struct Counted {
    io: TcpStream,
    _permit: OwnedSemaphorePermit,
}

impl AsyncRead for Counted {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_read(cx, buf)
    }
}

impl AsyncWrite for Counted {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.io).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.io).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.io).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.io.is_write_vectored()
    }
}

/// Serves `app` on `listener` until `stop` resolves, then waits for the requests
/// in flight.
pub(crate) async fn serve(
    listener: TcpListener,
    app: Router,
    max_connections: usize,
    stop: tokio::sync::oneshot::Receiver<()>,
) -> io::Result<()> {
    let permits = Arc::new(Semaphore::new(max_connections));
    let (closing_tx, closing) = watch::channel(false);
    let last_refusal_log: Arc<Mutex<Option<Instant>>> = Arc::new(Mutex::new(None));
    let mut stop = std::pin::pin!(stop);
    let mut tasks = tokio::task::JoinSet::new();
    loop {
        let accepted = tokio::select! {
            a = listener.accept() => a,
            _ = &mut stop => break,
        };
        // Reap finished connections, so the set does not grow with the daemon's age.
        while tasks.try_join_next().is_some() {}
        let (tcp, peer) = match accepted {
            Ok(a) => a,
            Err(e) => {
                // Out of descriptors or the like: wait instead of spinning, as
                // axum::serve does.
                tracing::warn!("accepting a connection: {e}");
                tokio::time::sleep(Duration::from_millis(100)).await;
                continue;
            }
        };
        // Best effort: without it a connection only buffers more.
        let _ = socket2::SockRef::from(&tcp).set_send_buffer_size(SEND_BUFFER_BYTES);
        // No Nagle: an alarm frame is small and must leave at once. With Nagle on,
        // a frame written while the previous one is unacknowledged waits for the
        // client's delayed ACK (40 ms on Linux): the bus benchmark's WebSocket peer
        // had p50 0.7 ms and p99 40.5 ms from exactly that.
        let _ = tcp.set_nodelay(true);
        let Ok(permit) = Arc::clone(&permits).try_acquire_owned() else {
            let log = Arc::clone(&last_refusal_log);
            tasks.spawn(refuse(tcp, peer, max_connections, log));
            continue;
        };
        let io = TokioIo::new(Counted {
            io: tcp,
            _permit: permit,
        });
        let service = TowerToHyperService::new(app.clone());
        let mut closing = closing.clone();
        tasks.spawn(async move {
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder
                .timer(TokioTimer::new())
                .header_read_timeout(HEADER_TIMEOUT)
                .keep_alive(true);
            let conn = builder.serve_connection(io, service).with_upgrades();
            let mut conn = std::pin::pin!(conn);
            tokio::select! {
                r = conn.as_mut() => {
                    if let Err(e) = r {
                        tracing::debug!("connection from {peer}: {e}");
                    }
                    return;
                }
                _ = closing.wait_for(|c| *c) => {}
            }
            // Shutting down: finish the request in flight, take no more.
            conn.as_mut().graceful_shutdown();
            let _ = conn.await;
        });
    }
    let _ = closing_tx.send(true);
    drop(listener);
    while tasks.join_next().await.is_some() {}
    Ok(())
}

/// One connection too many: a 503 that says why, then the close.
async fn refuse(
    mut tcp: TcpStream,
    peer: std::net::SocketAddr,
    max: usize,
    last_log: Arc<Mutex<Option<Instant>>>,
) {
    {
        let mut last = last_log
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if last.is_none_or(|t| t.elapsed() >= Duration::from_secs(1)) {
            *last = Some(Instant::now());
            tracing::warn!(
                "refusing a connection from {peer}: {max} connections are open (server.max_connections)"
            );
        }
    }
    let body = super::error::ApiError::new(
        axum::http::StatusCode::SERVICE_UNAVAILABLE,
        "too_many_connections",
        format!("the daemon serves at most {max} connections at once (server.max_connections); try again later"),
    )
    .to_json();
    let answer = format!(
        "HTTP/1.1 503 Service Unavailable\r\ncontent-type: application/json\r\ncontent-length: {}\r\nretry-after: 1\r\nconnection: close\r\n\r\n{body}",
        body.len()
    );
    let _ = tokio::time::timeout(Duration::from_secs(2), async {
        tcp.write_all(answer.as_bytes()).await?;
        tcp.shutdown().await?;
        // Read what the client sent until it closes: closing a socket with unread
        // data resets it, and the reset can destroy the answer before it is read.
        let mut sink = [0u8; 4096];
        let mut left: usize = 64 * 1024;
        while left > 0 {
            match tokio::io::AsyncReadExt::read(&mut tcp, &mut sink).await? {
                0 => break,
                n => left = left.saturating_sub(n),
            }
        }
        Ok::<(), io::Error>(())
    })
    .await;
}
