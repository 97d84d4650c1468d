//! A chunk: up to a minute of consecutive loop ticks in one compressed row, and the
//! codec that writes and reads it.
//!
//! Key decision: a chunk keeps the loop's *inputs* and recomputes the rest. It
//! stores the detector's checkpoint before its first tick ([`DetectorState`]), then
//! per tick the measurement, the commanded voltage and the fault truth; the
//! estimate, the residual, the alarms, the applied voltage, `tick` and `t_s` are
//! the same tick code run again on the way out ([`Detector::step_with`]), bit for
//! bit. The builder proves it as it goes: it replays every tick it takes and
//! compares with what the loop produced, and a tick that does not reproduce (a band
//! change, an observer reset, skipped periods, another experiment) starts the next
//! chunk from that tick's own checkpoint. So a chunk is lossless by construction,
//! never by assumption.
//!
//! Columns are transformed one by one before zstd sees them: a column of one value
//! is that value; a column of few distinct values (a 16-bit converter's readings)
//! is a dictionary and narrow indices; any other float column is XOR- or
//! delta-of-delta-coded on its bit pattern and byte-shuffled, whichever leaves more
//! zero bytes. A chunk also carries a summary per block of [`BLOCK_S`] (first,
//! min, max and last of `y`, `ŷ`, `r` and `u`), so a day's view is read from the
//! summaries without decoding a tick.
//!
//! Chunks recorded before checkpoints existed (migrated from schema 1) keep their
//! outputs as columns of their own ("raw" chunks); they decode the same way.

use motorlab_fdd::{Detector, DetectorState, FaultTruth, ObserverDesign, TickOutput};
use motorlab_rt::Sample;

use crate::model::{SampleRow, TickRow};

/// Seconds of loop time a chunk holds at most.
pub const CHUNK_S: f64 = 60.0;
/// Seconds of loop time a summary block covers.
pub const BLOCK_S: f64 = 1.0;
/// The codec's version, the body's first byte. Version 2 adds a column of the
/// sequential detectors' raised alarms (their state is not in a checkpoint, so
/// they are kept, not recomputed); version 1 chunks decode with none.
const VERSION: u8 = 2;
const MODE_REPLAY: u8 = 0;
const MODE_RAW: u8 = 1;
/// zstd's level: 3 (its default) compresses a chunk of 12,000 ticks in well under
/// a millisecond; higher levels gain a few percent at several times the cost.
const ZSTD_LEVEL: i32 = 3;

/// Ticks in a chunk and in a block at `period_s`.
pub fn ticks_per(period_s: f64, span_s: f64) -> usize {
    ((span_s / period_s).round() as usize).max(1)
}

/// The nominal instant of `loop_tick` in a loop started at `started_unix_ms` (ms).
/// One formula, used to write and to read, so every instant is reproduced exactly.
#[inline]
pub fn tick_unix_ms(started_unix_ms: f64, period_s: f64, loop_tick: u64) -> f64 {
    started_unix_ms + loop_tick as f64 * (period_s * 1000.0)
}

/// What a chunk's decoder needs of its segment.
#[derive(Debug, Clone)]
pub struct SegmentInfo {
    /// The segment's id.
    pub id: i64,
    /// When its loop started (ms since the Unix epoch).
    pub started_unix_ms: f64,
    /// Its loop period (s).
    pub period_s: f64,
    /// Its observer design: None for a segment migrated from schema 1 (raw chunks).
    pub design: Option<ObserverDesign<2, 1>>,
}

/// A chunk's row, without its data.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChunkHead {
    /// Its segment.
    pub segment: i64,
    /// The loop tick of its first tick.
    pub first_tick: u64,
    /// How many consecutive ticks it holds.
    pub ticks: u64,
    /// The experiment of its ticks.
    pub experiment_id: Option<i64>,
}

/// An encoded chunk, ready for its row.
#[derive(Debug, Clone)]
pub struct Encoded {
    /// The row's columns.
    pub head: ChunkHead,
    /// The instant of the first tick (ms).
    pub first_unix_ms: f64,
    /// The instant of the last tick (ms).
    pub last_unix_ms: f64,
    /// Whether any tick had an alarm raised.
    pub alarm: bool,
    /// The ticks, compressed.
    pub data: Vec<u8>,
    /// The block summaries, compressed.
    pub summary: Vec<u8>,
}

/// A chunk that cannot be read back.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("chunk {segment}/{first_tick}: {what}")]
pub struct ChunkError {
    /// Its segment.
    pub segment: i64,
    /// Its first loop tick.
    pub first_tick: u64,
    /// What is wrong.
    pub what: String,
}

/// The first, smallest, largest and last value of one signal over a block; NaN
/// values are left out of the smallest and largest (NaN when all are NaN).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Span {
    /// The block's first tick's value.
    pub first: f64,
    /// The smallest value.
    pub min: f64,
    /// The largest value.
    pub max: f64,
    /// The block's last tick's value.
    pub last: f64,
}

impl Span {
    fn new(v: f64) -> Self {
        Self {
            first: v,
            min: v,
            max: v,
            last: v,
        }
    }

    fn add(&mut self, v: f64) {
        // f64::min/max return the other operand for a NaN: NaNs are skipped, and a
        // span that began with NaN takes the first number that comes.
        self.min = self.min.min(v);
        self.max = self.max.max(v);
        self.last = v;
    }

