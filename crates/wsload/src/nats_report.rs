//! The figures of a `--nats-ws` run (viewers of the lab bus on nats-server's
//! WebSocket listener), as text or JSON.
//!
//! Key decision: as [`crate::Report`], one type serialised both ways; and every
//! process sampled (`--pid`, `--also-pid`) is reported alike, named by its
//! `/proc/PID/comm`, so the daemon's figures and the NATS server's sit side by
//! side in one run.

use std::fmt::Write as _;

use serde::Serialize;

use crate::latency::*;
use crate::nats::*;
use crate::procfs::*;
use crate::report::*;

/// The result of one viewer.
#[derive(Debug, Clone, PartialEq)]
pub struct NatsClientResult {
    /// Connection (TCP and WebSocket handshake).
    pub connect: ConnectOutcome,
    /// What it counted.
    pub stats: NatsClientStats,
    /// Seconds it was connected during the run.
    pub connected_s: f64,
    /// Set when the server ended the connection during the run (or sent bytes that
    /// are not NATS).
    pub disconnect: Option<Disconnect>,
}

/// Messages received by the connected viewers.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NatsMessageSummary {
    /// Messages per viewer: in all, per viewer, per second connected.
    #[serde(flatten)]
    pub counts: PerClient,
    /// Of all messages, those with headers (`HMSG`).
    pub with_headers: u64,
    /// All messages by subject.
    pub by_kind: NatsKindCounts,
}

/// Bytes received by the connected viewers.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct NatsByteSummary {
    /// Message payloads (headers not counted).
    pub payload_total: u64,
    /// Everything in the WebSocket data frames.
    pub wire_total: u64,
}

/// `-ERR`s the server sent.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct NatsErrorSummary {
    /// Viewers that got at least one.
    pub clients: u64,
    /// The first one's reason, of the first such viewer.
    pub first: Option<String>,
}

/// One process sampled from `/proc`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProcessSummary {
    /// `pid` (the `--pid`) or `also-pid`.
    pub role: &'static str,
    /// Its `/proc/PID/comm` when the run started.
    pub name: String,
    /// Its CPU and RSS over the run.
    #[serde(flatten)]
    pub figures: DaemonSummary,
}

/// The figures of a `--nats-ws` run (the `--json` object).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct NatsReport {
    /// nats-server's WebSocket URL.
    pub nats_ws: String,
    /// The subject every viewer subscribed to.
    pub subject: String,
    /// Viewers asked for.
    pub clients: u64,
    /// Run length asked for, seconds.
    pub seconds: f64,
    /// Wall time of the run, seconds (S, plus the viewers' closing, at most S + 2).
    pub duration_s: f64,
    /// Connections (every viewer reads: `slow` is 0).
    pub connect: ConnectSummary,
    /// Viewers whose subscription the server confirmed (the `PONG` after the `SUB`).
    pub subscribed: u64,
    /// Messages received.
    pub messages: NatsMessageSummary,
    /// Bytes received.
    pub bytes: NatsByteSummary,
    /// Age of the `….samples` messages when a viewer got them: receive time − their
    /// `unix_ms` (when the daemon sent them); `null` when none came.
    pub samples_latency_ms: Option<LatencySummary>,
    /// `-ERR`s.
    pub server_errors: NatsErrorSummary,
    /// Connections the server ended during the run.
    pub disconnects: DisconnectSummary,
    /// The processes sampled, `--pid` first.
    pub processes: Vec<ProcessSummary>,
}

/// What the run was asked to do, for [`NatsReport::build`].
#[derive(Debug, Clone, PartialEq)]
pub struct NatsRunParams {
    /// nats-server's WebSocket URL.
    pub nats_ws: String,
    /// The subject.
    pub subject: String,
    /// Viewers.
    pub clients: u64,
    /// Seconds.
    pub seconds: f64,
}

