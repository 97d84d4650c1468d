//! Webhook URLs are credentials (a Slack-style hook's URL is its secret; others
//! carry `user:pass@` or `?key=`): no API answer and no log line of the daemon may
//! show them (issue 12, finding 7). The daemon runs as the binary, its log
//! captured, with a hook whose receiver refuses connections: the HTTP client's
//! error then quotes the URL it failed on.

mod util;

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use util::repo;

const USER_SECRET: &str = "hookpass";
const QUERY_SECRET: &str = "hooksecret";

fn get(base: &str, path: &str) -> (u16, String) {
    request(base, "GET", path, "")
}

fn request(base: &str, method: &str, path: &str, body: &str) -> (u16, String) {
    util::http_as(base, None, method, path, body)
}

/// The daemon, killed if the test fails before stopping it.
struct Running(std::process::Child);

impl Drop for Running {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
}

fn assert_hidden(what: &str, text: &str) {
    assert!(
        !text.contains(USER_SECRET) && !text.contains(QUERY_SECRET),
        "{what} shows a webhook secret:\n{text}"
    );
}

#[test]
fn webhook_urls_are_redacted_in_every_answer_and_log_line() {
    // A port nothing listens on: every attempt fails with "connection refused",
    // and the client's error names the URL.
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        l.local_addr().unwrap().port()
    };
    let url = format!("http://hookuser:{USER_SECRET}@127.0.0.1:{port}/hook?key={QUERY_SECRET}&v=1");
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("motorlab.toml");
    let text = std::fs::read_to_string(repo("config/default.toml"))
        .unwrap()
        .replacen("[loop]", "[loop]\npace = \"free\"", 1);
    std::fs::write(
        &config,
        format!(
            "{text}\n[[webhooks]]\nurl = \"{url}\"\nsecret = \"whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw\"\ntimeout_s = 1\n"
        ),
    )
    .unwrap();
    let log = dir.path().join("daemon.log");
    let mut child = Command::new(env!("CARGO_BIN_EXE_motorlab"))
        .args(["run", "--config"])
        .arg(&config)
        .args(["--listen", "127.0.0.1:0", "--storage"])
        .arg(dir.path().join("data"))
        .env_remove("MOTORLAB_TOKEN")
        // Every level: the attempt's own debug line names its URL too.
        .env("MOTORLAB_LOG", "debug")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let base = util::listening_address(&mut child);
    let mut child = Running(child);

    let (status, body) = request(&base, "POST", "/api/experiments", r#"{"duration_s": 0.5}"#);
    assert_eq!(status, 201, "{body}");
    let id = serde_json::from_str::<serde_json::Value>(&body).unwrap()["id"].clone();
    // Wait (bounded) for a delivery whose attempt failed with the client's error.
    let since = Instant::now();
    let deliveries = loop {
        let (status, body) = get(&base, "/api/webhooks/deliveries");
        assert_eq!(status, 200, "{body}");
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        let failed = v["items"]
            .as_array()
            .unwrap()
            .iter()
            .any(|d| d["attempts"].as_u64() >= Some(1) && d["last_error"].is_string());
        if failed {
            break body;
        }
        assert!(
            since.elapsed() < Duration::from_secs(60),
            "no failed attempt recorded: {body}"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_hidden("GET /api/webhooks/deliveries", &deliveries);
    assert!(
        deliveries.contains(&format!("http://***@127.0.0.1:{port}/hook?key=***&v=***")),
        "the endpoint is still recognisable: {deliveries}"
    );
    for path in [
        format!("/api/experiments/{id}/provenance"),
        format!("/api/experiments/{id}"),
        "/api/experiments".to_string(),
        "/api/status".to_string(),
        "/metrics".to_string(),
    ] {
        let (status, body) = get(&base, &path);
        assert_eq!(status, 200, "{path}: {body}");
        assert_hidden(&path, &body);
    }
    let (_, provenance) = get(&base, &format!("/api/experiments/{id}/provenance"));
    assert!(provenance.contains("127.0.0.1"), "{provenance}");

    util::stop(&mut child.0, "-TERM");
    let log = std::fs::read_to_string(&log).unwrap();
    assert!(log.contains("webhook"), "the log has the attempts: {log}");
    assert_hidden("the daemon's log", &log);

    // `check-config` explains the hook without its secrets.
    let explained = util::stdout_of(&["check-config", config.to_str().unwrap()]);
    assert!(
        explained.contains(&format!("http://***@127.0.0.1:{port}/hook?key=***&v=***")),
        "{explained}"
    );
    assert_hidden("check-config", &explained);
}

/// The bus's password from the environment (a service's EnvironmentFile), never
/// from the file and never shown: the daemon connects with it, and neither
/// /api/status nor the log says it.
#[test]
fn the_bus_password_comes_from_the_environment_and_is_never_shown() {
    const PASSWORD: &str = "bus-password-from-env";
    let nats = motorlab_testkit::nats::NatsServer::builder()
        .user("bench", PASSWORD)
        .start();
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("motorlab.toml");
    let text = std::fs::read_to_string(repo("config/default.toml")).unwrap();
    std::fs::write(
        &config,
        format!(
            "{text}\n[nats]\nurl = \"{}\"\nbench = \"bench-1\"\nuser = \"bench\"\n",
            nats.url()
        ),
    )
    .unwrap();
    // Without the variable, the file's user alone is one error naming both ways.
    let out = Command::new(env!("CARGO_BIN_EXE_motorlab"))
        .args(["check-config"])
        .arg(&config)
        .env_remove("MOTORLAB_NATS_PASSWORD")
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success()
            && err.contains("nats.user: needs nats.password (or MOTORLAB_NATS_PASSWORD)"),
        "{err}"
    );

    // A token variable beside the file's user is one way too many (it used to be
    // taken and then ignored for the user); so is an empty variable.
    for (var, value, says) in [
        (
            "MOTORLAB_NATS_TOKEN",
            "a-bus-token",
            "MOTORLAB_NATS_TOKEN is set, but [nats] signs in as nats.user = \"bench\"",
        ),
        (
            "MOTORLAB_NATS_PASSWORD",
            "",
            "MOTORLAB_NATS_PASSWORD is set but empty",
        ),
    ] {
        let out = Command::new(env!("CARGO_BIN_EXE_motorlab"))
            .args(["check-config"])
            .arg(&config)
            .env_remove("MOTORLAB_NATS_PASSWORD")
            .env_remove("MOTORLAB_NATS_TOKEN")
            .env(var, value)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(
            !out.status.success() && err.contains(says),
            "{var}={value:?}: {err}"
        );
        assert!(!err.contains("a-bus-token"), "{err}");
    }

    let log = dir.path().join("daemon.log");
    let child = Command::new(env!("CARGO_BIN_EXE_motorlab"))
        .args(["run", "--config"])
        .arg(&config)
        .args(["--listen", "127.0.0.1:0", "--storage"])
        .arg(dir.path().join("data"))
        .env_remove("MOTORLAB_TOKEN")
        .env_remove("MOTORLAB_NATS_TOKEN")
        .env("MOTORLAB_NATS_PASSWORD", PASSWORD)
        .env("MOTORLAB_LOG", "debug")
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let mut child = Running(child);
    let base = util::listening_address(&mut child.0);
    let since = Instant::now();
    let status = loop {
        let (code, body) = get(&base, "/api/status");
        assert_eq!(code, 200, "{body}");
        let v: serde_json::Value = serde_json::from_str(&body).unwrap();
        if v["bus"]["state"] == "connected" {
            break body;
        }
        assert!(
            since.elapsed() < Duration::from_secs(60),
            "never connected: {}",
            v["bus"]
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    assert!(
        !status.contains(PASSWORD),
        "/api/status shows the password: {status}"
    );
    util::stop(&mut child.0, "-INT");
    let logged = std::fs::read_to_string(&log).unwrap();
    assert!(logged.contains("connected to the lab bus"), "{logged}");
    assert!(
        !logged.contains(PASSWORD),
        "the log shows the password:\n{logged}"
    );
}
