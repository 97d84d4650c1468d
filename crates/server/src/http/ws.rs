//! `/ws`: the live stream.
//!
//! On connect a client gets `hello`, then a backfill (the last seconds of samples, or
//! everything from `?since_tick=N` that is still kept), then live frames. Each client
//! reads the hub's `broadcast` channel at its own pace: one that falls more than the
//! channel's length behind loses the oldest frames and is told so in a `gap` frame
//! with the ticks it missed; one that stays behind (a fourth gap within
//! [`LAG_WINDOW_FRAMES`] frames of the stream, a send that does not complete in 5 s,
//! or no answer to pings for 15 s) is disconnected. Neither ever slows the loop, the
//! recorder or the other clients.
//!
//! The stream is read-only: a client's own messages (and frames) are limited to
//! [`MAX_CLIENT_MESSAGE_BYTES`], and more closes it with 1009. Which pages may open
//! it (`Host`, `Origin`) is judged before the upgrade, by [`crate::http::access`].
//!
//! The lag window is counted in frames, not seconds: the frame rate is about 30 per
//! second live and far more in an accelerated run, and a client is too slow by how
//! much of the stream it keeps up with, whatever the stream's pace.

use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use axum::extract::ws::{CloseFrame, Message, WebSocket, WebSocketUpgrade};
use axum::extract::{Query, State};
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use futures_util::{SinkExt, StreamExt};
use serde::Deserialize;
use tokio::sync::broadcast::error::RecvError;

use super::error::ApiError;
use crate::daemon::{Daemon, Frame};
// As `wire`: `frames` here is this client's receiver.
use crate::frames as wire;

const SEND_TIMEOUT: Duration = Duration::from_secs(5);
const LAGS_ALLOWED: usize = 3;
/// The stretch of the stream, in frames, within which more than `LAGS_ALLOWED` (3)
/// gaps disconnect a client: four times the frames kept for it (about 35 s live). A
/// client that fell behind once (a burst, a busy moment) gets a gap and goes on
/// from the oldest frame kept; one that stays slower than the stream lags again at
/// once, and soon after is disconnected, to reconnect and resume from its tick.
pub const LAG_WINDOW_FRAMES: u64 = 4 * crate::daemon::FRAME_BUFFER as u64;
/// A ping this often; a client that has not answered any for [`PONG_TIMEOUT`] is
/// not reading (the kernel's socket buffers can hide that for minutes) and is
/// disconnected.
const PING_EVERY: Duration = Duration::from_secs(5);
const PONG_TIMEOUT: Duration = Duration::from_secs(15);

/// The largest message (and frame) a client may send; more closes its connection
/// with code 1009 (message too big).
pub const MAX_CLIENT_MESSAGE_BYTES: usize = 4 * 1024;

/// `?since_tick=N`.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WsQuery {
    since_tick: Option<u64>,
}

/// The upgrade handler.
pub async fn upgrade(
    State(d): State<Arc<Daemon>>,
    query: Result<Query<WsQuery>, axum::extract::rejection::QueryRejection>,
    ws: WebSocketUpgrade,
) -> Response {
    // The page's origin (and the Host) were judged before: crate::http::access.
    let since = match query {
        Ok(Query(q)) => q.since_tick,
        Err(e) => {
            return ApiError::new(StatusCode::BAD_REQUEST, "invalid_query", e.body_text())
                .field("since_tick")
                .into_response();
        }
    };
    // The daemon reads nothing from a client but its pongs and its close: a small
    // bound keeps a client from making it buffer megabytes (16 MiB frames and 64
    // MiB messages by default).
    ws.max_message_size(MAX_CLIENT_MESSAGE_BYTES)
        .max_frame_size(MAX_CLIENT_MESSAGE_BYTES)
        .on_upgrade(move |socket| client(d, socket, since))
}

struct Counted(Arc<Daemon>);

impl Drop for Counted {
    fn drop(&mut self) {
        self.0.ws_clients.fetch_sub(1, Ordering::Relaxed);
    }
}