impl NatsReport {
    /// Aggregates the viewers' results, the shared latency histogram and the
    /// processes' samples. `aborted` viewers had no result.
    pub fn build(
        params: &NatsRunParams,
        duration_s: f64,
        results: &[NatsClientResult],
        aborted: u64,
        latency: &LatencyHistogram,
        processes: Vec<ProcessSummary>,
    ) -> NatsReport {
        let connected: Vec<&NatsClientResult> = results
            .iter()
            .filter(|c| matches!(c.connect, ConnectOutcome::Connected { .. }))
            .collect();
        let mut by_kind = NatsKindCounts::default();
        let mut bytes = NatsByteSummary {
            payload_total: 0,
            wire_total: 0,
        };
        let mut with_headers = 0;
        let mut errors = NatsErrorSummary {
            clients: 0,
            first: None,
        };
        for c in &connected {
            let s = &c.stats;
            by_kind.add(&s.by_kind);
            with_headers += s.with_headers;
            bytes.payload_total += s.payload_bytes;
            bytes.wire_total += s.wire_bytes;
            if s.server_errors > 0 {
                errors.clients += 1;
                if errors.first.is_none() {
                    errors.first.clone_from(&s.first_error);
                }
            }
        }
        NatsReport {
            nats_ws: params.nats_ws.clone(),
            subject: params.subject.clone(),
            clients: params.clients,
            seconds: params.seconds,
            duration_s,
            connect: connect_summary(
                params.clients,
                results.iter().map(|c| &c.connect),
                connected.len() as u64,
                0,
                aborted,
            ),
            subscribed: connected.iter().filter(|c| c.stats.subscribed).count() as u64,
            messages: NatsMessageSummary {
                counts: PerClient::of(connected.iter().map(|c| (c.stats.messages, c.connected_s))),
                with_headers,
                by_kind,
            },
            bytes,
            samples_latency_ms: latency.summary(),
            server_errors: errors,
            disconnects: disconnect_summary(connected.iter().map(|c| c.disconnect.as_ref())),
            processes,
        }
    }

