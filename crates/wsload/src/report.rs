//! The figures of a run, as text or JSON.
//!
//! Key decision: one [`Report`] type serialised both ways, so the text a user reads
//! and the JSON a script reads cannot disagree.

use std::collections::BTreeMap;
use std::fmt::Write as _;

use serde::Serialize;

use crate::frames::*;
use crate::latency::*;
use crate::procfs::*;

/// How one client's connection went.
#[derive(Debug, Clone, PartialEq)]
pub enum ConnectOutcome {
    /// Connected after `ms` milliseconds.
    Connected {
        /// Time from the start of the TCP connect to the end of the handshake.
        ms: f64,
    },
    /// Failed (timeout, refused, handshake error…).
    Failed {
        /// The error, as printed.
        error: String,
    },
}

/// The server ended a client's connection before the run did.
#[derive(Debug, Clone, PartialEq)]
pub struct Disconnect {
    /// Seconds from the start of the run to when the tool noticed.
    pub at_s: f64,
    /// A close frame's code and reason, the end of the stream or the I/O error.
    pub reason: String,
}

/// The result of one client, reading or slow.
#[derive(Debug, Clone, PartialEq)]
pub struct ClientResult {
    /// A slow client (never reads).
    pub slow: bool,
    /// Connection.
    pub connect: ConnectOutcome,
    /// Counts (reading clients; empty for slow ones).
    pub stats: ClientStats,
    /// Seconds the client was connected during the run.
    pub connected_s: f64,
    /// Set when the server ended the connection during the run.
    pub disconnect: Option<Disconnect>,
}

/// An error message and how many clients got it.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct ErrorCount {
    /// The error.
    pub error: String,
    /// Clients.
    pub count: u64,
}

/// Connections of the run.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ConnectSummary {
    /// Clients asked for.
    pub requested: u64,
    /// Clients connected (handshake done).
    pub connected: u64,
    /// Clients that could not connect (or were not connected when the run ended).
    pub failed: u64,
    /// Connected reading clients.
    pub reading: u64,
    /// Connected slow clients.
    pub slow: u64,
    /// Median connect time (TCP connect + WebSocket handshake), ms.
    pub ms_p50: Option<f64>,
    /// Longest connect time, ms.
    pub ms_max: Option<f64>,
    /// Up to 5 distinct errors, most frequent first.
    pub errors: Vec<ErrorCount>,
    /// Client tasks that had not finished at the end of the grace period and were
    /// aborted (counted with what they had when they were stopped: nothing).
    pub aborted: u64,
}

/// An optional figure for a text report: `-` when there is none.
pub(crate) fn o(v: Option<f64>, prec: usize) -> String {
    v.map_or_else(|| "-".to_owned(), |v| format!("{v:.prec$}"))
}

impl ConnectSummary {
    /// Its lines of a text report: connect times, each error, aborted tasks
    /// (`who`: "client", "viewer").
    pub(crate) fn write_text(&self, t: &mut String, who: &str) {
        let _ = writeln!(
            t,
            "connect     p50 {} ms, max {} ms",
            o(self.ms_p50, 1),
            o(self.ms_max, 1)
        );
        for e in &self.errors {
            let _ = writeln!(t, "  error     {} x {}", e.count, e.error);
        }
        if self.aborted > 0 {
            let _ = writeln!(
                t,
                "  aborted   {} {who} tasks did not stop in time",
                self.aborted
            );
        }
    }
}

/// Things counted per connected client (samples, messages): in all, per client,
/// and as a rate over each client's time connected (≈ 200 samples per second for
/// a 200 Hz loop).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PerClient {
    /// All of them, all clients.
    pub total: u64,
    /// Fewest received by one client.
    pub per_client_min: Option<u64>,
    /// Mean per client.
    pub per_client_mean: Option<f64>,
    /// Most received by one client.
    pub per_client_max: Option<u64>,
    /// Mean over clients of count / seconds connected (clients connected 0 s left
    /// out).
    pub rate_hz_mean: Option<f64>,
}