    /// This span followed by `next`.
    pub fn then(&mut self, next: &Span) {
        self.min = self.min.min(next.min);
        self.max = self.max.max(next.max);
        self.last = next.last;
    }
}

/// One block's summary.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Block {
    /// The loop tick of its first tick.
    pub first_tick: u64,
    /// Ticks in it.
    pub ticks: u32,
    /// Whether any of them had an alarm raised.
    pub alarm: bool,
    /// `y`, `ŷ`, `r` and `u` (applied), in that order.
    pub spans: [Span; 4],
}

impl Block {
    fn new(first_tick: u64, row: &SampleRow) -> Self {
        Self {
            first_tick,
            ticks: 1,
            alarm: row.alarm,
            spans: [
                Span::new(row.y),
                Span::new(row.y_hat),
                Span::new(row.r),
                Span::new(row.u_v),
            ],
        }
    }

    fn add(&mut self, row: &SampleRow) {
        self.ticks += 1;
        self.alarm |= row.alarm;
        for (s, v) in self
            .spans
            .iter_mut()
            .zip([row.y, row.y_hat, row.r, row.u_v])
        {
            s.add(v);
        }
    }
}

/// The outputs a raw chunk stores (a replay chunk recomputes them).
#[derive(Debug, Default)]
struct RawColumns {
    tick: Vec<u64>,
    t_s: Vec<f64>,
    u_v: Vec<f64>,
    y: Vec<f64>,
    y_hat: Vec<f64>,
    r: Vec<f64>,
    alarm: Vec<bool>,
}

/// The chunk being filled, in memory until it is written.
#[derive(Debug)]
pub struct Open {
    head: ChunkHead,
    started_unix_ms: f64,
    period_s: f64,
    capacity: usize,
    block_ticks: usize,
    /// The checkpoint before the first tick (replay chunks).
    checkpoint: Option<DetectorState>,
    /// The replay that proves each tick taken (replay chunks).
    replay: Option<Detector>,
    raw: Option<RawColumns>,
    u_command: Vec<f64>,
    measured: Vec<f64>,
    missed: Vec<u64>,
    fault_active: Vec<bool>,
    sensor_offset: Vec<f64>,
    sensor_disconnected: Vec<bool>,
    actuator_offset: Vec<f64>,
    actuator_disconnected: Vec<bool>,
    /// [`motorlab_fdd::SequentialAlarms::raised`] per tick.
    sequential: Vec<u64>,
    blocks: Vec<Block>,
}

impl Open {
    fn empty(
        seg: &SegmentInfo,
        first_tick: u64,
        experiment_id: Option<i64>,
        capacity_s: f64,
    ) -> Self {
        let capacity = ticks_per(seg.period_s, capacity_s);
        Self {
            head: ChunkHead {
                segment: seg.id,
                first_tick,
                ticks: 0,
                experiment_id,
            },
            started_unix_ms: seg.started_unix_ms,
            period_s: seg.period_s,
            capacity,
            block_ticks: ticks_per(seg.period_s, BLOCK_S),
            checkpoint: None,
            replay: None,
            raw: None,
            u_command: Vec::with_capacity(capacity),
            measured: Vec::with_capacity(capacity),
            missed: Vec::with_capacity(capacity),
            fault_active: Vec::with_capacity(capacity),
            sensor_offset: Vec::with_capacity(capacity),
            sensor_disconnected: Vec::with_capacity(capacity),
            actuator_offset: Vec::with_capacity(capacity),
            actuator_disconnected: Vec::with_capacity(capacity),
            sequential: Vec::with_capacity(capacity),
            blocks: Vec::new(),
        }
    }

    /// A chunk starting at `s`, of at most [`CHUNK_S`] of loop time. It replays
    /// from `s`'s checkpoint with the segment's design; should even `s` not
    /// reproduce (a design that is not the loop's), the chunk stores its outputs.
    pub fn start(seg: &SegmentInfo, s: &Sample) -> Self {
        Self::start_sized(seg, s, CHUNK_S)
    }

    /// [`Open::start`] with another capacity (the tests' small chunks).
    pub fn start_sized(seg: &SegmentInfo, s: &Sample, capacity_s: f64) -> Self {
        let experiment = s.experiment.map(|id| id as i64);
        let mut open = Self::empty(seg, s.loop_tick, experiment, capacity_s);
        if let Some(design) = &seg.design {
            let mut det = Detector::resume(design, &s.state);
            let out = det.step_with(s.measured_rad_s, s.u_command_v, s.out.truth);
            if out.same_bits(&s.out) {
                open.checkpoint = Some(s.state);
                open.replay = Some(det);
            }
        }
        if open.replay.is_none() {
            open.raw = Some(RawColumns::default());
        }
        open.take(s, &SampleRow::from_sample(s));
        open
    }

