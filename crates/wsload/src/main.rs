//! `motorlab-wsload`: opens N WebSocket clients on motorlab's stream for S seconds and
//! reports what they got (latency, samples, losses, disconnects) and, with `--pid`, the
//! daemon's CPU and RSS. With `--nats-ws`, the N clients are instead viewers of the
//! lab bus on nats-server's WebSocket listener ([`nats_client`]). It measures, it does
//! not judge: exit status 0 whenever the run completed, 1 with one error line when the
//! arguments are bad or no client could connect.

#![forbid(unsafe_code)]

// The binary's half of `--nats-ws` (the protocol and the figures are the library's).
mod nats_client;

use std::process::ExitCode;
use std::sync::Arc;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use clap::Parser;
use clap::error::ErrorKind;
use futures_util::{SinkExt, StreamExt};
use motorlab_wsload::{
    ClientResult, ClientStats, ConnectOutcome, Disconnect, LatencyHistogram, NatsReport,
    ProcSampler, Report, RunParams, SPARE_FDS, parse_clk_tck, parse_max_open_files,
    parse_proc_stat, parse_vm_rss_kib, validate,
};
use tokio::net::TcpStream;
use tokio::sync::Semaphore;
use tokio::time::{Instant, sleep_until, timeout, timeout_at};
use tokio_tungstenite::tungstenite::Message;
use tokio_tungstenite::tungstenite::client::IntoClientRequest;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream, connect_async};

/// Each client task's result, waiting for it until `hard_end` at the latest (a
/// task still running then is aborted), and how many gave none.
pub(crate) async fn join_by<T>(
    handles: Vec<tokio::task::JoinHandle<T>>,
    hard_end: Instant,
) -> (Vec<T>, u64) {
    let mut results = Vec::with_capacity(handles.len());
    let mut aborted = 0;
    for h in handles {
        let abort = h.abort_handle();
        match timeout_at(hard_end, h).await {
            Ok(Ok(r)) => results.push(r),
            Ok(Err(_)) => aborted += 1,
            Err(_) => {
                abort.abort();
                aborted += 1;
            }
        }
    }
    (results, aborted)
}

/// How often the daemon's /proc files are read, and how often a slow client probes
/// its connection with a ping.
const SAMPLE_PERIOD: Duration = Duration::from_millis(500);
/// After the run's S seconds: time for the clients to close and report, past which
/// the tasks still running are aborted.
const GRACE: Duration = Duration::from_secs(2);
/// How long a client waits for its close handshake at the end.
const CLOSE_WAIT: Duration = Duration::from_millis(300);
/// Handshakes in flight at once (the others wait their turn; the connect timeout
/// counts from the start of each one's own handshake).
const CONNECT_CONCURRENCY: usize = 256;

/// Load tool for motorlab's WebSocket stream: N concurrent clients for S seconds;
/// reports sample-to-client latency, samples, lost samples, gaps, server disconnects
/// and (with --pid) the daemon's CPU and RSS. With --nats-ws: N viewers of the lab bus
/// speaking NATS over nats-server's WebSocket listener.
#[derive(Debug, Parser)]
#[command(name = "motorlab-wsload", version)]
struct Cli {
    /// The daemon's stream.
    #[arg(long, default_value = "ws://127.0.0.1:8080/ws")]
    url: String,
    /// Clients to open (1 to 10000), slow ones included; with --nats-ws, viewers (0
    /// to 10000: 0 only samples the --pid and --also-pid processes).
    #[arg(long, default_value_t = 1)]
    clients: u32,
    /// Run length in seconds (more than 0, at most 3600).
    #[arg(long, default_value_t = 10.0)]
    seconds: f64,
    /// The daemon's process id: sample its CPU and RSS from /proc every 500 ms.
    #[arg(long)]
    pid: Option<u32>,
    /// How many of the clients connect and then never read (they send a small ping
    /// every 500 ms to notice when the server drops them).
    #[arg(long, default_value_t = 0)]
    slow: u32,
    /// Timeout of one client's TCP connect and WebSocket handshake, seconds.
    #[arg(long, default_value_t = 5.0)]
    connect_timeout: f64,
    /// Print one JSON object instead of the text report.
    #[arg(long)]
    json: bool,
    /// Viewers of the lab bus instead of the daemon's stream: nats-server's WebSocket
    /// listener (ws://HOST:PORT); each viewer speaks NATS and subscribes to --subject.
    #[arg(long, value_name = "URL", conflicts_with_all = ["url", "slow"])]
    nats_ws: Option<String>,
    /// With --nats-ws: the subject (or wildcard) every viewer subscribes to.
    #[arg(long, default_value = "motorlab.>", requires = "nats_ws")]
    subject: String,
    /// With --nats-ws: another process to sample as --pid is (nats-server, say); may
    /// be given several times.
    #[arg(long, value_name = "PID", requires = "nats_ws")]
    also_pid: Vec<u32>,
}

