//! The JSON the command line and the daemon share.
//!
//! Key decision: one function each, so they cannot drift: the design (`motorlab
//! model --json`, and every experiment's provenance), the alarm settings
//! (`/api/residual`, provenance), and the scoring of a run (`motorlab simulate
//! --json`, an experiment's `score`).

use motorlab_fdd::{AlarmConfig, AlarmEpisode, Complex, MotorDesign, Schedule, Score};
use nalgebra::{Dim, Matrix, RawStorage};
use serde_json::{Value, json};

/// A matrix as an array of rows.
pub fn rows<R: Dim, C: Dim, S: RawStorage<f64, R, C>>(m: &Matrix<f64, R, C, S>) -> Vec<Vec<f64>> {
    (0..m.nrows())
        .map(|i| (0..m.ncols()).map(|j| m[(i, j)]).collect())
        .collect()
}

/// A complex number as `[re, im]`.
pub fn pair(c: &Complex<f64>) -> [f64; 2] {
    [c.re, c.im]
}

/// The design as the JSON object of `motorlab model --json`.
pub fn design_json(d: &MotorDesign) -> Value {
    let m = d.discrete();
    json!({
        "period_s": d.period_s(),
        "motor": d.params,
        "A": rows(&d.continuous.A),
        "B": rows(&d.continuous.B),
        "C": rows(&d.continuous.C),
        "Ad": rows(&m.Ad),
        "Bd": rows(&m.Bd),
        "L": rows(&d.observer.gain),
        "plant_poles_s": d.plant_poles_s().iter().map(pair).collect::<Vec<_>>(),
        "observer_poles_z": d.observer.poles_z.iter().map(pair).collect::<Vec<_>>(),
        "observer_poles_s": d.observer_poles_s().iter().map(pair).collect::<Vec<_>>(),
        "sensor_bias_gain": d.sensor_bias_gain(),
    })
}

/// The alarm settings: band and counts.
pub fn alarm_json(a: &AlarmConfig) -> Value {
    json!({
        "lower": a.band.lower,
        "upper": a.band.upper,
        "raise_after": a.raise_after,
        "clear_after": a.clear_after,
        "arm_after_s": a.arm_after_s,
    })
}

/// One alarm episode: start and end in seconds, the side, the kind, the tick that
/// raised it (the tick of its first flagged sample, so a client finds the episode
/// by it instead of rounding a time), and its detector: `band` or `validity` for
/// the paper's own alarms, else the name of its `[[detectors]]` entry in `names`.
pub fn episode_json(e: &AlarmEpisode, period_s: f64, names: &[String]) -> Value {
    let detector = match (e.detector, e.kind) {
        (Some(i), _) => names.get(usize::from(i)).map_or("unknown", String::as_str),
        (None, motorlab_fdd::AlarmKind::Residual) => "band",
        (None, motorlab_fdd::AlarmKind::MeasurementInvalid) => "validity",
    };
    json!({
        "start_tick": e.start_tick,
        "start_s": e.start_tick as f64 * period_s,
        "end_s": e.end_tick.map(|t| t as f64 * period_s),
        "side": e.side.map(|s| s.as_str()),
        "kind": e.kind,
        "detector": detector,
    })
}

/// Each `[[detectors]]` entry's scoring of a run, by name (`names` in list
/// order): its alarms with the measurement-invalid ones (either tells the operator
/// that something is wrong), the detection of each fault and its false alarms, as
/// [`scoring_json`] gives the band's.
pub fn detectors_json(
    period_s: f64,
    schedule: &Schedule,
    log: &motorlab_fdd::EpisodeLog,
    names: &[String],
    settle_s: f64,
) -> Value {
    let mut out = serde_json::Map::new();
    for (i, name) in names.iter().enumerate() {
        let episodes = log.episodes_of(Some(i as u8));
        let score = motorlab_fdd::score(schedule, period_s, &episodes, settle_s);
        let alarms: Vec<Value> = episodes
            .iter()
            .map(|e| episode_json(e, period_s, names))
            .collect();
        out.insert(
            name.clone(),
            json!({
                "alarms": alarms,
                "faults": score.faults,
                "false_alarms": score.false_alarms,
                "false_alarm_starts_s": score.false_alarm_starts_s,
            }),
        );
    }
    Value::Object(out)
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
        "alarms": episodes.iter().map(|e| episode_json(e, period_s, &[])).collect::<Vec<_>>(),
        "faults": score.faults,
        "false_alarms": score.false_alarms,
        "false_alarm_starts_s": score.false_alarm_starts_s,
    })
}