    /// A raw chunk of recorded rows (the migration from schema 1): `rows` are
    /// consecutive in loop ticks, of one experiment.
    pub fn from_rows(seg: &SegmentInfo, experiment_id: Option<i64>, rows: &[SampleRow]) -> Self {
        let first = rows.first().map_or(0, |r| r.loop_tick);
        let mut open = Self::empty(seg, first, experiment_id, rows.len() as f64 * seg.period_s);
        let mut raw = RawColumns::default();
        for r in rows {
            raw.tick.push(r.tick);
            raw.t_s.push(r.t_s);
            raw.u_v.push(r.u_v);
            raw.y.push(r.y);
            raw.y_hat.push(r.y_hat);
            raw.r.push(r.r);
            raw.alarm.push(r.alarm);
            open.u_command.push(f64::NAN);
            open.measured.push(f64::NAN);
            open.missed.push(u64::from(r.late));
            open.fault_active.push(r.fault_active);
            open.sensor_offset.push(r.sensor_offset);
            open.sensor_disconnected.push(r.sensor_disconnected);
            open.actuator_offset.push(r.actuator_offset);
            open.actuator_disconnected.push(r.actuator_disconnected);
            open.sequential.push(0);
            open.summarise(r);
            open.head.ticks += 1;
        }
        open.raw = Some(raw);
        open
    }

    /// Takes `s` if it continues this chunk (the next loop tick, the same
    /// experiment, room left, and it reproduces from the chunk's replay); false
    /// when the caller must close this chunk and start the next one with `s`.
    pub fn push(&mut self, s: &Sample) -> bool {
        if self.head.ticks as usize >= self.capacity
            || s.loop_tick != self.head.first_tick + self.head.ticks
            || s.experiment.map(|id| id as i64) != self.head.experiment_id
            || s.missed_before != 0
        {
            return false;
        }
        if let Some(det) = self.replay.as_mut() {
            if !det.state().same_bits(&s.state) {
                return false;
            }
            // A tick that does not reproduce closes the chunk: the replay is not
            // used again, so its advanced state needs no undoing. The sequential
            // detectors' alarms are a column of their own, not replayed.
            let out = det.step_with(s.measured_rad_s, s.u_command_v, s.out.truth);
            let mut want = s.out;
            want.sequential = out.sequential;
            if !out.same_bits(&want) {
                return false;
            }
        }
        self.take(s, &SampleRow::from_sample(s));
        true
    }

    fn take(&mut self, s: &Sample, row: &SampleRow) {
        if let Some(raw) = self.raw.as_mut() {
            raw.tick.push(row.tick);
            raw.t_s.push(row.t_s);
            raw.u_v.push(row.u_v);
            raw.y.push(row.y);
            raw.y_hat.push(row.y_hat);
            raw.r.push(row.r);
            raw.alarm.push(row.alarm);
        }
        self.u_command.push(s.u_command_v);
        self.measured.push(s.measured_rad_s);
        self.missed.push(s.missed_before);
        let t = &s.out.truth;
        self.fault_active.push(t.active);
        self.sensor_offset.push(t.sensor_offset);
        self.sensor_disconnected.push(t.sensor_disconnected);
        self.actuator_offset.push(t.actuator_offset);
        self.actuator_disconnected.push(t.actuator_disconnected);
        self.sequential.push(u64::from(s.out.sequential.raised));
        self.summarise(row);
        self.head.ticks += 1;
    }

    fn summarise(&mut self, row: &SampleRow) {
        let i = self.head.ticks as usize;
        if i % self.block_ticks == 0 {
            self.blocks
                .push(Block::new(self.head.first_tick + i as u64, row));
        } else if let Some(b) = self.blocks.last_mut() {
            b.add(row);
        }
    }

    /// Its row's columns.
    pub fn head(&self) -> ChunkHead {
        self.head
    }

    /// Ticks taken.
    pub(super) fn len(&self) -> usize {
        self.head.ticks as usize
    }

    /// Whether it recomputes its outputs (false: it stores them).
    #[cfg(test)]
    fn replays(&self) -> bool {
        self.replay.is_some()
    }

    /// The chunk as its row: the ticks so far, compressed.
    pub fn encode(&self) -> Encoded {
        let mut body = Vec::with_capacity(64 + self.len() * 4);
        body.push(VERSION);
        body.extend_from_slice(&(self.head.ticks as u32).to_le_bytes());
        match (&self.checkpoint, &self.raw) {
            (Some(c), None) => {
                body.push(MODE_REPLAY);
                body.extend_from_slice(&c.to_bytes());
            }
            _ => body.push(MODE_RAW),
        }
        put_f64s(&mut body, &self.u_command);
        put_f64s(&mut body, &self.measured);
        put_u64s(&mut body, &self.missed);
        put_bools(&mut body, &self.fault_active);
        put_f64s(&mut body, &self.sensor_offset);
        put_bools(&mut body, &self.sensor_disconnected);
        put_f64s(&mut body, &self.actuator_offset);
        put_bools(&mut body, &self.actuator_disconnected);
        put_u64s(&mut body, &self.sequential);
        if let Some(raw) = &self.raw {
            put_u64s(&mut body, &raw.tick);
            put_f64s(&mut body, &raw.t_s);
            put_f64s(&mut body, &raw.u_v);
            put_f64s(&mut body, &raw.y);
            put_f64s(&mut body, &raw.y_hat);
            put_f64s(&mut body, &raw.r);
            put_bools(&mut body, &raw.alarm);
        }
        let mut summary = Vec::with_capacity(self.blocks.len() * 140);
        for b in &self.blocks {
            summary.extend_from_slice(&b.first_tick.to_le_bytes());
            summary.extend_from_slice(&b.ticks.to_le_bytes());
            summary.push(u8::from(b.alarm));
            for s in &b.spans {
                for v in [s.first, s.min, s.max, s.last] {
                    summary.extend_from_slice(&v.to_le_bytes());
                }
            }
        }
        let last = self.head.first_tick + self.head.ticks.saturating_sub(1);
        Encoded {
            head: self.head,
            first_unix_ms: tick_unix_ms(self.started_unix_ms, self.period_s, self.head.first_tick),
            last_unix_ms: tick_unix_ms(self.started_unix_ms, self.period_s, last),
            alarm: self.blocks.iter().any(|b| b.alarm),
            data: compress(&body),
            summary: compress(&summary),
        }
    }
}