/// What a run reports, in either mode.
enum Output {
    Ws(Report),
    Nats(NatsReport),
}

impl Output {
    fn json(&self) -> serde_json::Result<String> {
        match self {
            Output::Ws(r) => serde_json::to_string(r),
            Output::Nats(r) => serde_json::to_string(r),
        }
    }

    fn text(&self) -> String {
        match self {
            Output::Ws(r) => r.to_text(),
            Output::Nats(r) => r.to_text(),
        }
    }
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(cli) => cli,
        Err(e) if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) => {
            let _ = e.print();
            return ExitCode::SUCCESS;
        }
        Err(e) => {
            let text = e.to_string();
            let line = text.lines().next().unwrap_or("bad arguments");
            eprintln!(
                "motorlab-wsload: error: {}",
                line.trim_start_matches("error: ")
            );
            return ExitCode::FAILURE;
        }
    };
    let ran = match &cli.nats_ws {
        Some(url) => nats_client::run(&cli, url).map(Output::Nats),
        None => run(&cli).map(Output::Ws),
    };
    match ran {
        Ok(report) => {
            if cli.json {
                match report.json() {
                    Ok(s) => println!("{s}"),
                    Err(e) => {
                        eprintln!("motorlab-wsload: error: cannot write the report: {e}");
                        return ExitCode::FAILURE;
                    }
                }
            } else {
                print!("{}", report.text());
            }
            ExitCode::SUCCESS
        }
        Err(e) => {
            eprintln!("motorlab-wsload: error: {e}");
            ExitCode::FAILURE
        }
    }
}

/// Checks the arguments and the machine, runs, and builds the report. An error is the
/// message of the one error line.
fn run(cli: &Cli) -> Result<Report, String> {
    validate(
        &cli.url,
        cli.clients,
        cli.slow,
        cli.seconds,
        cli.connect_timeout,
    )?;
    cli.url
        .as_str()
        .into_client_request()
        .map_err(|e| format!("{}: {e}", cli.url))?;
    check_open_files(cli.clients)?;
    let daemon = match cli.pid {
        Some(pid) => {
            read_proc(pid).map_err(|e| format!("--pid {pid}: {e}"))?;
            Some((pid, clk_tck()))
        }
        None => None,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .map_err(|e| format!("cannot start the runtime: {e}"))?;
    let report = rt.block_on(run_async(cli, daemon));
    // Aborted tasks may still hold sockets: do not wait for them.
    rt.shutdown_background();
    if report.connect.connected == 0 {
        let why = report
            .connect
            .errors
            .first()
            .map_or("no error recorded", |e| e.error.as_str());
        return Err(format!("no client could connect to {}: {why}", cli.url));
    }
    Ok(report)
}

/// Refuses a run whose clients would not fit under the open-file limit.
fn check_open_files(clients: u32) -> Result<(), String> {
    if let Some(limit) = std::fs::read_to_string("/proc/self/limits")
        .ok()
        .as_deref()
        .and_then(parse_max_open_files)
    {
        let need = u64::from(clients) + SPARE_FDS;
        if limit < need {
            return Err(format!(
                "the open-file limit is {limit}, too low for {clients} clients (needs about {need}): raise it (ulimit -n)"
            ));
        }
    }
    Ok(())
}

/// Ticks per second of /proc/PID/stat's CPU times: `getconf CLK_TCK`, else 100 (the
/// value of every Linux `USER_HZ`).
fn clk_tck() -> u64 {
    std::process::Command::new("getconf")
        .arg("CLK_TCK")
        .output()
        .ok()
        .filter(|o| o.status.success())
        .and_then(|o| parse_clk_tck(&String::from_utf8_lossy(&o.stdout)))
        .unwrap_or(100)
}

/// CPU ticks (utime + stime) and VmRSS (KiB) of process `pid`.
fn read_proc(pid: u32) -> Result<(u64, Option<u64>), String> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat"))
        .map_err(|e| format!("no such process ({e})"))?;
    let cpu = parse_proc_stat(&stat).ok_or("cannot read its /proc/PID/stat")?;
    let rss = std::fs::read_to_string(format!("/proc/{pid}/status"))
        .ok()
        .as_deref()
        .and_then(parse_vm_rss_kib);
    Ok((cpu.total(), rss))
}

