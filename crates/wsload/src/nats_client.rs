//! `--nats-ws`: N viewers of the lab bus on nats-server's WebSocket listener, as a
//! lab view's browser tabs would be, for S seconds, with the CPU and RSS of every
//! `--pid` and `--also-pid` (the bench's daemon, nats-server) sampled meanwhile.
//!
//! Key decision: a viewer is only bytes moved between the socket and
//! [`NatsSession`] (the protocol, pure and unit-tested in the library): it answers
//! with what the session says, in binary frames as nats.ws sends them, and stops at
//! the run's end, at the server's close, or at bytes that are not NATS. `--clients
//! 0` opens none and only samples the processes: the baseline of the same
//! measurement, taken by the same code.

use std::sync::Arc;
use std::time::Duration;

use futures_util::{SinkExt, StreamExt};
use motorlab_wsload::{
    ConnectOutcome, Disconnect, LatencyHistogram, NatsClientResult, NatsClientStats, NatsReport,
    NatsRunParams, NatsSession, ProcessSummary, validate_nats,
};
use tokio::sync::Semaphore;
use tokio::time::{Instant, sleep_until, timeout, timeout_at};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;

use crate::{CLOSE_WAIT, CONNECT_CONCURRENCY, Cli, GRACE, check_open_files, clk_tck, now_unix_ms};
use crate::{read_proc, sample_daemon};

/// Checks the arguments and the machine, runs the viewers, and builds the report.
/// An error is the message of the one error line.
pub(crate) fn run(cli: &Cli, url: &str) -> Result<NatsReport, String> {
    validate_nats(
        url,
        cli.clients,
        &cli.subject,
        cli.seconds,
        cli.connect_timeout,
    )?;
    url.into_client_request()
        .map_err(|e| format!("--nats-ws {url}: {e}"))?;
    check_open_files(cli.clients)?;
    let mut processes = Vec::new();
    for (role, pid) in cli
        .pid
        .iter()
        .map(|p| ("pid", *p))
        .chain(cli.also_pid.iter().map(|p| ("also-pid", *p)))
    {
        read_proc(pid).map_err(|e| format!("--{role} {pid}: {e}"))?;
        let name = std::fs::read_to_string(format!("/proc/{pid}/comm"))
            .map_or_else(|_| "?".to_owned(), |s| s.trim().to_owned());
        processes.push((role, pid, name));
    }
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    let report = rt.block_on(run_async(cli, url, processes));
    // Aborted tasks may still hold sockets: do not wait for them.
    rt.shutdown_background();
    if cli.clients > 0 && report.connect.connected == 0 {
        let why = report
            .connect
            .errors
            .first()
            .map_or("no error recorded", |e| e.error.as_str());
        return Err(format!("no viewer could connect to {url}: {why}"));
    }
    Ok(report)
}

/// Shared by every viewer task.
struct Shared {
    url: String,
    subject: String,
    start: Instant,
    deadline: Instant,
    connect_timeout: Duration,
    latency: LatencyHistogram,
    handshakes: Semaphore,
}

async fn run_async(
    cli: &Cli,
    url: &str,
    processes: Vec<(&'static str, u32, String)>,
) -> NatsReport {
    let start = Instant::now();
    let deadline = start + Duration::from_secs_f64(cli.seconds);
    let shared = Arc::new(Shared {
        url: url.to_owned(),
        subject: cli.subject.clone(),
        start,
        deadline,
        connect_timeout: Duration::from_secs_f64(cli.connect_timeout),
        latency: LatencyHistogram::new(),
        handshakes: Semaphore::new(CONNECT_CONCURRENCY),
    });
    let clk = clk_tck();
    let samplers: Vec<_> = processes
        .into_iter()
        .map(|(role, pid, name)| {
            (
                role,
                name,
                tokio::spawn(sample_daemon(pid, clk, start, deadline)),
            )
        })
        .collect();
    let handles: Vec<_> = (0..cli.clients)
        .map(|_| tokio::spawn(viewer(Arc::clone(&shared))))
        .collect();
    let hard_end = deadline + GRACE;
    let (results, aborted) = crate::join_by(handles, hard_end).await;
    let duration_s = (Instant::now() - start).as_secs_f64();
    let mut sampled = Vec::new();
    for (role, name, h) in samplers {
        if let Ok(Ok(s)) = timeout_at(hard_end, h).await {
            sampled.push(ProcessSummary {
                role,
                name,
                figures: s.summary(),
            });
        }
    }
    let params = NatsRunParams {
        nats_ws: url.to_owned(),
        subject: cli.subject.clone(),
        clients: u64::from(cli.clients),
        seconds: cli.seconds,
    };
    NatsReport::build(
        &params,
        duration_s,
        &results,
        aborted,
        &shared.latency,
        sampled,
    )
}

/// Seconds since the start of the run.
fn at_s(shared: &Shared) -> f64 {
    (Instant::now() - shared.start).as_secs_f64()
}

/// One viewer: connect (bounded by the connect timeout and the run), then speak
/// NATS until the end of the run or until the server ends the connection.
async fn viewer(shared: Arc<Shared>) -> NatsClientResult {
    let failed = |error: String| NatsClientResult {
        connect: ConnectOutcome::Failed { error },
        stats: NatsClientStats::default(),
        connected_s: 0.0,
        disconnect: None,
    };
    let (mut ws, t0) = match crate::handshake(
        &shared.url,
        &shared.handshakes,
        shared.deadline,
        shared.connect_timeout,
    )
    .await
    {
        Ok(w) => w,
        Err(e) => return failed(e),
    };
    let connected_at = Instant::now();
    let ms = (connected_at - t0).as_secs_f64() * 1000.0;
    let mut session = NatsSession::new(&shared.subject);
    let end = sleep_until(shared.deadline);
    tokio::pin!(end);
    let gone = |reason: String| {
        Some(Disconnect {
            at_s: at_s(&shared),
            reason,
        })
    };
    let disconnect = loop {
        let bytes = tokio::select! {
            biased;
            () = &mut end => break None,
            msg = ws.next() => match msg {
                // nats-server sends binary frames; a text frame is read the same.
                Some(Ok(Message::Binary(b))) => b,
                Some(Ok(Message::Text(t))) => t.into(),
                // tungstenite answers the WebSocket's own pings.
                Some(Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_))) => continue,
                Some(Ok(Message::Close(frame))) => {
                    let reason = match frame {
                        Some(f) => format!("close frame {} {:?}", u16::from(f.code), f.reason.as_str()),
                        None => "close frame".to_owned(),
                    };
                    break gone(reason);
                }
                Some(Err(e)) => break gone(e.to_string()),
                None => break gone("end of stream".into()),
            },
        };
        match session.on_data(&bytes, now_unix_ms(), &shared.latency) {
            Ok(reply) if reply.is_empty() => {}
            Ok(reply) => {
                // Bounded by the run: a server that does not read is not waited for.
                match timeout_at(shared.deadline, ws.send(Message::binary(reply))).await {
                    Ok(Ok(())) => {}
                    Ok(Err(e)) => break gone(e.to_string()),
                    Err(_) => break None,
                }
            }
            Err(e) => break gone(e.to_string()),
        }
    };
    let _ = timeout(CLOSE_WAIT, ws.close(None)).await;
    let end = disconnect.as_ref().map_or(shared.deadline, |d| {
        shared.start + Duration::from_secs_f64(d.at_s)
    });
    NatsClientResult {
        connect: ConnectOutcome::Connected { ms },
        stats: session.stats,
        connected_s: end.saturating_duration_since(connected_at).as_secs_f64(),
        disconnect,
    }
}