/// `len` (u32) and zstd's frame: the decoder allocates exactly once.
fn compress(raw: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(raw.len() / 2 + 16);
    out.extend_from_slice(&(raw.len() as u32).to_le_bytes());
    // Compressing into memory cannot fail for a level in range; should it, the
    // bytes are kept as they are (a frame of its own kind: length u32::MAX).
    match zstd::bulk::compress(raw, ZSTD_LEVEL) {
        Ok(z) => out.extend_from_slice(&z),
        Err(_) => {
            out.clear();
            out.extend_from_slice(&u32::MAX.to_le_bytes());
            out.extend_from_slice(raw);
        }
    }
    out
}

fn decompress(data: &[u8]) -> Result<Vec<u8>, String> {
    let (len, z) = data
        .split_first_chunk::<4>()
        .ok_or_else(|| "shorter than its header".to_string())?;
    let len = u32::from_le_bytes(*len);
    if len == u32::MAX {
        return Ok(z.to_vec());
    }
    zstd::bulk::decompress(z, len as usize).map_err(|e| format!("zstd: {e}"))
}

// ---- column transforms -------------------------------------------------------

const CONST: u8 = 0;
const DICT8: u8 = 1;
const DICT16: u8 = 2;
const XOR: u8 = 3;
const DELTA2: u8 = 4;
const BITS: u8 = 1;
const PLAIN: u8 = 1;

/// The bytes of `words` (little-endian), byte 0 of every word first, then byte 1,
/// …: the high bytes of similar numbers line up as runs zstd takes for nothing.
fn shuffle<const W: usize>(out: &mut Vec<u8>, words: impl Iterator<Item = [u8; W]> + Clone) {
    for byte in 0..W {
        out.extend(words.clone().map(|w| w[byte]));
    }
}

fn unshuffle<const W: usize>(bytes: &[u8], n: usize) -> Vec<[u8; W]> {
    let mut words = vec![[0u8; W]; n];
    for byte in 0..W {
        for (i, w) in words.iter_mut().enumerate() {
            w[byte] = bytes[byte * n + i];
        }
    }
    words
}

fn put_f64s(out: &mut Vec<u8>, v: &[f64]) {
    let bits: Vec<u64> = v.iter().map(|x| x.to_bits()).collect();
    let Some(&first) = bits.first() else {
        out.push(CONST);
        out.extend_from_slice(&0u64.to_le_bytes());
        return;
    };
    if bits.iter().all(|&b| b == first) {
        out.push(CONST);
        out.extend_from_slice(&first.to_le_bytes());
        return;
    }
    // A converter's readings: few distinct values, sorted so that an index moves as
    // the reading does.
    let mut distinct = bits.clone();
    distinct.sort_unstable_by(|a, b| f64::from_bits(*a).total_cmp(&f64::from_bits(*b)));
    distinct.dedup();
    if distinct.len() <= 65_536 && distinct.len() * 8 < bits.len() * 3 {
        let index = |b: &u64| {
            distinct
                .binary_search_by(|d| f64::from_bits(*d).total_cmp(&f64::from_bits(*b)))
                .unwrap_or(0)
        };
        out.push(if distinct.len() <= 256 { DICT8 } else { DICT16 });
        out.extend_from_slice(&(distinct.len() as u32).to_le_bytes());
        shuffle(out, distinct.iter().map(|d| d.to_le_bytes()));
        if distinct.len() <= 256 {
            out.extend(bits.iter().map(|b| index(b) as u8));
        } else {
            shuffle(out, bits.iter().map(|b| (index(b) as u16).to_le_bytes()));
        }
        return;
    }
    let xor: Vec<u64> = std::iter::once(first)
        .chain(bits.windows(2).map(|w| w[1] ^ w[0]))
        .collect();
    let delta2: Vec<u64> = (0..bits.len())
        .map(|i| match i {
            0 => bits[0],
            1 => bits[1].wrapping_sub(bits[0]),
            _ => bits[i]
                .wrapping_sub(bits[i - 1].wrapping_mul(2))
                .wrapping_add(bits[i - 2]),
        })
        .collect();
    let zeros = |w: &[u64]| -> usize {
        w.iter()
            .map(|x| x.to_le_bytes().iter().filter(|b| **b == 0).count())
            .sum()
    };
    let (tag, words) = if zeros(&delta2) > zeros(&xor) {
        (DELTA2, delta2)
    } else {
        (XOR, xor)
    };
    out.push(tag);
    shuffle(out, words.iter().map(|w| w.to_le_bytes()));
}