/// Unix time now, in milliseconds.
fn now_unix_ms() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1000.0)
}

/// Shared by every client task.
struct Shared {
    url: String,
    start: Instant,
    deadline: Instant,
    connect_timeout: Duration,
    latency: LatencyHistogram,
    handshakes: Semaphore,
}

async fn run_async(cli: &Cli, daemon: Option<(u32, u64)>) -> Report {
    let start = Instant::now();
    let deadline = start + Duration::from_secs_f64(cli.seconds);
    let shared = Arc::new(Shared {
        url: cli.url.clone(),
        start,
        deadline,
        connect_timeout: Duration::from_secs_f64(cli.connect_timeout),
        latency: LatencyHistogram::new(),
        handshakes: Semaphore::new(CONNECT_CONCURRENCY),
    });
    let sampler = daemon.map(|(pid, clk)| tokio::spawn(sample_daemon(pid, clk, start, deadline)));
    // Slow clients are spread among the reading ones, so they connect as early.
    let n = cli.clients;
    let k = cli.slow;
    let handles: Vec<_> = (0..n)
        .map(|i| {
            let slow = k > 0 && (u64::from(i) * u64::from(k)) % u64::from(n) < u64::from(k);
            tokio::spawn(client(Arc::clone(&shared), slow))
        })
        .collect();
    let hard_end = deadline + GRACE;
    let (results, aborted) = join_by(handles, hard_end).await;
    let duration_s = (Instant::now() - start).as_secs_f64();
    let daemon = match sampler {
        Some(h) => match timeout_at(hard_end, h).await {
            Ok(Ok(s)) => Some(s.summary()),
            _ => None,
        },
        None => None,
    };
    let params = RunParams {
        url: cli.url.clone(),
        clients: u64::from(n),
        slow: u64::from(k),
        seconds: cli.seconds,
    };
    Report::build(
        &params,
        duration_s,
        &results,
        aborted,
        &shared.latency,
        daemon,
    )
}

/// Reads the daemon's /proc files every 500 ms from the start to the end of the run.
async fn sample_daemon(pid: u32, clk_tck: u64, start: Instant, deadline: Instant) -> ProcSampler {
    let mut s = ProcSampler::new(pid, clk_tck);
    let mut tick = tokio::time::interval_at(start, SAMPLE_PERIOD);
    tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let end = sleep_until(deadline);
    tokio::pin!(end);
    let mut last = false;
    loop {
        tokio::select! {
            biased;
            () = &mut end => last = true,
            _ = tick.tick() => {}
        }
        match read_proc(pid) {
            Ok((cpu, rss)) => s.add((Instant::now() - start).as_secs_f64(), cpu, rss),
            Err(_) => {
                s.mark_exited();
                return s;
            }
        }
        if last {
            return s;
        }
    }
}

type Ws = WebSocketStream<MaybeTlsStream<TcpStream>>;

/// Opens one client's WebSocket: waits for a handshake slot, then connects,
/// bounded by the connect timeout and the run's end. The socket and when the
/// attempt began, or why not, in words.
pub(crate) async fn handshake(
    url: &str,
    handshakes: &Semaphore,
    deadline: Instant,
    connect_timeout: Duration,
) -> Result<(Ws, Instant), String> {
    let permit = tokio::select! {
        p = handshakes.acquire() => p.map_err(|_| "internal: handshake semaphore closed".to_string())?,
        () = sleep_until(deadline) => return Err("the run ended before a connection slot was free".into()),
    };
    let t0 = Instant::now();
    let until = (t0 + connect_timeout).min(deadline);
    let res = timeout_at(until, connect_async(url)).await;
    drop(permit);
    match res {
        Ok(Ok((ws, _response))) => Ok((ws, t0)),
        Ok(Err(e)) => Err(e.to_string()),
        Err(_) if until < t0 + connect_timeout => Err("the run ended during the handshake".into()),
        Err(_) => Err(format!(
            "connect timeout ({:.1} s)",
            connect_timeout.as_secs_f64()
        )),
    }
}

