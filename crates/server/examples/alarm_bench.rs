//! What the alarm log costs, measured on a real SQLite file:
//!
//! 1. **An episode's writes** (its raise and its clearing, each committed with
//!    `synchronous = FULL` before anyone is told): time per episode, beside the
//!    same run's peer, the webhook outbox's two events for the same episode, and
//!    against the fastest alarm storm the detector can make at the shipped
//!    settings (one episode per `raise_after + clear_after` ticks).
//! 2. **Reading a long history**: a table of N episodes (default 100 000: years of
//!    a noisy bench) written in one transaction, then the dashboard's page load
//!    (the last 24 h, 20 rows, with its total), the header's count, one episode,
//!    and a bulk acknowledgement of 1 000.
//!
//! `cargo run --release -p motorlab-server --example alarm_bench -- [EPISODES] [HISTORY]`

use std::time::Instant;

use motorlab_server::alarms::{AlarmLog, BandLimits, Filter};
use motorlab_server::frames::{Alarm, AlarmName, AlarmState};

fn frame(tick: u64, unix_ms: f64) -> Alarm {
    Alarm {
        side: Some(motorlab_fdd::Side::Upper),
        residual: Some(0.07),
        ..Alarm::transition(AlarmState::Raised, AlarmName::Residual, tick, unix_ms)
    }
}

const BAND: BandLimits = BandLimits {
    lower: -0.05,
    upper: 0.05,
};

fn median_ms(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let episodes: u64 = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(500);
    let history: u64 = std::env::args()
        .nth(2)
        .and_then(|a| a.parse().ok())
        .unwrap_or(100_000);
    let dir = tempfile::tempdir().expect("a temporary directory");
    let db = dir.path().join("motorlab.sqlite3");

    // 1. An episode's writes, and the outbox's for the same two events.
    let log = AlarmLog::open(&db).expect("the alarm log").log;
    let since = Instant::now();
    for i in 0..episodes {
        let mut raise = frame(i * 22, 1.0e12 + i as f64);
        let r = log.raise(&mut raise, BAND, false);
        let mut clear = frame(i * 22 + 21, 1.0e12 + i as f64 + 0.5);
        clear.state = AlarmState::Cleared;
        clear.alarm_id = Some(r.id);
        log.condition_ended(clear, Some(0.08), true);
    }
    let log_ms = since.elapsed().as_secs_f64() * 1000.0 / episodes as f64;
    assert_eq!(log.unwritten().0, 0, "every episode written");
    let hook = motorlab_config::WebhookSection {
        url: "http://127.0.0.1:9/hook".into(),
        secret: "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw".into(),
        events: vec!["alarm.raised".into(), "alarm.cleared".into()],
        detectors: None,
        timeout_s: 5.0,
    };
    let outbox = motorlab_server::webhook::Outbox::open(&db, &[hook]).expect("the outbox");
    let data = frame(0, 1.0e12).data();
    let since = Instant::now();
    for _ in 0..episodes {
        outbox
            .enqueue("alarm.raised", data.clone())
            .expect("queued");
        outbox
            .enqueue("alarm.cleared", data.clone())
            .expect("queued");
    }
    let outbox_ms = since.elapsed().as_secs_f64() * 1000.0 / episodes as f64;
    // The shipped settings: 5 ms ticks, raised after 2 ticks out, cleared after 20 in.
    let storm_per_s = 1000.0 / (5.0 * 22.0);
    let capacity = 1000.0 / log_ms;
    println!(
        "episode writes (raise + clearing, FULL sync): {log_ms:.2} ms an episode over {episodes}; \
         peer, the outbox's two events: {outbox_ms:.2} ms ({:.2}x)",
        log_ms / outbox_ms
    );
    println!(
        "capacity {capacity:.0} episodes/s against the fastest storm the detector makes ({storm_per_s:.1}/s at 5 ms, raise_after 2, clear_after 20): {:.0}x headroom",
        capacity / storm_per_s
    );
    drop(outbox);
    drop(log);

    // 2. A long history, written at once, then read as the dashboard does.
    {
        let conn = rusqlite::Connection::open(&db).expect("the database");
        let tx = conn.unchecked_transaction().expect("a transaction");
        {
            let mut ins = tx
                .prepare(
                    "INSERT INTO alarms (id, kind, state, side, band_lower, band_upper, raised_tick,
                         raised_unix_ms, residual_at_raise, peak_abs_r, cleared_tick, cleared_unix_ms,
                         ended_unix_ms, latched, shelved, acknowledged_by, acknowledged_unix_ms)
                     VALUES (?1, 'residual', 'cleared', 'upper', -0.05, 0.05, ?2, ?3, 0.07, 0.08,
                             ?4, ?5, ?5, 0, 0, ?6, ?7)",
                )
                .expect("the insert");
            // One episode every 5 minutes, back from 1.0e12 ms; the newest 1 000
            // unacknowledged.
            let first = episodes as i64 + 1;
            for i in 0..history as i64 {
                let at = 1.0e12 - (history as i64 - i) as f64 * 300_000.0;
                let acked = i < history as i64 - 1000;
                ins.execute(rusqlite::params![
                    first + i,
                    i * 60_000,
                    at,
                    i * 60_000 + 21,
                    at + 110.0,
                    acked.then_some("bench"),
                    acked.then_some(at + 1000.0),
                ])
                .expect("a row");
            }
        }
        tx.commit().expect("committed");
    }
    let opened = Instant::now();
    let log = AlarmLog::open(&db).expect("the alarm log").log;
    let open_ms = opened.elapsed().as_secs_f64() * 1000.0;
    let now = 1.0e12 + episodes as f64;
    let day = Filter {
        from_unix_ms: Some(now - 86_400_000.0),
        ..Filter::default()
    };
    let mut page = Vec::new();
    let mut total = 0;
    let mut unacked_page = Vec::new();
    let mut one = Vec::new();
    for i in 0..50 {
        let t = Instant::now();
        let (items, n) = log.list(&day, 20, 0).expect("a page");
        page.push(t.elapsed().as_secs_f64() * 1000.0);
        total = n;
        assert_eq!(items.len(), 20);
        let t = Instant::now();
        let unacked = Filter {
            acknowledged: Some(false),
            ..Filter::default()
        };
        log.list(&unacked, 20, 0).expect("a page");
        unacked_page.push(t.elapsed().as_secs_f64() * 1000.0);
        let t = Instant::now();
        log.get(episodes as i64 + 1 + i * 1000).expect("an episode");
        one.push(t.elapsed().as_secs_f64() * 1000.0);
    }
    let t = Instant::now();
    let acked = log
        .acknowledge_all("bench", Some("bulk"), now)
        .expect("acknowledged");
    let bulk_ms = t.elapsed().as_secs_f64() * 1000.0;
    println!(
        "history of {} episodes: open {open_ms:.1} ms (counts them); last 24 h page (20 of {total}): {:.2} ms; \
         unacknowledged page: {:.2} ms; one episode: {:.3} ms; bulk acknowledgement of {}: {bulk_ms:.1} ms",
        history + episodes,
        median_ms(page),
        median_ms(unacked_page),
        median_ms(one),
        acked.len()
    );
    let size = std::fs::metadata(&db).map(|m| m.len()).unwrap_or(0)
        + std::fs::metadata(dir.path().join("motorlab.sqlite3-wal"))
            .map(|m| m.len())
            .unwrap_or(0);
    println!(
        "database with the history: {:.1} MB, {:.0} bytes an episode (the outbox's rows included)",
        size as f64 / 1e6,
        size as f64 / (history + episodes) as f64
    );
}
