//! `[nats]`: the lab bus. The bench's events, status and samples go to a NATS
//! server (with JetStream) under `<subject_prefix>.<bench>.`; absent, there is no
//! bus and nothing else changes.
//!
//! Key decision: the names a lab shares are checked here, at load: the bench is one
//! subject token and one key-value key, the prefix one token that also names the
//! stream (`<prefix>_events`) and the bucket (`<prefix>_benches`). A name that NATS
//! would take apart (a `.`, a space, a wildcard) is refused with the key that holds
//! it, so the daemon never publishes to a subject the lab's stream does not take.
//! Whether the server is there, or takes the credentials, can only be known when it
//! answers: that is reported by the running daemon (`/api/status`), never a reason
//! not to start.

use serde::{Deserialize, Serialize};

use crate::redact;

/// `[nats]`: the lab bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NatsSection {
    /// The server: `nats://HOST[:PORT]` or `tls://HOST[:PORT]` (port 4222 when left
    /// out). One server of a cluster is enough: the client learns the others.
    #[serde(serialize_with = "redact::serialize_url")]
    pub url: String,
    /// This bench's name on the bus: letters, digits, `-` and `_`.
    pub bench: String,
    /// The first token of every subject, and the stream's and bucket's prefix
    /// (default `motorlab`).
    #[serde(default = "default_prefix")]
    pub subject_prefix: String,
    /// User name (with `password`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub user: Option<String>,
    /// Password (with `user`; `MOTORLAB_NATS_PASSWORD` takes its place, see
    /// [`crate::environment`]). Never shown.
    #[serde(default, skip_serializing)]
    pub password: Option<String>,
    /// Token, instead of a user and password (`MOTORLAB_NATS_TOKEN` takes its
    /// place). Never shown.
    #[serde(default, skip_serializing)]
    pub token: Option<String>,
    /// What of the samples goes to `<prefix>.<bench>.samples` (default decimated).
    #[serde(default)]
    pub samples: SamplesSetting,
    /// Seconds between status messages, the lab view's heartbeat (default 2).
    #[serde(default = "default_status_interval_s")]
    pub status_interval_s: f64,
    /// The events stream's age limit, in hours (default 720, 30 days). Used when
    /// this daemon creates the stream; an existing stream keeps its own.
    #[serde(default = "default_stream_max_age_h")]
    pub stream_max_age_h: f64,
    /// The events stream's size limit, in bytes (default 1 GiB); as
    /// `stream_max_age_h`.
    #[serde(default = "default_stream_max_bytes")]
    pub stream_max_bytes: u64,
    /// How long the stream remembers an event's id to drop a resend (default 3600
    /// s): a resend after a reconnect, or after a restart within it, is stored
    /// once. As `stream_max_age_h`.
    #[serde(default = "default_duplicate_window_s")]
    pub duplicate_window_s: f64,
    /// Take experiment commands on `<prefix>.<bench>.cmd.experiment` (default
    /// false): each must carry the daemon's `[server] token` as REST does.
    #[serde(default)]
    pub commands: bool,
}

/// `[nats] samples`: what of the samples goes to the bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplesSetting {
    /// None.
    Off,
    /// [`DECIMATED_HZ`] column batches of each interval's first, min and max.
    #[default]
    Decimated,
    /// Every tick, the WebSocket's own frames.
    Full,
}

/// The rate of `samples = "decimated"`: buckets per second, each its min and max.
pub const DECIMATED_HZ: f64 = 20.0;

/// The default `[nats] subject_prefix`.
pub const DEFAULT_SUBJECT_PREFIX: &str = "motorlab";

fn default_prefix() -> String {
    DEFAULT_SUBJECT_PREFIX.to_string()
}

fn default_status_interval_s() -> f64 {
    2.0
}

fn default_stream_max_age_h() -> f64 {
    720.0
}

fn default_stream_max_bytes() -> u64 {
    1 << 30
}

fn default_duplicate_window_s() -> f64 {
    3600.0
}

/// The kinds of subject under `<prefix>.<bench>.`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Subject {
    /// Samples, core NATS.
    Samples,
    /// Alarm events, JetStream.
    Alarm,
    /// Experiment events, JetStream.
    Experiment,
    /// The heartbeat, core NATS (and the bucket).
    Status,
    /// Experiment commands, core NATS request/reply (`commands = true`).
    CmdExperiment,
}

