//! The scoring of one run as JSON: the object `motorlab simulate --json` prints, and
//! the `score` of an experiment in the API — one function, so the two cannot drift.

use motorlab_fdd::{AlarmEpisode, Schedule, Score};
use serde_json::{Value, json};

/// One alarm episode: start and end in seconds, the side, the kind.
pub fn episode_json(e: &AlarmEpisode, period_s: f64) -> Value {
    json!({
        "start_s": e.start_tick as f64 * period_s,
        "end_s": e.end_tick.map(|t| t as f64 * period_s),
        "side": e.side.map(|s| s.as_str()),
        "kind": e.kind,
    })
}

/// `period_s, ticks, voltage_v, schedule, alarms, faults, false_alarms,
/// false_alarm_starts_s` of a run.
pub fn scoring_json(
    period_s: f64,
    ticks: u64,
    voltage_v: f64,
    schedule: &Schedule,
    episodes: &[AlarmEpisode],
    score: &Score,
) -> Value {
    json!({
        "period_s": period_s,
        "ticks": ticks,
        "voltage_v": voltage_v,
        "schedule": schedule,
        "alarms": episodes.iter().map(|e| episode_json(e, period_s)).collect::<Vec<_>>(),
        "faults": score.faults,
        "false_alarms": score.false_alarms,
        "false_alarm_starts_s": score.false_alarm_starts_s,
    })
}
