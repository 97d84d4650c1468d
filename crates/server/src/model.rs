//! The records the daemon keeps: experiments and their per-tick samples, as the
//! store writes them and the API returns them, and the daemon's mode.

use serde::{Deserialize, Serialize};

/// What the daemon is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// The loop runs at 0 V, watching.
    Idle,
    /// The loop applies the monitoring voltage and watches the residual.
    Monitoring,
    /// An experiment runs (or its motor is coming to rest).
    Experiment,
    /// The loop has stopped (a fault, or shutdown); the output is at 0 V until the
    /// loop is re-armed (`POST /api/loop/start`).
    Stopped,
}

/// The experiment in progress, as the status answers show it (REST's
/// `/api/status` and the bus's `status`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CurrentExperiment {
    /// Its id.
    pub id: i64,
    /// `running`, or `resting` while the motor comes to rest before it.
    pub phase: &'static str,
}

/// Where an experiment is in its life.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ExperimentState {
    /// Waiting for the ones before it.
    Queued,
    /// Bringing the motor to rest, or running its schedule.
    Running,
    /// Ran to its end.
    Finished,
    /// Stopped by a request (or by the daemon shutting down).
    Stopped,
    /// Could not run or was cut short by a fault (card error, deadman, …).
    Failed,
    /// The daemon died while it was running (found so at the next start); the
    /// samples recorded until then are kept.
    Interrupted,
    /// It never ran: the daemon stopped (SIGTERM, or died) while it was queued.
    #[serde(rename = "not_run")]
    NotRun,
}

impl ExperimentState {
    /// The spelling in the API and the database.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Queued => "queued",
            Self::Running => "running",
            Self::Finished => "finished",
            Self::Stopped => "stopped",
            Self::Failed => "failed",
            Self::Interrupted => "interrupted",
            Self::NotRun => "not_run",
        }
    }

    /// The state spelled `s`.
    pub fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "queued" => Self::Queued,
            "running" => Self::Running,
            "finished" => Self::Finished,
            "stopped" => Self::Stopped,
            "failed" => Self::Failed,
            "interrupted" => Self::Interrupted,
            "not_run" => Self::NotRun,
            _ => return None,
        })
    }

    /// Whether the experiment can change state any more.
    pub fn is_final(self) -> bool {
        !matches!(self, Self::Queued | Self::Running)
    }
}

/// One tick of an experiment as recorded.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SampleRow {
    /// Tick from the experiment's start (`t_s = tick · Ts`).
    pub tick: u64,
    /// The loop's own tick (since the daemon started).
    pub loop_tick: u64,
    /// Seconds since the experiment's start.
    pub t_s: f64,
    /// The voltage written to the card, actuator fault included (V).
    pub u_v: f64,
    /// The measurement the observer saw, sensor fault included (rad/s); NaN when
    /// invalid.
    pub y: f64,
    /// The observer's estimate (rad/s).
    pub y_hat: f64,
    /// The residual (rad/s); NaN when the measurement was invalid.
    pub r: f64,
    /// Whether any alarm was raised after this tick.
    pub alarm: bool,
    /// Whether the loop missed sample instants just before this tick.
    pub late: bool,
    /// Some fault window was open.
    pub fault_active: bool,
    /// The injected sensor offset (rad/s).
    pub sensor_offset: f64,
    /// The injected sensor disconnection.
    pub sensor_disconnected: bool,
    /// The injected actuator offset (V).
    pub actuator_offset: f64,
    /// The injected actuator disconnection.
    pub actuator_disconnected: bool,
}

impl SampleRow {
    /// The record of one loop sample.
    pub fn from_sample(s: &motorlab_rt::Sample) -> Self {
        let o = &s.out;
        Self {
            tick: o.tick,
            loop_tick: s.loop_tick,
            t_s: o.t_s,
            u_v: o.u_applied,
            y: o.y,
            y_hat: o.y_hat,
            r: o.r,
            alarm: o.alarm(),
            late: s.late(),
            fault_active: o.truth.active,
            sensor_offset: o.truth.sensor_offset,
            sensor_disconnected: o.truth.sensor_disconnected,
            actuator_offset: o.truth.actuator_offset,
            actuator_disconnected: o.truth.actuator_disconnected,
        }
    }

