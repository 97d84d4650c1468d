//! A time range as a min/max series: each bucket's first, smallest, largest and
//! last value of `y`, `ŷ`, `r` and `u`, so a day draws as a few thousand points
//! with every excursion in it.
//!
//! Key decision: wide buckets are built from the chunks' block summaries
//! ([`super::chunk::BLOCK_S`] each) without decoding a tick, so a day's view reads a
//! few megabytes instead of replaying seventeen million ticks; a block then falls
//! whole into the bucket its first tick falls in (buckets at least
//! [`SUMMARY_BLOCKS`] blocks wide, so that moves a bucket's edge by at most a
//! quarter of it). Narrow buckets decode the ticks, each in the bucket of its own
//! instant. Either way every tick is counted once and min/max skip NaN.

use std::path::Path;

use rusqlite::params;
use serde::Serialize;

use super::chunk::{self, BLOCK_S, Block, Span, tick_unix_ms};
use super::error::{StoreError, err};
use super::read::{Segments, chunk_blob, chunk_error, chunk_head};

/// Buckets at least this many blocks wide come from the summaries.
pub const SUMMARY_BLOCKS: f64 = 4.0;

/// One signal's columns.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct SpanColumns {
    /// The bucket's first value.
    pub first: Vec<f64>,
    /// Its smallest (NaN skipped; NaN when every value was).
    pub min: Vec<f64>,
    /// Its largest.
    pub max: Vec<f64>,
    /// Its last value.
    pub last: Vec<f64>,
}

impl SpanColumns {
    fn push(&mut self, s: &Span) {
        self.first.push(s.first);
        self.min.push(s.min);
        self.max.push(s.max);
        self.last.push(s.last);
    }
}

/// The non-empty buckets, as columns.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct Buckets {
    /// Each bucket's start (ms since the Unix epoch).
    pub unix_ms: Vec<f64>,
    /// Ticks in it.
    pub ticks: Vec<u64>,
    /// 1 when any of them had an alarm raised.
    pub alarm: Vec<u8>,
    /// The experiment of its first tick.
    pub experiment_id: Vec<Option<i64>>,
    /// The measurement (rad/s).
    pub y: SpanColumns,
    /// The estimate (rad/s).
    pub y_hat: SpanColumns,
    /// The residual (rad/s).
    pub r: SpanColumns,
    /// The voltage written (V).
    pub u_v: SpanColumns,
}

/// A decimated range.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Decimated {
    /// The range's start (ms).
    pub from_unix_ms: f64,
    /// Its end (ms, excluded).
    pub to_unix_ms: f64,
    /// The buckets' width (ms).
    pub bucket_ms: f64,
    /// The buckets.
    pub buckets: Buckets,
}

/// The bucket being filled.
struct Acc {
    index: i64,
    unix_ms: f64,
    ticks: u64,
    alarm: bool,
    experiment_id: Option<i64>,
    spans: [Span; 4],
}

struct Builder {
    from: f64,
    width: f64,
    acc: Option<Acc>,
    out: Buckets,
}

impl Builder {
    fn add(
        &mut self,
        unix_ms: f64,
        ticks: u64,
        alarm: bool,
        experiment: Option<i64>,
        spans: &[Span; 4],
    ) {
        // A tick's instant is origin + tick × period in floating point: one on a
        // bucket's edge may come out an ulp early, and must not fall into the
        // bucket before (a millionth of a bucket of slack).
        let index = ((unix_ms - self.from) / self.width + 1e-6).floor() as i64;
        match self.acc.as_mut() {
            Some(a) if a.index == index => {
                a.ticks += ticks;
                a.alarm |= alarm;
                for (s, n) in a.spans.iter_mut().zip(spans) {
                    s.then(n);
                }
            }
            _ => {
                self.finish();
                self.acc = Some(Acc {
                    index,
                    unix_ms: self.from + index as f64 * self.width,
                    ticks,
                    alarm,
                    experiment_id: experiment,
                    spans: *spans,
                });
            }
        }
    }

