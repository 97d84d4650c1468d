//! The measuring side of `motorlab-wsload`, a load tool for motorlab's WebSocket
//! stream: pure functions and accumulators, with no I/O and no clock of their own
//! (callers pass the times in), so every figure the tool reports is unit-tested here.
//!
//! - [`LatencyHistogram`]: sample-to-client latency of every `samples` frame, shared
//!   by all reading clients (lock-free), with p50/p99/p99.9/max;
//! - [`percentile`]: exact nearest-rank percentile of a sorted slice;
//! - [`Continuity`]: lost samples of one client, from `first_tick` continuity and
//!   `gap` frames;
//! - [`ClientStats`]: everything one reading client counts, fed one text frame at a
//!   time by [`ClientStats::on_text`];
//! - [`parse_proc_stat`], [`parse_vm_rss_kib`], [`parse_max_open_files`],
//!   [`parse_clk_tck`] and [`ProcSampler`]: the daemon's CPU and RSS from `/proc`;
//! - [`Report`]: the figures of a run, as text ([`Report::to_text`]) or JSON (serde);
//! - with `--nats-ws`, viewers of the lab bus on nats-server's WebSocket listener:
//!   [`NatsParser`] and [`NatsSession`], the NATS protocol over the WebSocket's
//!   bytes, and [`NatsReport`], their figures and every sampled process's.

#![forbid(unsafe_code)]

mod args;
mod continuity;
mod frames;
mod latency;
mod nats;
mod nats_report;
mod procfs;
mod report;

pub use args::*;
pub use continuity::*;
pub use frames::*;
pub use latency::*;
pub use nats::*;
pub use nats_report::*;
pub use procfs::*;
pub use report::*;

#[cfg(test)]
mod tests {
    use super::*;
    use crate::latency::BUCKETS;

    // --- percentiles ---