    /// The CSV header matching [`SampleRow::write_csv`].
    pub const CSV_HEADER: &'static str = "tick,loop_tick,t_s,u_v,y,y_hat,r,alarm,late,fault_active,sensor_offset,sensor_disconnected,actuator_offset,actuator_disconnected";

    /// Appends one CSV line (with its newline). NaN is written as `NaN`.
    pub fn write_csv(&self, out: &mut String) {
        use std::fmt::Write as _;
        let b = |v: bool| u8::from(v);
        let _ = writeln!(
            out,
            "{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            self.tick,
            self.loop_tick,
            self.t_s,
            self.u_v,
            self.y,
            self.y_hat,
            self.r,
            b(self.alarm),
            b(self.late),
            b(self.fault_active),
            self.sensor_offset,
            b(self.sensor_disconnected),
            self.actuator_offset,
            b(self.actuator_disconnected)
        );
    }
}

/// One recorded loop tick, monitoring or experiment, as a range download returns it
/// (`GET /api/samples`).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TickRow {
    /// The tick's nominal instant: its loop's start plus `loop_tick` periods (ms since
    /// the Unix epoch; simulated time for an accelerated loop).
    pub unix_ms: f64,
    /// The run of the loop it belongs to (a daemon start or a re-arm).
    pub segment: i64,
    /// The experiment it belongs to; None in monitoring.
    pub experiment_id: Option<i64>,
    /// Periods the loop missed just before this tick.
    pub missed_before: u64,
    /// The tick's values (`tick` and `t_s` count from the detector's last restart).
    #[serde(flatten)]
    pub sample: SampleRow,
}

impl TickRow {
    /// The CSV header matching [`TickRow::write_csv`].
    pub const CSV_HEADER: &'static str = "unix_ms,loop_tick,segment,experiment_id,tick,t_s,u_v,y,y_hat,r,alarm,late,missed_before,fault_active,sensor_offset,sensor_disconnected,actuator_offset,actuator_disconnected";

    /// Appends one CSV line (with its newline): NaN as `NaN`, no experiment as an
    /// empty field.
    pub fn write_csv(&self, out: &mut String) {
        use std::fmt::Write as _;
        let b = |v: bool| u8::from(v);
        let s = &self.sample;
        let _ = write!(out, "{},{},{},", self.unix_ms, s.loop_tick, self.segment);
        if let Some(id) = self.experiment_id {
            let _ = write!(out, "{id}");
        }
        let _ = writeln!(
            out,
            ",{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            s.tick,
            s.t_s,
            s.u_v,
            s.y,
            s.y_hat,
            s.r,
            b(s.alarm),
            b(s.late),
            self.missed_before,
            b(s.fault_active),
            s.sensor_offset,
            b(s.sensor_disconnected),
            s.actuator_offset,
            b(s.actuator_disconnected)
        );
    }
}

/// An experiment as stored.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ExperimentRow {
    /// Its identifier.
    pub id: i64,
    /// The name given when it was submitted.
    pub name: Option<String>,
    /// Its state.
    pub state: ExperimentState,
    /// The schedule (the JSON of `motorlab simulate --schedule`).
    pub schedule: serde_json::Value,
    /// When it was submitted (ms since the Unix epoch).
    pub created_ms: i64,
    /// When its schedule started (t = 0), if it did.
    pub started_ms: Option<i64>,
    /// When it ended, if it did.
    pub ended_ms: Option<i64>,
    /// Why it failed, stopped or was interrupted, in words.
    pub message: Option<String>,
    /// Its scoring (the fields of `simulate --json`), once it ran.
    pub score: Option<serde_json::Value>,
    /// Samples recorded.
    pub samples: u64,
}