    fn finish(&mut self) {
        if let Some(a) = self.acc.take() {
            let o = &mut self.out;
            o.unix_ms.push(a.unix_ms);
            o.ticks.push(a.ticks);
            o.alarm.push(u8::from(a.alarm));
            o.experiment_id.push(a.experiment_id);
            o.y.push(&a.spans[0]);
            o.y_hat.push(&a.spans[1]);
            o.r.push(&a.spans[2]);
            o.u_v.push(&a.spans[3]);
        }
    }
}

fn one(v: f64) -> Span {
    Span {
        first: v,
        min: v,
        max: v,
        last: v,
    }
}

/// `[from_ms, to_ms)` in at most `max_points` buckets, each at least `min_bucket_ms`
/// wide (the loop's period: a narrower bucket could only be empty or hold one
/// tick), on a read-only connection of its own.
pub fn decimate(
    db: &Path,
    from_ms: f64,
    to_ms: f64,
    max_points: u32,
    min_bucket_ms: f64,
) -> Result<Decimated, StoreError> {
    // An empty range: no bucket, width 0.
    let width = if to_ms > from_ms {
        ((to_ms - from_ms) / f64::from(max_points.max(1))).max(min_bucket_ms)
    } else {
        0.0
    };
    let conn = super::read::reader(db)?;
    let what = "reading recorded ticks";
    let mut b = Builder {
        from: from_ms,
        width,
        acc: None,
        out: Buckets::default(),
    };
    if width <= 0.0 {
        return Ok(Decimated {
            from_unix_ms: from_ms,
            to_unix_ms: to_ms,
            bucket_ms: 0.0,
            buckets: Buckets::default(),
        });
    }
    let summaries = width >= SUMMARY_BLOCKS * BLOCK_S * 1000.0;
    let mut segments = Segments::new();
    let mut stmt = conn
        .prepare(if summaries {
            "SELECT segment, first_tick, ticks, experiment_id, summary FROM chunks
             WHERE first_unix_ms < ?2 AND last_unix_ms >= ?1
             ORDER BY first_unix_ms, segment, first_tick"
        } else {
            "SELECT segment, first_tick, ticks, experiment_id, data FROM chunks
             WHERE first_unix_ms < ?2 AND last_unix_ms >= ?1
             ORDER BY first_unix_ms, segment, first_tick"
        })
        .map_err(err(db, what))?;
    let mut rows = stmt.query(params![from_ms, to_ms]).map_err(err(db, what))?;
    while let Some(r) = rows.next().map_err(err(db, what))? {
        let head = chunk_head(r).map_err(err(db, what))?;
        let blob = chunk_blob(r).map_err(err(db, what))?;
        let seg = segments.get(&conn, db, head.segment)?;
        if summaries {
            let blocks: Vec<Block> = chunk::blocks(&head, blob).map_err(|e| chunk_error(db, &e))?;
            for block in blocks {
                let at = tick_unix_ms(seg.started_unix_ms, seg.period_s, block.first_tick);
                if (from_ms..to_ms).contains(&at) {
                    b.add(
                        at,
                        u64::from(block.ticks),
                        block.alarm,
                        head.experiment_id,
                        &block.spans,
                    );
                }
            }
        } else {
            chunk::decode(&head, blob, seg, |t| {
                if (from_ms..to_ms).contains(&t.unix_ms) {
                    let s = &t.sample;
                    b.add(
                        t.unix_ms,
                        1,
                        s.alarm,
                        t.experiment_id,
                        &[one(s.y), one(s.y_hat), one(s.r), one(s.u_v)],
                    );
                }
                true
            })
            .map_err(|e| chunk_error(db, &e))?;
        }
    }
    b.finish();
    Ok(Decimated {
        from_unix_ms: from_ms,
        to_unix_ms: to_ms,
        bucket_ms: width,
        buckets: b.out,
    })
}