impl PerClient {
    /// The summary of `(count, seconds connected)`, one pair per client.
    pub fn of(clients: impl IntoIterator<Item = (u64, f64)>) -> PerClient {
        let clients: Vec<(u64, f64)> = clients.into_iter().collect();
        let total: u64 = clients.iter().map(|c| c.0).sum();
        let rates: Vec<f64> = clients
            .iter()
            .filter(|c| c.1 > 0.0)
            .map(|&(n, s)| n as f64 / s)
            .collect();
        PerClient {
            total,
            per_client_min: clients.iter().map(|c| c.0).min(),
            per_client_mean: (!clients.is_empty()).then(|| total as f64 / clients.len() as f64),
            per_client_max: clients.iter().map(|c| c.0).max(),
            rate_hz_mean: (!rates.is_empty())
                .then(|| rates.iter().sum::<f64>() / rates.len() as f64),
        }
    }
}

/// Lost samples of the connected reading clients (see [`crate::Continuity`]).
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct LossSummary {
    /// Lost samples, all clients.
    pub total: u64,
    /// Most lost by one client.
    pub per_client_max: u64,
    /// Clients that lost at least one.
    pub clients_with_loss: u64,
    /// Lost samples seen as `first_tick` jumps that no gap frame announced.
    pub unannounced: u64,
    /// Frames that started before the expected tick (duplicates or a restart).
    pub rewinds: u64,
}

/// Gap frames of the connected reading clients.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct GapSummary {
    /// Gap frames.
    pub frames: u64,
    /// Sum of their `missed`.
    pub missed: u64,
}

/// Server disconnects of one kind of client.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DisconnectSummary {
    /// Connected clients of this kind.
    pub clients: u64,
    /// Of which the server disconnected during the run.
    pub disconnected: u64,
    /// Earliest disconnect, seconds into the run.
    pub first_s: Option<f64>,
    /// Median disconnect time, seconds into the run.
    pub median_s: Option<f64>,
    /// Latest disconnect, seconds into the run.
    pub last_s: Option<f64>,
    /// The reason of the earliest disconnect.
    pub first_reason: Option<String>,
}

/// Server disconnects.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Disconnects {
    /// Of reading clients.
    pub reading: DisconnectSummary,
    /// Of slow clients (noticed by their ping probe: up to ~1 s late).
    pub slow: DisconnectSummary,
}

/// The figures of a run (the `--json` object).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The stream's URL.
    pub url: String,
    /// Clients asked for (reading + slow).
    pub clients: u64,
    /// Slow clients asked for.
    pub slow_clients: u64,
    /// Run length asked for, seconds.
    pub seconds: f64,
    /// Wall time of the run, seconds: from the start of the connections to the last
    /// client's report (S, plus the clients' closing, at most S + 2).
    pub duration_s: f64,
    /// Connections.
    pub connect: ConnectSummary,
    /// Frames received by the reading clients.
    pub frames: FrameCounts,
    /// Samples received by the reading clients.
    pub samples: PerClient,
    /// Latency of the reading clients' `samples` frames (`null` when none).
    pub latency_ms: Option<LatencySummary>,
    /// Lost samples.
    pub lost: LossSummary,
    /// Gap frames.
    pub gaps: GapSummary,
    /// Server disconnects.
    pub disconnects: Disconnects,
    /// The daemon's CPU and RSS (`--pid`; `null` without it).
    pub daemon: Option<DaemonSummary>,
}

/// What the run was asked to do, for [`Report::build`].
#[derive(Debug, Clone, PartialEq)]
pub struct RunParams {
    /// URL.
    pub url: String,
    /// Clients (reading + slow).
    pub clients: u64,
    /// Slow clients.
    pub slow: u64,
    /// Seconds.
    pub seconds: f64,
}

