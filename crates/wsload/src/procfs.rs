//! The daemon's CPU and memory from `/proc`.
//!
//! Key decision: pure parsers of the `/proc` text, fed by the caller, so every
//! figure is unit-tested on fixed text.

use serde::Serialize;

/// CPU time of a process from `/proc/PID/stat`, in clock ticks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProcCpu {
    /// User time (field 14).
    pub utime: u64,
    /// System time (field 15).
    pub stime: u64,
}

impl ProcCpu {
    /// `utime + stime`.
    pub fn total(&self) -> u64 {
        self.utime + self.stime
    }
}

/// Parses `/proc/PID/stat`: `utime` and `stime` (fields 14 and 15, clock ticks). The
/// command name (field 2) is in parentheses and may hold spaces and parentheses, so
/// the fields are counted from the last `)`.
pub fn parse_proc_stat(s: &str) -> Option<ProcCpu> {
    let rest = &s[s.rfind(')')? + 1..];
    // After ")": field 3 (state) is index 0, so field n is index n - 3.
    let mut it = rest.split_ascii_whitespace().skip(14 - 3);
    let utime = it.next()?.parse().ok()?;
    let stime = it.next()?.parse().ok()?;
    Some(ProcCpu { utime, stime })
}

/// Parses `VmRSS` from `/proc/PID/status`, in KiB (`None` if absent, as for kernel
/// threads).
pub fn parse_vm_rss_kib(s: &str) -> Option<u64> {
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    let mut it = line["VmRSS:".len()..].split_ascii_whitespace();
    let v = it.next()?.parse().ok()?;
    match it.next() {
        Some("kB") | None => Some(v),
        Some(_) => None,
    }
}

/// Parses the soft limit of open files from `/proc/self/limits` (`u64::MAX` when
/// unlimited).
pub fn parse_max_open_files(s: &str) -> Option<u64> {
    let line = s.lines().find(|l| l.starts_with("Max open files"))?;
    let soft = line["Max open files".len()..]
        .split_ascii_whitespace()
        .next()?;
    if soft == "unlimited" {
        Some(u64::MAX)
    } else {
        soft.parse().ok()
    }
}

/// Parses the output of `getconf CLK_TCK` (clock ticks per second, > 0).
pub fn parse_clk_tck(s: &str) -> Option<u64> {
    s.trim().parse().ok().filter(|&v| v > 0)
}

/// Accumulates the daemon's samples (every 500 ms in the tool): CPU time and RSS.
#[derive(Debug, Clone, PartialEq)]
pub struct ProcSampler {
    pid: u32,
    clk_tck: u64,
    first: Option<(f64, u64)>,
    last: Option<(f64, u64)>,
    samples: u64,
    peak_cpu_percent: Option<f64>,
    rss_first_kib: Option<u64>,
    rss_peak_kib: Option<u64>,
    rss_last_kib: Option<u64>,
    exited: bool,
}

impl ProcSampler {
    /// A sampler of process `pid` whose CPU times are in `clk_tck` ticks per second.
    pub fn new(pid: u32, clk_tck: u64) -> Self {
        Self {
            pid,
            clk_tck: clk_tck.max(1),
            first: None,
            last: None,
            samples: 0,
            peak_cpu_percent: None,
            rss_first_kib: None,
            rss_peak_kib: None,
            rss_last_kib: None,
            exited: false,
        }
    }

    /// One sample at `t_s` seconds into the run: `utime + stime` in ticks and VmRSS.
    pub fn add(&mut self, t_s: f64, cpu_ticks: u64, rss_kib: Option<u64>) {
        if let Some((t0, c0)) = self.last {
            let dt = t_s - t0;
            if dt > 0.0 {
                let p = self.cpu_percent(cpu_ticks.saturating_sub(c0), dt);
                self.peak_cpu_percent = Some(self.peak_cpu_percent.map_or(p, |q| q.max(p)));
            }
        }
        if self.first.is_none() {
            self.first = Some((t_s, cpu_ticks));
        }
        self.last = Some((t_s, cpu_ticks));
        self.samples += 1;
        if let Some(r) = rss_kib {
            self.rss_first_kib.get_or_insert(r);
            self.rss_peak_kib = Some(self.rss_peak_kib.map_or(r, |p| p.max(r)));
            self.rss_last_kib = Some(r);
        }
    }

    /// The process could no longer be read (it exited): sampling stopped.
    pub fn mark_exited(&mut self) {
        self.exited = true;
    }

    fn cpu_percent(&self, ticks: u64, dt_s: f64) -> f64 {
        ticks as f64 / self.clk_tck as f64 / dt_s * 100.0
    }

    /// The figures reported.
    pub fn summary(&self) -> DaemonSummary {
        let cpu_percent_avg = match (self.first, self.last) {
            (Some((t0, c0)), Some((t1, c1))) if t1 > t0 => {
                Some(self.cpu_percent(c1.saturating_sub(c0), t1 - t0))
            }
            _ => None,
        };
        let mib = |k: Option<u64>| k.map(|k| k as f64 / 1024.0);
        DaemonSummary {
            pid: self.pid,
            clk_tck: self.clk_tck,
            samples: self.samples,
            sampled_s: match (self.first, self.last) {
                (Some((t0, _)), Some((t1, _))) => t1 - t0,
                _ => 0.0,
            },
            cpu_percent_avg,
            cpu_percent_peak: self.peak_cpu_percent,
            rss_start_mib: mib(self.rss_first_kib),
            rss_peak_mib: mib(self.rss_peak_kib),
            rss_final_mib: mib(self.rss_last_kib),
            exited: self.exited,
        }
    }
}

/// The daemon's CPU and memory over the run (`--pid`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct DaemonSummary {
    /// The process sampled.
    pub pid: u32,
    /// Clock ticks per second used to convert `/proc/PID/stat` times.
    pub clk_tck: u64,
    /// Samples taken (every 500 ms, plus one at the end).
    pub samples: u64,
    /// Seconds between the first and the last sample.
    pub sampled_s: f64,
    /// CPU time (user + system) over wall time between the first and the last sample,
    /// in percent of one core (200 = two cores busy). Resolution: one tick.
    pub cpu_percent_avg: Option<f64>,
    /// Highest CPU percent over one sampling interval (~500 ms).
    pub cpu_percent_peak: Option<f64>,
    /// VmRSS at the first sample, MiB.
    pub rss_start_mib: Option<f64>,
    /// Highest VmRSS sampled, MiB.
    pub rss_peak_mib: Option<f64>,
    /// VmRSS at the last sample, MiB.
    pub rss_final_mib: Option<f64>,
    /// The process disappeared during the run (figures stop there).
    pub exited: bool,
}
