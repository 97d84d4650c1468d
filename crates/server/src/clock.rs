//! Wall-clock time, as the daemon records and sends it: milliseconds since the Unix
//! epoch.
//!
//! The key decision: one reading of the system clock for every record (rows,
//! webhook bodies, frames), so that what the database, a receiver and a WebSocket
//! client see of one moment agrees. Whole milliseconds (`i64`) for what is stored;
//! fractional ones (`f64`) for the frames, whose samples are 5 ms apart. A clock set
//! before 1970 reads 0, never an error: a record keeps its order by its ids and
//! ticks, not by this.

use std::time::{SystemTime, UNIX_EPOCH};

/// Milliseconds since the Unix epoch, now (0 if the clock is before it).
pub fn now_ms() -> i64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0, |d| i64::try_from(d.as_millis()).unwrap_or(i64::MAX))
}

/// Milliseconds since the Unix epoch, now, with their fraction (0.0 if the clock
/// is before it).
pub fn now_ms_f64() -> f64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map_or(0.0, |d| d.as_secs_f64() * 1000.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn both_readings_agree() {
        let whole = now_ms();
        let fine = now_ms_f64();
        // 2020-01-01 or later, and the two within a second of each other.
        assert!(whole > 1_577_836_800_000, "{whole}");
        assert!((fine - whole as f64).abs() < 1000.0, "{fine} vs {whole}");
    }
}