/// The disconnects of some clients: one entry per client, its disconnect if any.
pub(crate) fn disconnect_summary<'a>(
    clients: impl Iterator<Item = Option<&'a Disconnect>>,
) -> DisconnectSummary {
    let mut n = 0;
    let mut d: Vec<&Disconnect> = Vec::new();
    for c in clients {
        n += 1;
        d.extend(c);
    }
    d.sort_by(|a, b| a.at_s.total_cmp(&b.at_s));
    let times: Vec<f64> = d.iter().map(|x| x.at_s).collect();
    DisconnectSummary {
        clients: n,
        disconnected: d.len() as u64,
        first_s: times.first().copied(),
        median_s: percentile(&times, 0.5),
        last_s: times.last().copied(),
        first_reason: d.first().map(|x| x.reason.clone()),
    }
}

/// The connections of a run: `requested` clients, whose outcomes are `outcomes`
/// (`reading` and `slow` of the connected ones), `aborted` of which had no result.
pub(crate) fn connect_summary<'a>(
    requested: u64,
    outcomes: impl Iterator<Item = &'a ConnectOutcome>,
    reading: u64,
    slow: u64,
    aborted: u64,
) -> ConnectSummary {
    let mut connect_ms = Vec::new();
    let mut errors: BTreeMap<&str, u64> = BTreeMap::new();
    for o in outcomes {
        match o {
            ConnectOutcome::Connected { ms } => connect_ms.push(*ms),
            ConnectOutcome::Failed { error } => *errors.entry(error.as_str()).or_default() += 1,
        }
    }
    connect_ms.sort_by(f64::total_cmp);
    let mut errors: Vec<ErrorCount> = errors
        .into_iter()
        .map(|(e, n)| ErrorCount {
            error: e.to_owned(),
            count: n,
        })
        .collect();
    errors.sort_by(|a, b| b.count.cmp(&a.count).then_with(|| a.error.cmp(&b.error)));
    errors.truncate(5);
    let connected = reading + slow;
    ConnectSummary {
        requested,
        connected,
        failed: requested.saturating_sub(connected),
        reading,
        slow,
        ms_p50: percentile(&connect_ms, 0.5),
        ms_max: connect_ms.last().copied(),
        errors,
        aborted,
    }
}

impl Report {
    /// Aggregates the clients' results, the shared latency histogram and the daemon's
    /// samples. `aborted` clients had no result.
    pub fn build(
        params: &RunParams,
        duration_s: f64,
        results: &[ClientResult],
        aborted: u64,
        latency: &LatencyHistogram,
        daemon: Option<DaemonSummary>,
    ) -> Report {
        let connected = |c: &&ClientResult| matches!(c.connect, ConnectOutcome::Connected { .. });
        let reading: Vec<&ClientResult> = results
            .iter()
            .filter(connected)
            .filter(|c| !c.slow)
            .collect();
        let slow: Vec<&ClientResult> = results
            .iter()
            .filter(connected)
            .filter(|c| c.slow)
            .collect();

        let mut frames = FrameCounts::default();
        let mut lost = LossSummary {
            total: 0,
            per_client_max: 0,
            clients_with_loss: 0,
            unannounced: 0,
            rewinds: 0,
        };
        let mut gaps = GapSummary {
            frames: 0,
            missed: 0,
        };
        for c in &reading {
            frames.add(&c.stats.frames);
            let k = &c.stats.continuity;
            let l = k.lost();
            lost.total += l;
            lost.per_client_max = lost.per_client_max.max(l);
            lost.clients_with_loss += u64::from(l > 0);
            lost.unannounced += k.unannounced();
            lost.rewinds += k.rewinds();
            gaps.frames += k.gap_frames();
            gaps.missed += k.gap_missed();
        }
        let samples = PerClient::of(reading.iter().map(|c| (c.stats.samples, c.connected_s)));

        Report {
            url: params.url.clone(),
            clients: params.clients,
            slow_clients: params.slow,
            seconds: params.seconds,
            duration_s,
            connect: connect_summary(
                params.clients,
                results.iter().map(|c| &c.connect),
                reading.len() as u64,
                slow.len() as u64,
                aborted,
            ),
            frames,
            samples,
            latency_ms: latency.summary(),
            lost,
            gaps,
            disconnects: Disconnects {
                reading: disconnect_summary(reading.iter().map(|c| c.disconnect.as_ref())),
                slow: disconnect_summary(slow.iter().map(|c| c.disconnect.as_ref())),
            },
            daemon,
        }
    }