    /// The readable report.
    pub fn to_text(&self) -> String {
        use crate::report::o;
        fn u(v: Option<u64>) -> String {
            v.map_or_else(|| "-".to_owned(), |v| v.to_string())
        }
        let c = &self.connect;
        let mut t = String::new();
        let _ = writeln!(
            t,
            "motorlab-wsload: NATS over WebSocket {} ({}) for {} s ({:.2} s wall time)",
            self.nats_ws, self.subject, self.seconds, self.duration_s
        );
        let _ = writeln!(
            t,
            "viewers     {} requested: {} connected, {} subscribed, {} failed",
            c.requested, c.connected, self.subscribed, c.failed
        );
        c.write_text(&mut t, "viewer");
        let m = &self.messages;
        let k = &m.by_kind;
        let _ = writeln!(
            t,
            "messages    {} total ({} samples, {} status, {} alarm, {} experiment, {} other; {} with headers)",
            m.counts.total, k.samples, k.status, k.alarm, k.experiment, k.other, m.with_headers
        );
        let _ = writeln!(
            t,
            "per viewer  min {} / mean {} / max {}; mean rate {} msg/s",
            u(m.counts.per_client_min),
            o(m.counts.per_client_mean, 1),
            u(m.counts.per_client_max),
            o(m.counts.rate_hz_mean, 2)
        );
        let _ = writeln!(
            t,
            "bytes       {} payload, {} on the wire",
            self.bytes.payload_total, self.bytes.wire_total
        );
        match &self.samples_latency_ms {
            Some(l) => {
                let _ = writeln!(
                    t,
                    "latency     samples messages: p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms ({} messages)",
                    l.p50, l.p99, l.max, l.frames
                );
            }
            None => {
                let _ = writeln!(t, "latency     - (no samples messages)");
            }
        }
        let e = &self.server_errors;
        let _ = writeln!(
            t,
            "-ERR        {} viewers{}",
            e.clients,
            e.first
                .as_ref()
                .map_or_else(String::new, |r| format!(" (first: {r})"))
        );
        let d = &self.disconnects;
        let _ = write!(t, "disconnects {} of {}", d.disconnected, d.clients);
        if d.disconnected > 0 {
            let _ = write!(
                t,
                " (first {} s, median {} s, last {} s; first reason: {})",
                o(d.first_s, 2),
                o(d.median_s, 2),
                o(d.last_s, 2),
                d.first_reason.as_deref().unwrap_or("-")
            );
        }
        t.push('\n');
        if self.processes.is_empty() {
            let _ = writeln!(t, "process     - (no --pid)");
        }
        for p in &self.processes {
            let f = &p.figures;
            let _ = writeln!(
                t,
                "process     {} pid {} ({}): CPU avg {} % (peak {} %) of one core; RSS start {} / peak {} / final {} MiB; {} samples over {:.1} s{}",
                p.name,
                f.pid,
                p.role,
                o(f.cpu_percent_avg, 1),
                o(f.cpu_percent_peak, 1),
                o(f.rss_start_mib, 1),
                o(f.rss_peak_mib, 1),
                o(f.rss_final_mib, 1),
                f.samples,
                f.sampled_s,
                if f.exited {
                    "; exited during the run"
                } else {
                    ""
                }
            );
        }
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn viewer(messages: u64, connected_s: f64, error: Option<&str>) -> NatsClientResult {
        NatsClientResult {
            connect: ConnectOutcome::Connected { ms: 2.0 },
            stats: NatsClientStats {
                infos: 1,
                subscribed: true,
                messages,
                with_headers: 1,
                by_kind: NatsKindCounts {
                    samples: messages - 1,
                    alarm: 1,
                    ..Default::default()
                },
                payload_bytes: 100 * messages,
                wire_bytes: 150 * messages,
                pings_answered: 0,
                server_errors: u64::from(error.is_some()),
                first_error: error.map(Into::into),
            },
            connected_s,
            disconnect: error.map(|e| Disconnect {
                at_s: 3.0,
                reason: e.into(),
            }),
        }
    }

    #[test]
    fn viewers_and_processes_add_up() {
        let params = NatsRunParams {
            nats_ws: "ws://127.0.0.1:1".into(),
            subject: "motorlab.>".into(),
            clients: 3,
            seconds: 10.0,
        };
        let results = [
            viewer(40, 10.0, None),
            viewer(10, 5.0, Some("Slow Consumer")),
            NatsClientResult {
                connect: ConnectOutcome::Failed {
                    error: "refused".into(),
                },
                stats: NatsClientStats::default(),
                connected_s: 0.0,
                disconnect: None,
            },
        ];
        let lat = LatencyHistogram::new();
        lat.record_ms(1.5);
        let mut sampler = ProcSampler::new(42, 100);
        sampler.add(0.0, 0, Some(10240));
        sampler.add(10.0, 50, Some(20480));
        let procs = vec![ProcessSummary {
            role: "pid",
            name: "motorlab".into(),
            figures: sampler.summary(),
        }];
        let r = NatsReport::build(&params, 10.2, &results, 0, &lat, procs);
        assert_eq!((r.connect.connected, r.connect.failed), (2, 1));
        assert_eq!(r.subscribed, 2);
        assert_eq!(r.messages.counts.total, 50);
        assert_eq!(r.messages.counts.per_client_min, Some(10));
        assert_eq!(r.messages.counts.per_client_max, Some(40));
        assert_eq!(r.messages.counts.per_client_mean, Some(25.0));
        assert_eq!(r.messages.counts.rate_hz_mean, Some(3.0));
        assert_eq!(r.messages.with_headers, 2);
        assert_eq!(r.messages.by_kind.samples, 48);
        assert_eq!(r.bytes.payload_total, 5000);
        assert_eq!(r.server_errors.clients, 1);
        assert_eq!(r.server_errors.first.as_deref(), Some("Slow Consumer"));
        assert_eq!(r.disconnects.disconnected, 1);
        assert_eq!(r.samples_latency_ms.as_ref().unwrap().frames, 1);
        assert_eq!(r.processes[0].figures.cpu_percent_avg, Some(5.0));

        let json = serde_json::to_value(&r).unwrap();
        assert_eq!(json["processes"][0]["name"], "motorlab");
        assert_eq!(json["processes"][0]["cpu_percent_avg"], 5.0, "flattened");
        assert_eq!(json["messages"]["by_kind"]["alarm"], 2);
        let text = r.to_text();
        assert!(
            text.contains("3 requested: 2 connected, 2 subscribed, 1 failed"),
            "{text}"
        );
        assert!(
            text.contains("process     motorlab pid 42 (pid): CPU avg 5.0 %"),
            "{text}"
        );
        assert!(text.contains("first reason: Slow Consumer"), "{text}");
    }

    #[test]
    fn a_baseline_run_has_no_viewers_only_processes() {
        let params = NatsRunParams {
            nats_ws: "ws://127.0.0.1:1".into(),
            subject: "motorlab.>".into(),
            clients: 0,
            seconds: 5.0,
        };
        let r = NatsReport::build(&params, 5.0, &[], 0, &LatencyHistogram::new(), vec![]);
        assert_eq!(r.connect.connected, 0);
        assert_eq!(r.messages.counts.per_client_mean, None);
        assert!(r.samples_latency_ms.is_none());
        let text = r.to_text();
        assert!(text.contains("viewers     0 requested"), "{text}");
        assert!(
            text.contains("per viewer  min - / mean - / max -"),
            "{text}"
        );
    }
}