fn put_u64s(out: &mut Vec<u8>, v: &[u64]) {
    match v.first() {
        Some(&first) if v.iter().all(|&x| x == first) => {
            out.push(CONST);
            out.extend_from_slice(&first.to_le_bytes());
        }
        None => {
            out.push(CONST);
            out.extend_from_slice(&0u64.to_le_bytes());
        }
        Some(_) => {
            out.push(PLAIN);
            shuffle(out, v.iter().map(|x| x.to_le_bytes()));
        }
    }
}

fn put_bools(out: &mut Vec<u8>, v: &[bool]) {
    match v.first() {
        Some(&first) if v.iter().all(|&x| x == first) => {
            out.push(CONST);
            out.push(u8::from(first));
        }
        None => {
            out.push(CONST);
            out.push(0);
        }
        Some(_) => {
            out.push(BITS);
            for c in v.chunks(8) {
                out.push(
                    c.iter()
                        .enumerate()
                        .fold(0u8, |acc, (i, &b)| acc | (u8::from(b) << i)),
                );
            }
        }
    }
}

/// Reads a chunk body's columns in order.
struct Reader<'a> {
    rest: &'a [u8],
    n: usize,
}

impl<'a> Reader<'a> {
    fn bytes(&mut self, k: usize) -> Result<&'a [u8], String> {
        if self.rest.len() < k {
            return Err("a column is cut short".to_string());
        }
        let (a, b) = self.rest.split_at(k);
        self.rest = b;
        Ok(a)
    }

    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.bytes(1)?[0])
    }

    fn u32(&mut self) -> Result<u32, String> {
        let b = self.bytes(4)?;
        Ok(u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
    }

    fn u64(&mut self) -> Result<u64, String> {
        let mut w = [0u8; 8];
        w.copy_from_slice(self.bytes(8)?);
        Ok(u64::from_le_bytes(w))
    }

    fn f64s(&mut self) -> Result<Vec<f64>, String> {
        let n = self.n;
        let tag = self.u8()?;
        let bits: Vec<u64> = match tag {
            CONST => vec![self.u64()?; n],
            DICT8 | DICT16 => {
                let count = self.u32()? as usize;
                if count == 0 || count > 65_536 {
                    return Err(format!("a dictionary of {count} values"));
                }
                let dict: Vec<u64> = unshuffle::<8>(self.bytes(count * 8)?, count)
                    .into_iter()
                    .map(u64::from_le_bytes)
                    .collect();
                let idx: Vec<usize> = if tag == DICT8 {
                    self.bytes(n)?.iter().map(|&i| usize::from(i)).collect()
                } else {
                    unshuffle::<2>(self.bytes(n * 2)?, n)
                        .into_iter()
                        .map(|w| usize::from(u16::from_le_bytes(w)))
                        .collect()
                };
                idx.into_iter()
                    .map(|i| dict.get(i).copied().ok_or("an index past its dictionary"))
                    .collect::<Result<_, _>>()?
            }
            XOR => {
                let words = unshuffle::<8>(self.bytes(n * 8)?, n);
                let mut prev = 0u64;
                words
                    .into_iter()
                    .enumerate()
                    .map(|(i, w)| {
                        let x = u64::from_le_bytes(w);
                        prev = if i == 0 { x } else { prev ^ x };
                        prev
                    })
                    .collect()
            }
            DELTA2 => {
                let words = unshuffle::<8>(self.bytes(n * 8)?, n);
                let mut out: Vec<u64> = Vec::with_capacity(n);
                for (i, w) in words.into_iter().enumerate() {
                    let d = u64::from_le_bytes(w);
                    let v = match i {
                        0 => d,
                        1 => d.wrapping_add(out[0]),
                        _ => d
                            .wrapping_add(out[i - 1].wrapping_mul(2))
                            .wrapping_sub(out[i - 2]),
                    };
                    out.push(v);
                }
                out
            }
            t => return Err(format!("an unknown float column kind {t}")),
        };
        Ok(bits.into_iter().map(f64::from_bits).collect())
    }

    fn u64s(&mut self) -> Result<Vec<u64>, String> {
        let n = self.n;
        match self.u8()? {
            CONST => Ok(vec![self.u64()?; n]),
            PLAIN => Ok(unshuffle::<8>(self.bytes(n * 8)?, n)
                .into_iter()
                .map(u64::from_le_bytes)
                .collect()),
            t => Err(format!("an unknown integer column kind {t}")),
        }
    }

    fn bools(&mut self) -> Result<Vec<bool>, String> {
        let n = self.n;
        match self.u8()? {
            CONST => Ok(vec![self.u8()? != 0; n]),
            BITS => {
                let packed = self.bytes(n.div_ceil(8))?;
                Ok((0..n).map(|i| packed[i / 8] >> (i % 8) & 1 == 1).collect())
            }
            t => Err(format!("an unknown flag column kind {t}")),
        }
    }
}