/// One client: connect (bounded by the connect timeout and the run), then read or sit.
async fn client(shared: Arc<Shared>, slow: bool) -> ClientResult {
    let failed = |error: String| ClientResult {
        slow,
        connect: ConnectOutcome::Failed { error },
        stats: ClientStats::default(),
        connected_s: 0.0,
        disconnect: None,
    };
    let (ws, t0) = match handshake(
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
    let (stats, disconnect) = if slow {
        sit(&shared, ws).await
    } else {
        read(&shared, ws).await
    };
    let end = disconnect.as_ref().map_or(shared.deadline, |d| {
        shared.start + Duration::from_secs_f64(d.at_s)
    });
    ClientResult {
        slow,
        connect: ConnectOutcome::Connected { ms },
        stats,
        connected_s: end.saturating_duration_since(connected_at).as_secs_f64(),
        disconnect,
    }
}

/// Seconds since the start of the run.
fn at_s(shared: &Shared) -> f64 {
    (Instant::now() - shared.start).as_secs_f64()
}

/// A reading client: counts every frame until the end of the run or until the server
/// ends the connection.
async fn read(shared: &Shared, mut ws: Ws) -> (ClientStats, Option<Disconnect>) {
    let mut stats = ClientStats::default();
    let end = sleep_until(shared.deadline);
    tokio::pin!(end);
    let disconnect = loop {
        tokio::select! {
            biased;
            () = &mut end => break None,
            msg = ws.next() => match msg {
                Some(Ok(Message::Text(t))) => stats.on_text(t.as_str(), now_unix_ms(), &shared.latency),
                Some(Ok(Message::Binary(_))) => stats.on_binary(),
                Some(Ok(Message::Ping(_) | Message::Pong(_) | Message::Frame(_))) => {}
                Some(Ok(Message::Close(frame))) => {
                    let reason = match frame {
                        Some(f) => format!("close frame {} {:?}", u16::from(f.code), f.reason.as_str()),
                        None => "close frame".to_owned(),
                    };
                    break Some(Disconnect { at_s: at_s(shared), reason });
                }
                Some(Err(e)) => break Some(Disconnect { at_s: at_s(shared), reason: e.to_string() }),
                None => break Some(Disconnect { at_s: at_s(shared), reason: "end of stream".into() }),
            },
        }
    };
    // Answer (or start) the close handshake; the figures are already taken.
    let _ = timeout(CLOSE_WAIT, ws.close(None)).await;
    (stats, disconnect)
}

/// A slow client: never reads. Every 500 ms it writes a small ping (writing needs no
/// reading): once the server has closed the connection, the server's kernel answers
/// it with a reset and the next write fails, so a drop is noticed within about 1 s.
/// A ping that cannot even be written within 500 ms (the server does not read
/// either) is not a disconnect.
async fn sit(shared: &Shared, mut ws: Ws) -> (ClientStats, Option<Disconnect>) {
    let end = sleep_until(shared.deadline);
    tokio::pin!(end);
    let mut probe = tokio::time::interval_at(Instant::now() + SAMPLE_PERIOD, SAMPLE_PERIOD);
    probe.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
    let disconnect = loop {
        tokio::select! {
            biased;
            () = &mut end => break None,
            _ = probe.tick() => {
                let until = (Instant::now() + SAMPLE_PERIOD).min(shared.deadline);
                match timeout_at(until, ws.send(Message::Ping("wsload".into()))).await {
                    Ok(Ok(())) | Err(_) => {}
                    Ok(Err(e)) => break Some(Disconnect { at_s: at_s(shared), reason: e.to_string() }),
                }
            }
        }
    };
    // Drop without a close handshake: a slow client would not read the answer.
    drop(ws);
    (ClientStats::default(), disconnect)
}