impl Subject {
    /// What follows `<prefix>.<bench>.`.
    pub fn token(self) -> &'static str {
        match self {
            Subject::Samples => "samples",
            Subject::Alarm => "alarm",
            Subject::Experiment => "experiment",
            Subject::Status => "status",
            Subject::CmdExperiment => "cmd.experiment",
        }
    }
}

impl NatsSection {
    /// `<prefix>.<bench>.<kind>`.
    pub fn subject(&self, kind: Subject) -> String {
        format!("{}.{}.{}", self.subject_prefix, self.bench, kind.token())
    }

    /// The events stream: `<prefix>_events`.
    pub fn stream(&self) -> String {
        format!("{}_events", self.subject_prefix)
    }

    /// The subjects the events stream takes, every bench's: `<prefix>.*.alarm`,
    /// `<prefix>.*.experiment`.
    pub fn stream_subjects(&self) -> Vec<String> {
        [Subject::Alarm, Subject::Experiment]
            .map(|k| format!("{}.*.{}", self.subject_prefix, k.token()))
            .to_vec()
    }

    /// The key-value bucket of the benches' state: `<prefix>_benches`.
    pub fn bucket(&self) -> String {
        format!("{}_benches", self.subject_prefix)
    }
}

/// [`is_name`]'s rule as a regular expression (for the schemas that document it).
pub const NAME_PATTERN: &str = "^[A-Za-z0-9_-]+$";

/// The shortest and longest `status_interval_s` (s).
pub const STATUS_INTERVAL_S: (f64, f64) = (0.1, 60.0);

/// Whether `name` is one NATS subject token that is also a stream, bucket and key
/// name: `[A-Za-z0-9_-]+` ([`NAME_PATTERN`]).
pub fn is_name(name: &str) -> bool {
    !name.is_empty()
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
}

/// Checks `[nats]`, the environment's secrets already in place (`has_token`: the
/// daemon has a `[server] token`); the message names the key and the value.
pub(crate) fn validate(n: &NatsSection, has_token: bool) -> Result<(), String> {
    if n.commands && !has_token {
        return Err(
            "nats.commands = true: commands must carry a token, and this daemon has none; set server.token (or MOTORLAB_TOKEN)"
                .to_string(),
        );
    }
    check_url(&n.url)?;
    if !is_name(&n.bench) {
        return Err(format!(
            "nats.bench = {:?}: must be letters, digits, '-' and '_' (it is one token of the bench's subjects and its key in the lab's bucket)",
            n.bench
        ));
    }
    if !is_name(&n.subject_prefix) {
        return Err(format!(
            "nats.subject_prefix = {:?}: must be letters, digits, '-' and '_' (it is the first token of every subject and names the stream {:?})",
            n.subject_prefix,
            n.stream()
        ));
    }
    match (&n.user, &n.password, &n.token) {
        (Some(_), None, _) => {
            return Err("nats.user: needs nats.password (or MOTORLAB_NATS_PASSWORD)".to_string());
        }
        (None, Some(_), _) => return Err("nats.password: needs nats.user".to_string()),
        (Some(_), Some(_), Some(_)) => {
            return Err(
                "nats.token: give either nats.token or nats.user and nats.password, not both"
                    .to_string(),
            );
        }
        (Some(u), Some(_), None) if u.is_empty() => {
            return Err("nats.user = \"\": name the user".to_string());
        }
        _ => {}
    }
    if n.token.as_deref() == Some("") {
        return Err("nats.token = \"\": give the token, or leave the key out".to_string());
    }
    let s = n.status_interval_s;
    let (least, most) = STATUS_INTERVAL_S;
    if !(s.is_finite() && (least..=most).contains(&s)) {
        return Err(format!(
            "nats.status_interval_s = {s}: must be from {least} to {most} seconds"
        ));
    }
    let h = n.stream_max_age_h;
    if !(h.is_finite() && h > 0.0 && h <= 87_600.0) {
        return Err(format!(
            "nats.stream_max_age_h = {h}: must be above 0 and at most 87600 hours (ten years)"
        ));
    }
    if n.stream_max_bytes < 1 << 20 {
        return Err(format!(
            "nats.stream_max_bytes = {}: must be at least 1048576 (1 MiB)",
            n.stream_max_bytes
        ));
    }
    let w = n.duplicate_window_s;
    if !(w.is_finite() && w >= 1.0 && w <= h * 3600.0) {
        return Err(format!(
            "nats.duplicate_window_s = {w}: must be at least 1 s and at most nats.stream_max_age_h ({h} h)"
        ));
    }
    Ok(())
}