/// Calls `f` with each tick of a chunk, in order, until it returns false; false
/// if `f` stopped it.
pub fn decode(
    head: &ChunkHead,
    data: &[u8],
    seg: &SegmentInfo,
    mut f: impl FnMut(&TickRow) -> bool,
) -> Result<bool, ChunkError> {
    let fail = |what: String| ChunkError {
        segment: head.segment,
        first_tick: head.first_tick,
        what,
    };
    let body = decompress(data).map_err(fail)?;
    let mut r = Reader { rest: &body, n: 0 };
    let version = r.u8().map_err(fail)?;
    if !(1..=VERSION).contains(&version) {
        return Err(fail(format!(
            "written by codec version {version}, this motorlab reads {VERSION}"
        )));
    }
    let n = r.u32().map_err(fail)? as usize;
    if n as u64 != head.ticks {
        return Err(fail(format!("{n} ticks where its row says {}", head.ticks)));
    }
    r.n = n;
    let mode = r.u8().map_err(fail)?;
    let checkpoint = match mode {
        MODE_REPLAY => Some(
            DetectorState::from_bytes(r.bytes(DetectorState::BYTES).map_err(fail)?)
                .map_err(|e| fail(e.to_string()))?,
        ),
        MODE_RAW => None,
        m => return Err(fail(format!("an unknown mode {m}"))),
    };
    let cols = (|| -> Result<_, String> {
        Ok((
            r.f64s()?,
            r.f64s()?,
            r.u64s()?,
            r.bools()?,
            r.f64s()?,
            r.bools()?,
            r.f64s()?,
            r.bools()?,
        ))
    })()
    .map_err(fail)?;
    let (u_command, measured, missed, active, s_off, s_disc, a_off, a_disc) = cols;
    let sequential = if version >= 2 {
        r.u64s().map_err(fail)?
    } else {
        vec![0; n]
    };
    let row = |i: usize, out: &TickOutput| TickRow {
        unix_ms: tick_unix_ms(
            seg.started_unix_ms,
            seg.period_s,
            head.first_tick + i as u64,
        ),
        segment: head.segment,
        experiment_id: head.experiment_id,
        missed_before: missed[i],
        sample: SampleRow {
            tick: out.tick,
            loop_tick: head.first_tick + i as u64,
            t_s: out.t_s,
            u_v: out.u_applied,
            y: out.y,
            y_hat: out.y_hat,
            r: out.r,
            alarm: out.alarm(),
            late: missed[i] > 0,
            fault_active: out.truth.active,
            sensor_offset: out.truth.sensor_offset,
            sensor_disconnected: out.truth.sensor_disconnected,
            actuator_offset: out.truth.actuator_offset,
            actuator_disconnected: out.truth.actuator_disconnected,
        },
    };
    let truth = |i: usize| FaultTruth {
        active: active[i],
        sensor_offset: s_off[i],
        sensor_disconnected: s_disc[i],
        actuator_offset: a_off[i],
        actuator_disconnected: a_disc[i],
    };
    if let Some(state) = checkpoint {
        let design = seg.design.as_ref().ok_or_else(|| {
            fail("a replayed chunk in a segment without an observer design".to_string())
        })?;
        let mut det = Detector::resume(design, &state);
        for i in 0..n {
            let mut out = det.step_with(measured[i], u_command[i], truth(i));
            out.sequential.raised = sequential[i] as u8;
            if !f(&row(i, &out)) {
                return Ok(false);
            }
        }
        return Ok(true);
    }
    let raw = (|| -> Result<_, String> {
        Ok((
            r.u64s()?,
            r.f64s()?,
            r.f64s()?,
            r.f64s()?,
            r.f64s()?,
            r.f64s()?,
            r.bools()?,
        ))
    })()
    .map_err(fail)?;
    let (tick, t_s, u_v, y, y_hat, res, alarm) = raw;
    for i in 0..n {
        let mut t = row(
            i,
            &TickOutput {
                tick: tick[i],
                t_s: t_s[i],
                y: y[i],
                y_hat: y_hat[i],
                r: res[i],
                u_applied: u_v[i],
                valid: y[i].is_finite(),
                residual_alarm: None,
                invalid_alarm: false,
                residual_event: None,
                invalid_event: None,
                sequential: motorlab_fdd::SequentialAlarms {
                    raised: sequential[i] as u8,
                    ..Default::default()
                },
                truth: truth(i),
            },
        );
        t.sample.alarm = alarm[i];
        if !f(&t) {
            return Ok(false);
        }
    }
    Ok(true)
}