    #[test]
    fn percentile_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.5), Some(50.0));
        assert_eq!(percentile(&v, 0.99), Some(99.0));
        assert_eq!(percentile(&v, 0.999), Some(100.0));
        assert_eq!(percentile(&v, 1.0), Some(100.0));
        assert_eq!(percentile(&v, 0.0), Some(1.0));
        assert_eq!(percentile(&v, 0.001), Some(1.0));
        assert_eq!(percentile(&[], 0.5), None);
        assert_eq!(percentile(&[7.0], 0.999), Some(7.0));
        let w = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(percentile(&w, 0.5), Some(2.0));
        assert_eq!(percentile(&w, 0.51), Some(3.0));
    }

    #[test]
    fn buckets_are_contiguous_and_tight() {
        let mut prev = 0usize;
        for v in 0..300_000u64 {
            let i = bucket_index(v);
            assert!(i == prev || i == prev + 1, "v {v}: {i} after {prev}");
            assert!(bucket_high(i) >= v);
            assert!(
                bucket_high(i) - v <= v / 1024,
                "v {v} high {}",
                bucket_high(i)
            );
            if i > 0 {
                assert!(bucket_high(i - 1) < v);
            }
            prev = i;
        }
        assert!(bucket_index(u64::MAX) < BUCKETS);
        assert_eq!(bucket_high(bucket_index(u64::MAX)), u64::MAX);
        for v in [255, 256, 257, 1 << 20, (1 << 20) + 12345, 3_600_000_000] {
            let h = bucket_high(bucket_index(v));
            assert!(h >= v && h - v <= v / 1024);
        }
    }

    #[test]
    fn histogram_matches_exact_percentiles_within_resolution() {
        let h = LatencyHistogram::new();
        // A deterministic spread from 0.1 ms to ~200 ms.
        let mut vals: Vec<f64> = (0..10_000u64)
            .map(|i| ((i * 7919) % 10_000) as f64 * 0.02 + 0.1)
            .collect();
        for v in &vals {
            h.record_ms(*v);
        }
        vals.sort_by(f64::total_cmp);
        for q in [0.5, 0.9, 0.99, 0.999, 1.0] {
            let exact = percentile(&vals, q).unwrap();
            let got = h.quantile_ms(q).unwrap();
            assert!(
                got >= exact - 0.0005 && got <= exact * (1.0 + 1.0 / 1024.0) + 0.001,
                "q {q}: {got} vs {exact}"
            );
        }
        let s = h.summary().unwrap();
        assert_eq!(s.frames, 10_000);
        assert!((s.max - 200.08).abs() < 1e-9, "{}", s.max);
        assert!((s.min - 0.1).abs() < 1e-9);
        let mean = vals.iter().sum::<f64>() / vals.len() as f64;
        assert!((s.mean - mean).abs() < 0.001);
        assert_eq!(s.negative, 0);
        assert!(s.p50 <= s.p99 && s.p99 <= s.p999 && s.p999 <= s.max);
    }

    #[test]
    fn histogram_small_exact_and_negative() {
        let h = LatencyHistogram::new();
        assert!(h.summary().is_none());
        assert_eq!(h.quantile_ms(0.5), None);
        for v in [0.003, 0.005, 0.010, -2.0, f64::NAN] {
            h.record_ms(v);
        }
        let s = h.summary().unwrap();
        assert_eq!(s.frames, 4);
        assert_eq!(s.negative, 1);
        assert_eq!(s.min, -2.0);
        assert_eq!(s.max, 0.010);
        assert_eq!(s.p50, 0.003);
        assert_eq!(s.p99, 0.010);
    }

    // --- continuity ---

    #[test]
    fn continuous_stream_loses_nothing() {
        let mut c = Continuity::new();
        c.on_samples(1000, 8); // joined late: earlier ticks are not lost
        c.on_samples(1008, 8);
        c.on_samples(1016, 5);
        c.on_samples(1021, 0);
        c.on_samples(1021, 8);
        assert_eq!(
            (c.lost(), c.jumps(), c.rewinds(), c.unannounced()),
            (0, 0, 0, 0)
        );
        assert_eq!(c.next_tick(), Some(1029));
    }

    #[test]
    fn jumps_count_missing_ticks() {
        let mut c = Continuity::new();
        c.on_samples(0, 8);
        c.on_samples(16, 8); // 8..16 missing
        c.on_samples(24, 8);
        c.on_samples(35, 8); // 32..35 missing
        assert_eq!(c.lost(), 11);
        assert_eq!(c.jumped(), 11);
        assert_eq!(c.jumps(), 2);
        assert_eq!(c.unannounced(), 11);
        assert_eq!(c.gap_frames(), 0);
    }

    #[test]
    fn gap_before_jump_is_not_counted_twice() {
        let mut c = Continuity::new();
        c.on_samples(0, 8);
        c.on_gap(8, 16); // announces 8..24
        c.on_samples(24, 8);
        assert_eq!(c.lost(), 16);
        assert_eq!(c.jumped(), 16);
        assert_eq!(c.unannounced(), 0);
        assert_eq!((c.gap_frames(), c.gap_missed()), (1, 16));
    }

    #[test]
    fn gap_after_jump_is_not_counted_twice() {
        let mut c = Continuity::new();
        c.on_samples(0, 8);
        c.on_samples(24, 8);
        c.on_gap(8, 16);
        assert_eq!(c.lost(), 16);
        assert_eq!(c.unannounced(), 0);
    }

    #[test]
    fn gap_without_a_following_frame_still_counts() {
        // Dropped by the daemon right after its gap frame: no jump shows the loss,
        // and it adds to a silent loss before it.
        let mut c = Continuity::new();
        c.on_samples(0, 8);
        c.on_samples(16, 8); // 8..16 silent
        c.on_gap(24, 40);
        assert_eq!(c.lost(), 48);
        assert_eq!(c.jumped(), 8);
        assert_eq!(c.unannounced(), 8);
    }

    #[test]
    fn mixed_announced_and_silent_losses() {
        let mut c = Continuity::new();
        c.on_samples(0, 8);
        c.on_samples(16, 8); // 8..16 silent
        c.on_gap(24, 16); // 24..40 announced
        c.on_samples(40, 8);
        c.on_samples(48, 8);
        c.on_samples(59, 8); // 56..59 silent
        c.on_samples(80, 8); // 67..80 seen first...
        c.on_gap(67, 13); // ...announced after
        assert_eq!(c.jumped(), 8 + 16 + 3 + 13);
        assert_eq!(c.lost(), 40);
        assert_eq!(c.gap_missed(), 29);
        assert_eq!(c.unannounced(), 11);
        assert_eq!(c.jumps(), 4);
    }

    #[test]
    fn rewind_restarts_the_count() {
        let mut c = Continuity::new();
        c.on_samples(100, 8);
        c.on_samples(0, 8); // daemon restarted
        c.on_samples(8, 8);
        c.on_samples(4, 8); // overlap
        c.on_samples(12, 8);
        assert_eq!(c.lost(), 0);
        assert_eq!(c.rewinds(), 2);
        c.on_samples(28, 8); // a loss after the restart still counts
        assert_eq!(c.lost(), 8);
    }

    // --- frames ---

    fn samples_json(first_tick: u64, unix_ms: f64, n: usize) -> String {
        let col = |v: &str| format!("[{}]", vec![v; n].join(","));
        format!(
            r#"{{"type":"samples","experiment_id":null,"first_tick":{first_tick},"unix_ms":{unix_ms},"t_s":{},"u_v":{},"y":{},"y_hat":{},"r":{},"alarm":{}}}"#,
            col("0.005"),
            col("6.0"),
            col("1.5"),
            col("1.49"),
            col("0.01"),
            col("false")
        )
    }

    #[test]
    fn frames_are_classified() {
        assert_eq!(
            parse_frame(r#"{"type":"hello","version":"0.1","period_s":0.005}"#),
            Frame::Hello
        );
        assert_eq!(
            parse_frame(&samples_json(42, 1.7e12, 8)),
            Frame::Samples {
                first_tick: 42,
                len: 8,
                unix_ms: 1.7e12
            }
        );
        assert_eq!(
            parse_frame(r#"{"type":"gap","from_tick":8,"to_tick":23,"missed":16}"#),
            Frame::Gap {
                from_tick: 8,
                missed: 16
            }
        );
        // Event frames with fields that share a column's name but not its type.
        assert_eq!(
            parse_frame(r#"{"type":"alarm","alarm":true,"r":0.4,"tick":5,"y":{"a":1}}"#),
            Frame::Alarm
        );
        assert_eq!(
            parse_frame(r#"{"type":"experiment","id":3,"state":"running","first_tick":"x"}"#),
            Frame::Experiment
        );
        assert_eq!(parse_frame(r#"{"type":"pong"}"#), Frame::Other);
        assert_eq!(parse_frame("not json"), Frame::Invalid);
        assert_eq!(parse_frame(r#"{"no":"type"}"#), Frame::Invalid);
        assert_eq!(parse_frame(r#"{"type":"gap"}"#), Frame::Invalid);
        assert_eq!(
            parse_frame(r#"{"type":"samples","first_tick":1,"t_s":[1]}"#),
            Frame::Invalid
        );
        assert_eq!(
            parse_frame(r#"{"type":"samples","first_tick":1,"unix_ms":5,"t_s":[1,2],"y":[1]}"#),
            Frame::Invalid
        );
        assert_eq!(
            parse_frame(r#"{"type":"samples","first_tick":1,"unix_ms":5,"t_s":[]}"#),
            Frame::Samples {
                first_tick: 1,
                len: 0,
                unix_ms: 5.0
            }
        );
    }

    #[test]
    fn client_stats_count_everything() {
        let h = LatencyHistogram::new();
        let mut s = ClientStats::default();
        let t0 = 1.7e12;
        s.on_text(
            r#"{"type":"hello","version":"0.1","period_s":0.005}"#,
            t0,
            &h,
        );
        s.on_text(&samples_json(0, t0, 8), t0 + 40.0, &h);
        s.on_text(&samples_json(8, t0 + 40.0, 8), t0 + 82.5, &h);
        s.on_text(
            r#"{"type":"gap","from_tick":16,"to_tick":31,"missed":16}"#,
            t0 + 120.0,
            &h,
        );
        s.on_text(&samples_json(32, t0 + 160.0, 8), t0 + 200.0, &h);
        s.on_text(r#"{"type":"alarm","tick":3}"#, t0, &h);
        s.on_text(r#"{"type":"experiment","id":1}"#, t0, &h);
        s.on_text(r#"{"type":"whatever"}"#, t0, &h);
        s.on_text("garbage", t0, &h);
        s.on_binary();
        assert_eq!(
            s.frames,
            FrameCounts {
                total: 10,
                hello: 1,
                samples: 3,
                gap: 1,
                alarm: 1,
                experiment: 1,
                other: 1,
                invalid: 1,
                binary: 1
            }
        );
        assert_eq!(s.samples, 24);
        assert_eq!(s.continuity.lost(), 16);
        assert_eq!(s.continuity.unannounced(), 0);
        let l = h.summary().unwrap();
        assert_eq!(l.frames, 3);
        assert!(
            l.p50 >= 40.0 && l.p50 < 40.0 * (1.0 + 1.0 / 1024.0),
            "{}",
            l.p50
        );
        assert_eq!(l.max, 42.5);
    }

    // --- /proc ---

    #[test]
    fn stat_parsing() {
        let s = "1234 (my (odd) cmd) S 1 1234 1234 0 -1 4194304 100 0 0 0 157 42 0 0 20 0 4 0 1000 123456 789 18446744073709551615\n";
        assert_eq!(
            parse_proc_stat(s),
            Some(ProcCpu {
                utime: 157,
                stime: 42
            })
        );
        assert_eq!(parse_proc_stat(s).unwrap().total(), 199);
        assert_eq!(parse_proc_stat("1234 (x) S 1 2 3"), None);
        assert_eq!(parse_proc_stat("no parenthesis"), None);
        assert_eq!(parse_proc_stat("1 (x) S 1 1 1 0 -1 0 0 0 0 0 abc 4"), None);
    }

    #[test]
    fn stat_parsing_of_this_process() {
        // Burn some CPU so utime is likely > 0, then parse our own stat.
        let mut x = 0u64;
        for i in 0..20_000_000u64 {
            x = x.wrapping_mul(31).wrapping_add(i);
        }
        std::hint::black_box(x);
        let s = std::fs::read_to_string("/proc/self/stat").unwrap();
        let cpu = parse_proc_stat(&s).expect("parse /proc/self/stat");
        let clk = std::process::Command::new("getconf")
            .arg("CLK_TCK")
            .output()
            .ok()
            .and_then(|o| parse_clk_tck(&String::from_utf8_lossy(&o.stdout)));
        if let Some(clk) = clk {
            assert!(clk >= 1);
            // Not more CPU than a generous bound of wall time since boot of this test.
            assert!(cpu.total() / clk < 3600 * 64);
        }
    }

    #[test]
    fn status_parsing() {
        let s = "Name:\tmotorlab\nVmPeak:\t  20000 kB\nVmRSS:\t   12345 kB\nThreads:\t4\n";
        assert_eq!(parse_vm_rss_kib(s), Some(12345));
        assert_eq!(parse_vm_rss_kib("Name:\tkthreadd\nThreads:\t1\n"), None);
        assert_eq!(parse_vm_rss_kib("VmRSS:\t12 MB\n"), None);
        let own = std::fs::read_to_string("/proc/self/status").unwrap();
        let rss = parse_vm_rss_kib(&own).expect("VmRSS of this process");
        assert!(rss > 0 && rss < 64 * 1024 * 1024, "{rss}");
    }

    #[test]
    fn limits_and_clk_tck_parsing() {
        let s = "Limit                     Soft Limit           Hard Limit           Units     \n\
                 Max cpu time              unlimited            unlimited            seconds   \n\
                 Max open files            1024                 524288               files     \n";
        assert_eq!(parse_max_open_files(s), Some(1024));
        assert_eq!(
            parse_max_open_files(
                "Max open files            unlimited            unlimited            files\n"
            ),
            Some(u64::MAX)
        );
        assert_eq!(parse_max_open_files("nothing"), None);
        let own = std::fs::read_to_string("/proc/self/limits").unwrap();
        assert!(parse_max_open_files(&own).unwrap() >= 3);
        assert_eq!(parse_clk_tck("100\n"), Some(100));
        assert_eq!(parse_clk_tck("0\n"), None);
        assert_eq!(parse_clk_tck("undefined\n"), None);
    }

    #[test]
    fn proc_sampler_figures() {
        let mut p = ProcSampler::new(7, 100);
        p.add(0.0, 1000, Some(10 * 1024));
        p.add(0.5, 1025, Some(30 * 1024)); // 25 ticks in 0.5 s = 50 %
        p.add(1.0, 1100, Some(20 * 1024)); // 75 ticks in 0.5 s = 150 %
        let s = p.summary();
        assert_eq!(s.samples, 3);
        assert!((s.cpu_percent_avg.unwrap() - 100.0).abs() < 1e-9);
        assert!((s.cpu_percent_peak.unwrap() - 150.0).abs() < 1e-9);
        assert_eq!(s.rss_start_mib, Some(10.0));
        assert_eq!(s.rss_peak_mib, Some(30.0));
        assert_eq!(s.rss_final_mib, Some(20.0));
        assert!(!s.exited);
        let mut q = ProcSampler::new(7, 100);
        q.add(0.0, 5, None);
        q.mark_exited();
        let s = q.summary();
        assert_eq!(
            (s.cpu_percent_avg, s.rss_peak_mib, s.exited),
            (None, None, true)
        );
    }

    // --- arguments and report ---

    #[test]
    fn validation_bounds() {
        assert!(validate("ws://127.0.0.1:8080/ws", 1, 0, 1.0, 5.0).is_ok());
        assert!(validate("ws://h/ws", 10_000, 10_000, 3600.0, 60.0).is_ok());
        assert!(validate("http://h/ws", 1, 0, 1.0, 5.0).is_err());
        assert!(
            validate("wss://h/ws", 1, 0, 1.0, 5.0)
                .unwrap_err()
                .contains("wss")
        );
        assert!(validate("ws://h/ws", 0, 0, 1.0, 5.0).is_err());
        assert!(validate("ws://h/ws", 10_001, 0, 1.0, 5.0).is_err());
        assert!(validate("ws://h/ws", 2, 3, 1.0, 5.0).is_err());
        assert!(validate("ws://h/ws", 2, 0, 0.0, 5.0).is_err());
        assert!(validate("ws://h/ws", 2, 0, 3600.5, 5.0).is_err());
        assert!(validate("ws://h/ws", 2, 0, f64::NAN, 5.0).is_err());
        assert!(validate("ws://h/ws", 2, 0, 1.0, 0.0).is_err());
    }

    #[test]
    fn nats_validation_bounds() {
        let ok = |clients, subject| validate_nats("ws://127.0.0.1:1", clients, subject, 1.0, 5.0);
        // 0 viewers: the baseline that only samples the processes.
        assert!(ok(0, "motorlab.>").is_ok());
        assert!(ok(10_000, "motorlab.*.alarm").is_ok());
        assert!(ok(10_001, "motorlab.>").unwrap_err().contains("0 to 10000"));
        for bad in ["", "motorlab..x", "motorlab.", "a b", "a\tb"] {
            assert!(ok(1, bad).unwrap_err().starts_with("--subject"), "{bad:?}");
        }
        assert!(validate_nats("wss://h", 1, "s", 1.0, 5.0).is_err());
        assert!(validate_nats("ws://h", 1, "s", 0.0, 5.0).is_err());
        assert!(validate_nats("ws://h", 1, "s", 1.0, 61.0).is_err());
    }

    #[test]
    fn report_aggregates_clients() {
        let h = LatencyHistogram::new();
        let mut a = ClientStats::default();
        a.on_text(&samples_json(0, 0.0, 8), 10.0, &h);
        a.on_text(&samples_json(16, 80.0, 8), 100.0, &h);
        let mut b = ClientStats::default();
        b.on_text(&samples_json(0, 0.0, 8), 30.0, &h);
        let ok = |stats: ClientStats, slow: bool, disconnect: Option<Disconnect>| ClientResult {
            slow,
            connect: ConnectOutcome::Connected { ms: 2.0 },
            stats,
            connected_s: 0.08,
            disconnect,
        };
        let results = vec![
            ok(a, false, None),
            ok(
                b,
                false,
                Some(Disconnect {
                    at_s: 1.5,
                    reason: "close 1008".into(),
                }),
            ),
            ok(
                ClientStats::default(),
                true,
                Some(Disconnect {
                    at_s: 0.7,
                    reason: "reset".into(),
                }),
            ),
            ClientResult {
                slow: false,
                connect: ConnectOutcome::Failed {
                    error: "refused".into(),
                },
                stats: ClientStats::default(),
                connected_s: 0.0,
                disconnect: None,
            },
        ];
        let params = RunParams {
            url: "ws://x/ws".into(),
            clients: 5,
            slow: 1,
            seconds: 2.0,
        };
        let r = Report::build(&params, 2.01, &results, 1, &h, None);
        assert_eq!(r.connect.connected, 3);
        assert_eq!(r.connect.failed, 2);
        assert_eq!(
            (r.connect.reading, r.connect.slow, r.connect.aborted),
            (2, 1, 1)
        );
        assert_eq!(
            r.connect.errors,
            vec![ErrorCount {
                error: "refused".into(),
                count: 1
            }]
        );
        assert_eq!(r.samples.total, 24);
        assert_eq!(
            (r.samples.per_client_min, r.samples.per_client_max),
            (Some(8), Some(16))
        );
        assert_eq!(r.lost.total, 8);
        assert_eq!(r.lost.per_client_max, 8);
        assert_eq!(r.lost.clients_with_loss, 1);
        assert_eq!(r.frames.samples, 3);
        let l = r.latency_ms.as_ref().unwrap();
        assert_eq!((l.frames, l.max, l.min), (3, 30.0, 10.0));
        assert_eq!(r.disconnects.reading.disconnected, 1);
        assert_eq!(r.disconnects.reading.first_s, Some(1.5));
        assert_eq!(r.disconnects.slow.clients, 1);
        assert_eq!(r.disconnects.slow.first_reason.as_deref(), Some("reset"));
        let text = r.to_text();
        assert!(
            text.contains("3 connected (2 reading, 1 slow), 2 failed"),
            "{text}"
        );
        assert!(text.contains("lost        8 samples"), "{text}");
        let v = serde_json::to_value(&r).unwrap();
        assert_eq!(v["lost"]["total"], 8);
        assert_eq!(v["daemon"], serde_json::Value::Null);
    }
}
