//! The run's bounds: how many clients, for how long.
//!
//! Key decision: refused, not clamped, so a run measures what was asked for.

/// Most clients one run may open.
pub const MAX_CLIENTS: u32 = 10_000;
/// Longest run, in seconds.
pub const MAX_SECONDS: f64 = 3600.0;
/// File descriptors the tool needs besides one per client (stdio, the runtime, /proc
/// reads, the resolver).
pub const SPARE_FDS: u64 = 64;

/// Checks the run's bounds; the error is the message printed after
/// `motorlab-wsload: error: `.
pub fn validate(
    url: &str,
    clients: u32,
    slow: u32,
    seconds: f64,
    connect_timeout_s: f64,
) -> Result<(), String> {
    if !(url.starts_with("ws://")) {
        if url.starts_with("wss://") {
            return Err(format!(
                "{url}: wss:// is not supported (this tool speaks plain ws://)"
            ));
        }
        return Err(format!("{url}: the URL must start with ws://"));
    }
    if clients == 0 || clients > MAX_CLIENTS {
        return Err(format!("--clients {clients}: must be 1 to {MAX_CLIENTS}"));
    }
    if slow > clients {
        return Err(format!(
            "--slow {slow}: must be at most --clients ({clients})"
        ));
    }
    if !(seconds > 0.0 && seconds <= MAX_SECONDS) {
        return Err(format!(
            "--seconds {seconds}: must be more than 0 and at most {MAX_SECONDS}"
        ));
    }
    if !(connect_timeout_s > 0.0 && connect_timeout_s <= 60.0) {
        return Err(format!(
            "--connect-timeout {connect_timeout_s}: must be more than 0 and at most 60"
        ));
    }
    Ok(())
}