/// A chunk's block summaries.
pub fn blocks(head: &ChunkHead, summary: &[u8]) -> Result<Vec<Block>, ChunkError> {
    let fail = |what: String| ChunkError {
        segment: head.segment,
        first_tick: head.first_tick,
        what,
    };
    let raw = decompress(summary).map_err(fail)?;
    const SIZE: usize = 8 + 4 + 1 + 16 * 8;
    if raw.len() % SIZE != 0 {
        return Err(fail("a summary of a partial block".to_string()));
    }
    Ok(raw
        .chunks_exact(SIZE)
        .map(|b| {
            let u64_ = |i: usize| u64::from_le_bytes(b[i..i + 8].try_into().unwrap_or_default());
            let f = |k: usize| f64::from_bits(u64_(13 + 8 * k));
            let span = |s: usize| Span {
                first: f(4 * s),
                min: f(4 * s + 1),
                max: f(4 * s + 2),
                last: f(4 * s + 3),
            };
            Block {
                first_tick: u64_(0),
                ticks: u32::from_le_bytes(b[8..12].try_into().unwrap_or_default()),
                alarm: b[12] != 0,
                spans: [span(0), span(1), span(2), span(3)],
            }
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use motorlab_fdd::{
        AlarmConfig, Band, FaultInjector, MotorDesign, MotorParams, Pole, PoleSpec, Scenario,
    };

    const TS: f64 = 0.005;

    fn design() -> MotorDesign {
        MotorDesign::new(
            MotorParams::PAPER,
            TS,
            &PoleSpec::S(vec![Pole::Real(-15.0), Pole::Real(-115.0)]),
        )
        .unwrap()
    }

    fn alarm(lower: f64, upper: f64) -> AlarmConfig {
        AlarmConfig {
            band: Band { lower, upper },
            raise_after: 2,
            clear_after: 20,
            arm_after_s: 0.0,
        }
    }

    /// A 16-bit converter over ±10 V, as the simulated card quantizes.
    fn quantize(v: f64) -> f64 {
        let code = ((v + 10.0) / 20.0 * 65535.0).round();
        -10.0 + code * 20.0 / 65535.0
    }

    /// The loop's samples over `ticks`: monitoring, then the paper's sensor-failure
    /// experiment (id 7) from tick 3000, a band change, an observer reset, skipped
    /// periods and NaN readings.
    fn run(ticks: u64) -> Vec<Sample> {
        let d = design();
        let mut det = Detector::new(&d.observer, alarm(-0.05, 0.05));
        let mut w = 0.0_f64;
        let mut noise = 0x2545_f491_4f6c_dd1du64;
        let mut out = Vec::new();
        let mut experiment = None;
        let mut loop_tick = 0u64;
        let mut missed_before = 0;
        for k in 0..ticks {
            match k {
                1000 => det.set_alarm_config(alarm(-0.04, 0.06)),
                1500 => det.reset_observer(),
                2000 => {
                    det.skip(2, 6.0);
                    loop_tick += 2;
                    missed_before = 2;
                }
                3000 => {
                    det.start(FaultInjector::new(
                        &Scenario::SensorFailure.schedule().faults,
                        TS,
                    ))
                    .unwrap();
                    experiment = Some(7);
                }
                5200 => {
                    det.take_faults();
                    experiment = None;
                }
                _ => {}
            }
            w += (4.97 - w) * 0.02;
            noise ^= noise << 13;
            noise ^= noise >> 7;
            noise ^= noise << 17;
            let gauss = ((noise >> 11) as f64 / (1u64 << 53) as f64 - 0.5) * 0.02;
            let measured = if (2500..2503).contains(&k) {
                f64::NAN
            } else {
                quantize(w + gauss)
            };
            let state = det.state();
            let o = det.step(measured, 6.0);
            out.push(Sample {
                loop_tick,
                experiment,
                measured_rad_s: measured,
                u_command_v: 6.0,
                state,
                out: o,
                missed_before,
                latency_ns: 0,
            });
            loop_tick += 1;
            missed_before = 0;
        }
        out
    }

    fn seg(design: Option<ObserverDesign<2, 1>>) -> SegmentInfo {
        SegmentInfo {
            id: 3,
            started_unix_ms: 1_765_000_000_123.25,
            period_s: TS,
            design,
        }
    }

    fn chunks(samples: &[Sample], seg: &SegmentInfo, capacity_s: f64) -> Vec<Open> {
        let mut done = Vec::new();
        let mut open: Option<Open> = None;
        for s in samples {
            if !open.as_mut().is_some_and(|o| o.push(s)) {
                done.extend(open.take());
                open = Some(Open::start_sized(seg, s, capacity_s));
            }
        }
        done.extend(open);
        done
    }

    fn bits(r: &TickRow) -> Vec<u64> {
        let s = &r.sample;
        vec![
            r.unix_ms.to_bits(),
            r.segment as u64,
            r.experiment_id.map_or(u64::MAX, |i| i as u64),
            r.missed_before,
            s.tick,
            s.loop_tick,
            s.t_s.to_bits(),
            s.u_v.to_bits(),
            s.y.to_bits(),
            s.y_hat.to_bits(),
            s.r.to_bits(),
            u64::from(s.alarm),
            u64::from(s.late),
            u64::from(s.fault_active),
            s.sensor_offset.to_bits(),
            u64::from(s.sensor_disconnected),
            s.actuator_offset.to_bits(),
            u64::from(s.actuator_disconnected),
        ]
    }

    fn expected(seg: &SegmentInfo, s: &Sample) -> TickRow {
        TickRow {
            unix_ms: tick_unix_ms(seg.started_unix_ms, seg.period_s, s.loop_tick),
            segment: seg.id,
            experiment_id: s.experiment.map(|i| i as i64),
            missed_before: s.missed_before,
            sample: SampleRow::from_sample(s),
        }
    }

    #[test]
    fn every_tick_decodes_bit_for_bit_and_breaks_start_new_chunks() {
        let samples = run(6000);
        let seg = seg(Some(design().observer));
        let chunks = chunks(&samples, &seg, 10.0);
        // 10 s chunks (2000 ticks) from 0; a band change at 1000, a reset at 1500,
        // a skip at 2000, the experiment from 3000 (its end at 5200): each a break.
        let firsts: Vec<u64> = chunks.iter().map(|c| c.head().first_tick).collect();
        assert_eq!(firsts, vec![0, 1000, 1500, 2002, 3002, 5002, 5202]);
        assert!(
            chunks.iter().all(Open::replays),
            "no chunk had to store outputs"
        );
        let mut decoded = Vec::new();
        for c in &chunks {
            let e = c.encode();
            assert!(
                decode(&e.head, &e.data, &seg, |r| {
                    decoded.push(*r);
                    true
                })
                .unwrap()
            );
        }
        assert_eq!(decoded.len(), samples.len());
        for (d, s) in decoded.iter().zip(&samples) {
            assert_eq!(
                bits(d),
                bits(&expected(&seg, s)),
                "loop tick {}",
                s.loop_tick
            );
        }
    }

    #[test]
    fn a_chunk_that_cannot_replay_stores_its_outputs_and_still_decodes_exactly() {
        let samples = run(3000);
        // No design: nothing can replay.
        let seg = seg(None);
        let chunks = chunks(&samples, &seg, 60.0);
        assert!(chunks.iter().all(|c| !c.replays()));
        let mut n = 0;
        for c in &chunks {
            let e = c.encode();
            decode(&e.head, &e.data, &seg, |r| {
                let s = &samples[n];
                assert_eq!(
                    bits(r),
                    bits(&expected(&seg, s)),
                    "loop tick {}",
                    s.loop_tick
                );
                n += 1;
                true
            })
            .unwrap();
        }
        assert_eq!(n, samples.len());
    }

    #[test]
    fn block_summaries_are_the_first_min_max_and_last_of_their_ticks() {
        let samples = run(3000);
        let seg = seg(Some(design().observer));
        for c in chunks(&samples, &seg, 60.0) {
            let e = c.encode();
            let blocks = blocks(&e.head, &e.summary).unwrap();
            assert_eq!(
                blocks.iter().map(|b| u64::from(b.ticks)).sum::<u64>(),
                e.head.ticks
            );
            for b in blocks {
                let rows: Vec<SampleRow> = samples
                    .iter()
                    .filter(|s| {
                        (b.first_tick..b.first_tick + u64::from(b.ticks)).contains(&s.loop_tick)
                    })
                    .map(SampleRow::from_sample)
                    .collect();
                assert_eq!(rows.len(), b.ticks as usize);
                let ys: Vec<f64> = rows.iter().map(|r| r.y).collect();
                let min = ys.iter().copied().fold(f64::NAN, f64::min);
                let max = ys.iter().copied().fold(f64::NAN, f64::max);
                assert_eq!(b.spans[0].first.to_bits(), ys[0].to_bits());
                assert_eq!(b.spans[0].last.to_bits(), ys[ys.len() - 1].to_bits());
                assert_eq!(b.spans[0].min.to_bits(), min.to_bits());
                assert_eq!(b.spans[0].max.to_bits(), max.to_bits());
                assert_eq!(b.alarm, rows.iter().any(|r| r.alarm));
            }
        }
    }

    #[test]
    fn a_damaged_chunk_is_an_error_naming_it() {
        let samples = run(500);
        let seg = seg(Some(design().observer));
        let e = chunks(&samples, &seg, 60.0)[0].encode();
        for cut in [0, 3, 10, e.data.len() / 2] {
            let err = decode(&e.head, &e.data[..cut], &seg, |_| true).unwrap_err();
            assert!(err.to_string().starts_with("chunk 3/0: "), "{err}");
        }
        let mut head = e.head;
        head.ticks += 1;
        assert!(
            decode(&head, &e.data, &seg, |_| true).is_err(),
            "a row that lies about its count"
        );
    }

    #[test]
    fn scratch_size() {
        let samples = run(60_000);
        let seg = seg(Some(design().observer));
        let t = std::time::Instant::now();
        let cs = chunks(&samples[6000..], &seg, 60.0);
        let enc: Vec<Encoded> = cs.iter().map(|c| c.encode()).collect();
        let el = t.elapsed();
        let bytes: usize = enc.iter().map(|e| e.data.len() + e.summary.len()).sum();
        let sum: usize = enc.iter().map(|e| e.summary.len()).sum();
        eprintln!(
            "chunks {} bytes/sample {:.3} (summary {:.3}) in {:?}",
            enc.len(),
            bytes as f64 / 54000.0,
            sum as f64 / 54000.0,
            el
        );
    }

    #[test]
    fn float_columns_take_their_smallest_form_and_read_back() {
        let n = 1000;
        let cases: Vec<Vec<f64>> = vec![
            vec![6.0; n],
            (0..n)
                .map(|i| quantize(5.0 + ((i * 37 % 101) as f64 - 50.0) * 1e-4))
                .collect(),
            (0..n).map(|i| i as f64 * 0.005 * 0.01).collect(),
            (0..n).map(|i| (i as f64).sin()).collect(),
            (0..n)
                .map(|i| if i % 3 == 0 { f64::NAN } else { -0.0 })
                .collect(),
        ];
        let mut sizes = Vec::new();
        for v in &cases {
            let mut out = Vec::new();
            put_f64s(&mut out, v);
            sizes.push((out[0], out.len()));
            let back = Reader { rest: &out, n }.f64s().unwrap();
            assert!(v.iter().zip(&back).all(|(a, b)| a.to_bits() == b.to_bits()));
        }
        assert_eq!(sizes[0], (CONST, 9));
        assert_eq!(sizes[1].0, DICT8, "a converter's readings");
        assert_eq!(sizes[2].0, DELTA2, "a ramp");
        assert_eq!(sizes[3].0, XOR);
        assert_eq!(sizes[4].0, DICT8, "two values");
    }
}