async fn client(d: Arc<Daemon>, socket: WebSocket, since: Option<u64>) {
    d.ws_clients.fetch_add(1, Ordering::Relaxed);
    let _counted = Counted(Arc::clone(&d));
    // Subscribe before the backfill so nothing falls between the two.
    let mut frames = d.frames.subscribe();
    let (mut tx, mut rx) = socket.split();
    // The reader watches for the client closing and notes its pongs (axum answers
    // the client's own pings).
    let last_pong = Arc::new(std::sync::Mutex::new(Instant::now()));
    let pong_seen = Arc::clone(&last_pong);
    // It ends with whether the client sent more than it may.
    let mut reader = tokio::spawn(async move {
        while let Some(m) = rx.next().await {
            match m {
                Ok(Message::Close(_)) => break,
                Ok(Message::Pong(_)) => {
                    *pong_seen
                        .lock()
                        .unwrap_or_else(std::sync::PoisonError::into_inner) = Instant::now();
                }
                Ok(_) => {}
                // tungstenite's capacity error ("Space limit exceeded: Message too
                // long: …"), which axum does not expose as a type.
                Err(e) => return e.to_string().contains("too long"),
            }
        }
        false
    });
    let mut next_ping = Instant::now() + PING_EVERY;
    let send = |text: String| Message::Text(text.into());
    let mut ok = timed(tx.send(send(d.hello()))).await;
    let (backfill, mut last_tick) = d.backfill(since);
    for f in backfill {
        if !ok {
            break;
        }
        ok = timed(tx.send(send(f))).await;
    }
    let mut lag = Lag::default();
    // Until the daemon's last frame (an empty one, after the end events of a
    // shutdown), so that a client sees every experiment and alarm closed.
    while ok && !reader.is_finished() {
        if Instant::now() >= next_ping {
            let silent = last_pong
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
                .elapsed();
            if silent > PONG_TIMEOUT {
                let _ = timed(tx.send(Message::Close(Some(CloseFrame {
                    code: 1008,
                    reason: "not reading: no answer to pings".into(),
                }))))
                .await;
                break;
            }
            ok = timed(tx.send(Message::Ping(Vec::new().into()))).await;
            next_ping = Instant::now() + PING_EVERY;
            continue;
        }
        let frame: Frame = tokio::select! {
            r = frames.recv() => match r {
                Ok(f) => {
                    lag.received();
                    f
                }
                Err(RecvError::Lagged(n)) => {
                    if lag.missed(n) {
                        let _ = timed(tx.send(Message::Close(Some(CloseFrame {
                            code: 1008,
                            reason: "too slow: the stream stays ahead of this client".into(),
                        }))))
                        .await;
                        break;
                    }
                    continue;
                }
                Err(RecvError::Closed) => break,
            },
            _ = tokio::time::sleep(Duration::from_secs(1)) => {
                // Connected after the last frame was sent.
                if d.is_stopping() && d.hub_done() {
                    break;
                }
                continue;
            }
        };
        if frame.text.is_empty() {
            break; // the last frame: the daemon is shutting down
        }
        if let Some((first, last)) = frame.ticks {
            if last_tick.is_some_and(|t| last <= t) {
                continue; // already in the backfill
            }
            if let Some(frames_missed) = lag.take_gap() {
                let from = last_tick.map_or(first, |t| t + 1);
                let gap = wire::Frame::Gap(wire::Gap {
                    from_tick: from,
                    to_tick: first.saturating_sub(1),
                    missed: first.saturating_sub(from),
                    missed_frames: Some(frames_missed),
                    reason: wire::GapReason::FellBehind,
                });
                ok = timed(tx.send(send(wire::encode(&gap)))).await;
            }
            last_tick = Some(last);
        }
        if ok {
            ok = timed(tx.send(Message::Text(frame.text.as_ref().into()))).await;
        }
    }
    if reader.is_finished() && matches!((&mut reader).await, Ok(true)) {
        let _ = timed(
            tx.send(Message::Close(Some(CloseFrame {
                code: 1009,
                reason: format!(
                    "messages to the daemon are limited to {MAX_CLIENT_MESSAGE_BYTES} bytes"
                )
                .into(),
            }))),
        )
        .await;
    } else if d.is_stopping() {
        let _ = timed(tx.send(Message::Close(Some(CloseFrame {
            code: 1001,
            reason: "the daemon is shutting down".into(),
        }))))
        .await;
    }
    reader.abort();
}

/// A client's lags: the frames of the stream it missed since its last gap frame,
/// and where in the stream its recent gaps were.
///
/// A lag is one gap: lags in a row, with no frame received between them, are told
/// in one gap frame and count once, so the client is disconnected at its fourth
/// gap within [`LAG_WINDOW_FRAMES`], as the module says, whatever the channel's
/// timing.
#[derive(Debug, Default)]
struct Lag {
    /// Frames of the stream passed (received or missed).
    position: u64,
    /// Frames missed and not yet told in a gap frame.
    pending: Option<u64>,
    /// Where in the stream each recent gap began.
    gaps: std::collections::VecDeque<u64>,
}

impl Lag {
    fn received(&mut self) {
        self.position += 1;
    }

    /// `n` frames missed; true when this gap is one too many: disconnect.
    fn missed(&mut self, n: u64) -> bool {
        self.position += n;
        if let Some(p) = self.pending.as_mut() {
            *p += n;
            return false;
        }
        let position = self.position;
        while self
            .gaps
            .front()
            .is_some_and(|&p| position - p >= LAG_WINDOW_FRAMES)
        {
            self.gaps.pop_front();
        }
        self.gaps.push_back(position);
        if self.gaps.len() > LAGS_ALLOWED {
            return true;
        }
        self.pending = Some(n);
        false
    }

    /// The frames missed, for the gap frame sent now.
    fn take_gap(&mut self) -> Option<u64> {
        self.pending.take()
    }
}

async fn timed<E>(f: impl std::future::Future<Output = Result<(), E>>) -> bool {
    matches!(tokio::time::timeout(SEND_TIMEOUT, f).await, Ok(Ok(())))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lags_in_a_row_are_one_gap_and_the_fourth_gap_disconnects() {
        let mut lag = Lag::default();
        for gap in 0..LAGS_ALLOWED {
            // Two lags with no frame between them: one gap of both.
            assert!(!lag.missed(10), "gap {gap}");
            assert!(!lag.missed(5), "gap {gap}");
            lag.received();
            assert_eq!(lag.take_gap(), Some(15));
            assert_eq!(lag.take_gap(), None);
        }
        assert!(lag.missed(1), "the fourth gap disconnects");
    }

    #[test]
    fn gaps_further_apart_than_the_window_are_forgiven() {
        let mut lag = Lag::default();
        for _ in 0..10 * LAGS_ALLOWED {
            assert!(!lag.missed(1));
            for _ in 0..LAG_WINDOW_FRAMES {
                lag.received();
            }
            assert_eq!(lag.take_gap(), Some(1));
        }
    }
}
