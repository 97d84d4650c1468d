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

/// Checks the bounds of a `--nats-ws` run: as [`validate`], but no slow clients,
/// and `--clients 0` is a run that only samples the `--pid`s (the baseline a run
/// with viewers is compared with). `subject` is one NATS subject or pattern.
pub fn validate_nats(
    url: &str,
    clients: u32,
    subject: &str,
    seconds: f64,
    connect_timeout_s: f64,
) -> Result<(), String> {
    if clients > MAX_CLIENTS {
        return Err(format!("--clients {clients}: must be 0 to {MAX_CLIENTS}"));
    }
    // One client for the checks that do not depend on the count.
    validate(url, 1, 0, seconds, connect_timeout_s)?;
    if subject.is_empty()
        || subject.split('.').any(str::is_empty)
        || subject.chars().any(|c| c.is_whitespace() || c.is_control())
    {
        return Err(format!(
            "--subject {subject:?}: must be a NATS subject, tokens separated by '.', without spaces"
        ));
    }
    Ok(())
}