    /// The readable report.
    pub fn to_text(&self) -> String {
        fn d(s: &DisconnectSummary) -> String {
            let mut t = format!("{} of {}", s.disconnected, s.clients);
            if s.disconnected > 0 {
                let _ = write!(
                    t,
                    " (first {} s, median {} s, last {} s; first reason: {})",
                    o(s.first_s, 2),
                    o(s.median_s, 2),
                    o(s.last_s, 2),
                    s.first_reason.as_deref().unwrap_or("-")
                );
            }
            t
        }
        let c = &self.connect;
        let mut t = String::new();
        let _ = writeln!(
            t,
            "motorlab-wsload: {} for {} s ({:.2} s wall time)",
            self.url, self.seconds, self.duration_s
        );
        let _ = writeln!(
            t,
            "clients     {} requested ({} slow): {} connected ({} reading, {} slow), {} failed",
            c.requested, self.slow_clients, c.connected, c.reading, c.slow, c.failed
        );
        c.write_text(&mut t, "client");
        let f = &self.frames;
        let _ = writeln!(
            t,
            "frames      {} ({} samples, {} hello, {} gap, {} alarm, {} experiment, {} other, {} invalid, {} binary)",
            f.total, f.samples, f.hello, f.gap, f.alarm, f.experiment, f.other, f.invalid, f.binary
        );
        let s = &self.samples;
        let _ = writeln!(
            t,
            "samples     {} total; per client min {} / mean {} / max {}; mean rate {} Hz",
            s.total,
            s.per_client_min
                .map_or_else(|| "-".to_owned(), |v| v.to_string()),
            o(s.per_client_mean, 1),
            s.per_client_max
                .map_or_else(|| "-".to_owned(), |v| v.to_string()),
            o(s.rate_hz_mean, 1)
        );
        match &self.latency_ms {
            Some(l) => {
                let _ = writeln!(
                    t,
                    "latency     p50 {:.2} ms, p99 {:.2} ms, p99.9 {:.2} ms, max {:.2} ms (mean {:.2}, min {:.2}; {} frames{})",
                    l.p50,
                    l.p99,
                    l.p999,
                    l.max,
                    l.mean,
                    l.min,
                    l.frames,
                    if l.negative > 0 {
                        format!(", {} negative", l.negative)
                    } else {
                        String::new()
                    }
                );
            }
            None => {
                let _ = writeln!(t, "latency     - (no samples frames)");
            }
        }
        let l = &self.lost;
        let _ = writeln!(
            t,
            "lost        {} samples (per client max {}, {} clients with loss, {} unannounced, {} rewinds)",
            l.total, l.per_client_max, l.clients_with_loss, l.unannounced, l.rewinds
        );
        let _ = writeln!(
            t,
            "gaps        {} frames, {} samples missed",
            self.gaps.frames, self.gaps.missed
        );
        let _ = writeln!(t, "disconnects reading: {}", d(&self.disconnects.reading));
        let _ = writeln!(t, "            slow:    {}", d(&self.disconnects.slow));
        match &self.daemon {
            Some(dm) => {
                let _ = writeln!(
                    t,
                    "daemon      pid {}: CPU avg {} % (peak {} %) of one core; RSS start {} / peak {} / final {} MiB; {} samples over {:.1} s{}",
                    dm.pid,
                    o(dm.cpu_percent_avg, 1),
                    o(dm.cpu_percent_peak, 1),
                    o(dm.rss_start_mib, 1),
                    o(dm.rss_peak_mib, 1),
                    o(dm.rss_final_mib, 1),
                    dm.samples,
                    dm.sampled_s,
                    if dm.exited {
                        "; exited during the run"
                    } else {
                        ""
                    }
                );
            }
            None => {
                let _ = writeln!(t, "daemon      - (no --pid)");
            }
        }
        t
    }
}