/// `nats://HOST[:PORT]` or `tls://HOST[:PORT]`, nothing else: no credentials in
/// it (they have keys of their own, kept out of what is shown), no path.
fn check_url(url: &str) -> Result<(), String> {
    let shown = redact::url(url);
    let bad = |why: &str| Err(format!("nats.url = {shown:?}: {why}"));
    let Some((scheme, rest)) = url.split_once("://") else {
        return bad("must be nats://HOST[:PORT] (or tls://HOST[:PORT])");
    };
    if scheme != "nats" && scheme != "tls" {
        return bad("the scheme must be nats:// or tls://");
    }
    if rest.contains('@') {
        return bad(
            "put credentials in nats.user and nats.password, or nats.token, not in the URL",
        );
    }
    if rest.contains(['/', '?', '#', ',', ' ']) {
        return bad("must be one server, nats://HOST[:PORT], with nothing after the port");
    }
    host_and_port(rest).or_else(bad)
}

/// Checks a URL's `HOST[:PORT]` (the part after `scheme://`, before any path):
/// a host, and a port from 1 to 65535 when one is given. Shared with
/// `motorlab lab`'s `--nats ws://…`.
pub fn host_and_port(authority: &str) -> Result<(), &'static str> {
    let (host, port) = match authority.rsplit_once(':') {
        // An IPv6 address in brackets has colons of its own.
        Some((h, p)) if !p.contains(']') => (h, Some(p)),
        _ => (authority, None),
    };
    if host.is_empty() || host == "[]" {
        return Err("names no host");
    }
    if let Some(p) = port
        && !p.parse::<u16>().is_ok_and(|p| p > 0)
    {
        return Err("the port must be a number from 1 to 65535");
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn section(url: &str, bench: &str) -> NatsSection {
        toml::from_str(&format!("url = {url:?}\nbench = {bench:?}\n")).unwrap()
    }

    #[test]
    fn names_are_single_subject_tokens() {
        for good in ["bench-1", "B_2", "x"] {
            assert!(is_name(good), "{good}");
        }
        for bad in ["", "a.b", "a b", "*", ">", "é", "a/b"] {
            assert!(!is_name(bad), "{bad:?}");
        }
    }

    #[test]
    fn defaults_and_derived_names() {
        let n = section("nats://127.0.0.1:4222", "bench-1");
        validate(&n, false).unwrap();
        assert_eq!(n.subject(Subject::Alarm), "motorlab.bench-1.alarm");
        assert_eq!(n.stream(), "motorlab_events");
        assert_eq!(
            n.stream_subjects(),
            ["motorlab.*.alarm", "motorlab.*.experiment"]
        );
        assert_eq!(n.bucket(), "motorlab_benches");
        assert_eq!(n.samples, SamplesSetting::Decimated);
    }

    #[test]
    fn each_bad_url_is_named_with_its_reason() {
        for (url, why) in [
            ("http://h:4222", "nats:// or tls://"),
            ("127.0.0.1:4222", "must be nats://HOST"),
            ("nats://u:p@h:4222", "not in the URL"),
            ("nats://h:99999", "port"),
            ("nats://h:x", "port"),
            ("nats://", "host"),
            ("nats://a:1,nats://b:2", "one server"),
        ] {
            let e = validate(&section(url, "b"), false).unwrap_err();
            assert!(e.starts_with("nats.url = "), "{e}");
            assert!(e.contains(why), "{url}: {e}");
            assert!(!e.contains(":p@"), "a password shown: {e}");
        }
        for url in [
            "nats://h",
            "tls://h:4443",
            "nats://[::1]:4222",
            "nats://[::1]",
        ] {
            validate(&section(url, "b"), false).unwrap();
        }
    }

    #[test]
    fn credentials_come_whole() {
        let mut n = section("nats://h", "b");
        n.user = Some("u".into());
        assert!(
            validate(&n, false)
                .unwrap_err()
                .contains("needs nats.password")
        );
        n.password = Some("p".into());
        validate(&n, false).unwrap();
        n.token = Some("t".into());
        assert!(validate(&n, false).unwrap_err().starts_with("nats.token"));
        n.user = None;
        assert!(validate(&n, false).unwrap_err().contains("needs nats.user"));
    }

    #[test]
    fn commands_need_a_token() {
        let mut n = section("nats://h", "b");
        n.commands = true;
        let e = validate(&n, false).unwrap_err();
        assert!(
            e.starts_with("nats.commands") && e.contains("server.token"),
            "{e}"
        );
        validate(&n, true).unwrap();
    }
}
