//! A real nats-server for the bus tests, and what an independent client reads from
//! it: JetStream streams, KV buckets and core subjects through nats-py, nats.io's
//! Python client, never the Rust client under test.
//!
//! Key decision: every [`NatsServer`] is Debian's own `nats-server` binary, one
//! process per test, on loopback ports of its own and with its own temporary
//! directory (config, log, JetStream store), never a mock; and every wait is for a
//! condition the server or the client answers, never a fixed sleep: the server is
//! ready when its monitoring port says `/healthz` ok, `/jsz` reports JetStream on and
//! its client port greets with `INFO`; a [`Subscriber`] is ready once its
//! subscription is flushed to the server, and [`Subscriber::wait_for`] waits for a
//! count of messages. Every wait is bounded and fails with what it saw (the server's
//! log, the client's stderr).
//!
//! The ports are ones the kernel just gave out free (bound on `127.0.0.1:0`, then
//! released); one taken by another process before the server binds it makes
//! [`NatsServerBuilder::start`] pick new ones. The server's stdout and stderr go to
//! `nats-server.log` in its directory ([`NatsServer::log`]), which covers its
//! restarts too. Drop kills the server; a test process that dies without unwinding
//! (SIGKILL, an abort) cannot, and leaves it running.
//!
//! nats-server comes from Debian (`cargo xtask setup` installs it; it is found on
//! PATH, else in `/usr/sbin`), nats-py from `crates/motorlab/tests/requirements.txt`
//! (setup installs it into `target/xtask/venv`, whose python3 [`crate::tools`]
//! finds first); without either a test fails and says how to install it.
//!
//! ```ignore
//! use motorlab_testkit::nats::{self, Auth, NatsServer};
//!
//! let server = NatsServer::builder().user("bench", "s3cret").start();
//! let auth = Auth::user("bench", "s3cret");
//! nats::python(&server.url(), &auth, "await js.add_stream(name='EVENTS', subjects=['motorlab.>'])");
//! // ... the daemon publishes ...
//! let events = nats::read_stream(&server.url(), "EVENTS", &auth);
//! ```

use std::fs::File;
use std::io::{BufRead, BufReader, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, Command, ExitStatus, Stdio};
use std::sync::{Arc, Condvar, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use serde_json::Value;

use crate::tools;

/// How to get nats-server, in every message about it missing.
pub const INSTALL_SERVER: &str =
    "install nats-server: run `cargo xtask setup` (it installs Debian's nats-server package)";

/// How to get nats-py, in every message about it missing.
pub const INSTALL_PY: &str =
    "run `cargo xtask setup` (it installs nats-py==2.17.0 into target/xtask/venv)";

/// How long a server (or a [`Subscriber`]) may take to become ready before the test
/// fails: generous, for a loaded 2-core CI machine; one is ready in milliseconds.
pub const READY_TIMEOUT: Duration = Duration::from_secs(20);

/// How long [`NatsServer::stop`] waits for the server to exit after SIGTERM before
/// it sends SIGKILL.
pub const STOP_TIMEOUT: Duration = Duration::from_secs(10);

/// How often a wait checks its condition again.
const POLL: Duration = Duration::from_millis(10);

/// How many times [`NatsServerBuilder::start`] picks new ports after one of them
/// was taken between choosing it and the server binding it.
const START_ATTEMPTS: usize = 5;

/// The credentials a client presents to the server.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum Auth {
    /// None: for a server without authorization.
    #[default]
    None,
    /// A user name and its password (`authorization { users = [...] }`).
    User {
        /// The user name.
        user: String,
        /// Its password.
        password: String,
    },
    /// A token (`authorization { token: ... }`).
    Token(String),
}

impl Auth {
    /// [`Auth::User`].
    pub fn user(user: &str, password: &str) -> Auth {
        Auth::User {
            user: user.to_string(),
            password: password.to_string(),
        }
    }

    /// [`Auth::Token`].
    pub fn token(token: &str) -> Auth {
        Auth::Token(token.to_string())
    }

    /// nats-py's `nats.connect` keyword arguments, as a JSON object.
    fn connect_kwargs(&self) -> String {
        let kwargs = match self {
            Auth::None => serde_json::json!({}),
            Auth::User { user, password } => {
                serde_json::json!({"user": user, "password": password})
            }
            Auth::Token(token) => serde_json::json!({ "token": token }),
        };
        kwargs.to_string()
    }
}

/// What a [`NatsServer`] is started with: [`NatsServer::builder`], then
/// [`NatsServerBuilder::start`]. JetStream is always on (file storage in the
/// server's own directory).
#[derive(Debug, Clone, Default)]
pub struct NatsServerBuilder {
    websocket: bool,
    users: Vec<(String, String)>,
    token: Option<String>,
    includes: Vec<PathBuf>,
    env: Vec<(String, String)>,
}

impl NatsServerBuilder {
    /// Whether the server also listens for WebSocket clients (plain `ws://`, no TLS,
    /// on a port of its own: [`NatsServer::ws_url`]).
    pub fn websocket(mut self, on: bool) -> Self {
        self.websocket = on;
        self
    }

    /// Adds a user that may connect with this password; the server then refuses
    /// clients without valid credentials. May be called for several users. Not
    /// together with [`NatsServerBuilder::token`]: nats-server takes one or the other.
    pub fn user(mut self, user: &str, password: &str) -> Self {
        self.users.push((user.to_string(), password.to_string()));
        self
    }

    /// The token a client must present; the server refuses clients without it.
    pub fn token(mut self, token: &str) -> Self {
        self.token = Some(token.to_string());
        self
    }

    /// Includes a config file of the project's (`include` after the generated
    /// settings), as a deployment would: the shipped `config/nats/auth.conf`, say.
    /// The file is copied into the server's directory and included by name:
    /// nats-server reads an include relative to the including file, even one
    /// given as an absolute path. Not together with [`NatsServerBuilder::user`] or
    /// [`NatsServerBuilder::token`] if it has an `authorization` block.
    pub fn include(mut self, path: &Path) -> Self {
        self.includes.push(path.to_path_buf());
        self
    }

    /// Sets an environment variable of the server's process (a config's
    /// `$VARIABLE`, such as a password the included file reads).
    pub fn env(mut self, key: &str, value: &str) -> Self {
        self.env.push((key.to_string(), value.to_string()));
        self
    }

    /// Starts the server and waits until it is ready (see the module's doc), or
    /// panics with why and its log: nats-server missing (with [`INSTALL_SERVER`]),
    /// a config it refuses, not ready within [`READY_TIMEOUT`]. A port taken by
    /// another process between being chosen and being bound is retried with new
    /// ports.
    pub fn start(self) -> NatsServer {
        assert!(
            self.users.is_empty() || self.token.is_none(),
            "nats-server takes users or a token, not both (\"Can not have a token and a users array\")"
        );
        for (user, password) in &self.users {
            check_config_string("user name", user);
            check_config_string("password", password);
        }
        if let Some(token) = &self.token {
            check_config_string("token", token);
        }
        let program = server_program();
        let dir = tempfile::Builder::new()
            .prefix("motorlab-nats-")
            .tempdir()
            .expect("a temporary directory for nats-server");
        let mut server = NatsServer {
            child: None,
            program,
            ports: Ports::free(self.websocket),
            config_path: dir.path().join("nats-server.conf"),
            log_path: dir.path().join("nats-server.log"),
            store_dir: dir.path().join("js"),
            options: self,
            _dir: dir,
        };
        for attempt in 1..=START_ATTEMPTS {
            match server.launch() {
                Ok(()) => return server,
                Err(PortInUse) if attempt < START_ATTEMPTS => {
                    server.ports = Ports::free(server.options.websocket);
                }
                Err(PortInUse) => {}
            }
        }
        panic!(
            "nats-server found its ports in use {START_ATTEMPTS} times; its log:\n{}",
            server.log_tail()
        )
    }
}

/// A value written into the config between double quotes: no quote, backslash or
/// control character, so that no escaping is needed.
fn check_config_string(what: &str, value: &str) {
    assert!(
        !value.contains(['"', '\\']) && !value.chars().any(char::is_control),
        "the {what} {value:?} has a quote, a backslash or a control character: NatsServer writes it into the config as is"
    );
}

/// The loopback ports of one server.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Ports {
    client: u16,
    http: u16,
    websocket: Option<u16>,
}

impl Ports {
    /// Ports that were free a moment ago: each bound on 127.0.0.1:0 (the kernel
    /// picks), all held at once so that they differ, then released for the server.
    /// Another process may take one in between (the small race that
    /// [`NatsServerBuilder::start`] retries).
    fn free(websocket: bool) -> Ports {
        let bind = || TcpListener::bind("127.0.0.1:0").expect("binding a free loopback port");
        let port = |l: &TcpListener| l.local_addr().expect("a bound port").port();
        let (client, http) = (bind(), bind());
        let ws = websocket.then(bind);
        Ports {
            client: port(&client),
            http: port(&http),
            websocket: ws.as_ref().map(port),
        }
    }
}

/// The server exited because a port was taken.
struct PortInUse;

/// `nats-server` on PATH, else Debian's `/usr/sbin/nats-server`; panics with
/// [`INSTALL_SERVER`] when neither is there. Every test that runs one finds it
/// here.
pub fn server_program() -> PathBuf {
    tools::find("nats-server")
        .or_else(|| {
            ["/usr/sbin/nats-server", "/sbin/nats-server"]
                .iter()
                .map(PathBuf::from)
                .find(|p| p.is_file())
        })
        .unwrap_or_else(|| {
            panic!("nats-server is neither on PATH nor in /usr/sbin: {INSTALL_SERVER}")
        })
}

/// A running nats-server on 127.0.0.1 with JetStream (file storage) and a
/// monitoring port, in a temporary directory of its own that is removed with it.
/// Dropping it kills the server (SIGKILL); [`NatsServer::stop`] stops it gracefully.
#[derive(Debug)]
pub struct NatsServer {
    child: Option<Child>,
    program: PathBuf,
    ports: Ports,
    config_path: PathBuf,
    log_path: PathBuf,
    store_dir: PathBuf,
    options: NatsServerBuilder,
    // Removed when the struct's fields drop: after Drop has killed the server.
    _dir: tempfile::TempDir,
}

impl NatsServer {
    /// A builder for a server; `NatsServer::builder().start()` is one with JetStream
    /// and no authorization.
    pub fn builder() -> NatsServerBuilder {
        NatsServerBuilder::default()
    }

    /// A server with JetStream, no WebSocket and no authorization, started and ready.
    pub fn start() -> NatsServer {
        NatsServer::builder().start()
    }

    /// The client URL, `nats://127.0.0.1:PORT`.
    pub fn url(&self) -> String {
        format!("nats://127.0.0.1:{}", self.ports.client)
    }

    /// The WebSocket URL, `ws://127.0.0.1:PORT`, when the server was built with
    /// [`NatsServerBuilder::websocket`].
    pub fn ws_url(&self) -> Option<String> {
        self.ports.websocket.map(|p| format!("ws://127.0.0.1:{p}"))
    }

    /// The monitoring endpoint's base URL, `http://127.0.0.1:PORT` (`/varz`, `/jsz`,
    /// `/connz`, `/healthz`); it needs no credentials.
    pub fn monitor_url(&self) -> String {
        format!("http://127.0.0.1:{}", self.ports.http)
    }

    /// The `store_dir` of the config. nats-server keeps its streams in the
    /// `jetstream` directory inside it.
    pub fn store_dir(&self) -> &Path {
        &self.store_dir
    }

    /// The credentials that this server accepts: its first user, else its token,
    /// else none.
    pub fn auth(&self) -> Auth {
        match (self.options.users.first(), &self.options.token) {
            (Some((user, password)), _) => Auth::user(user, password),
            (None, Some(token)) => Auth::token(token),
            (None, None) => Auth::None,
        }
    }

    /// The server's process id; `None` once stopped.
    pub fn pid(&self) -> Option<u32> {
        self.child.as_ref().map(Child::id)
    }

    /// Whether the server's process is running (it may have exited by itself).
    pub fn is_running(&mut self) -> bool {
        self.child
            .as_mut()
            .is_some_and(|c| matches!(c.try_wait(), Ok(None)))
    }

    /// What the server logged (its stdout and stderr), over all its starts.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log_path).unwrap_or_default()
    }

    /// Stops the server gracefully: SIGTERM (JetStream writes its state out), then a
    /// wait for it to exit, SIGKILL after [`STOP_TIMEOUT`]. Nothing when it is not
    /// running.
    pub fn stop(&mut self) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        if matches!(child.try_wait(), Ok(Some(_))) {
            return;
        }
        // `kill` from procps, as the daemon tests use it: std has no signal but SIGKILL.
        let sent = Command::new("kill")
            .args(["-TERM", &child.id().to_string()])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .status()
            .is_ok_and(|s| s.success());
        if sent && wait_exit(&mut child, STOP_TIMEOUT).is_some() {
            return;
        }
        let _ = child.kill();
        let _ = child.wait();
    }

    /// Stops the server (as [`NatsServer::stop`]) if it runs and starts it again with
    /// the same config: the same ports, credentials and store directory, so that its
    /// streams and buckets are still there. Waits until it is ready again; panics as
    /// [`NatsServerBuilder::start`] does, and when one of its ports was taken
    /// meanwhile.
    pub fn restart(&mut self) {
        self.stop();
        if self.launch().is_err() {
            panic!(
                "nats-server could not restart: one of its ports {:?} was taken meanwhile; its log:\n{}",
                self.ports,
                self.log_tail()
            );
        }
    }

    /// The monitoring endpoint's `/jsz` with every stream and consumer and their
    /// configs: JetStream's state as the server itself reports it.
    pub fn jsz(&self) -> Value {
        self.monitor_json("/jsz?streams=true&consumers=true&config=true")
    }

    /// The `/jsz` entry of the stream `name` (its `config`, its `state` with
    /// `messages`, `first_seq`, `last_seq`, …), `None` when there is no such stream.
    pub fn stream(&self, name: &str) -> Option<Value> {
        let jsz = self.jsz();
        jsz["account_details"]
            .as_array()?
            .iter()
            .filter_map(|a| a["stream_detail"].as_array())
            .flatten()
            .find(|s| s["name"] == name)
            .cloned()
    }

    /// GET `path` (with its query) on the monitoring endpoint, as JSON; panics when
    /// it does not answer 200 with JSON.
    pub fn monitor_json(&self, path: &str) -> Value {
        let (status, body) = http_get(self.monitor_addr(), path, Duration::from_secs(10))
            .unwrap_or_else(|e| panic!("GET {}{path}: {e}", self.monitor_url()));
        assert_eq!(
            status,
            200,
            "GET {}{path} answered {status}: {body}",
            self.monitor_url()
        );
        serde_json::from_str(&body)
            .unwrap_or_else(|e| panic!("GET {}{path}: not JSON ({e}): {body}", self.monitor_url()))
    }

    /// Waits until `n` clients subscribe to `subject` itself (not through a
    /// wildcard: a daemon's own subscription, not a test's `motorlab.>`), as the
    /// monitoring endpoint's `/connz` lists them; panics after `timeout` (a
    /// failure bound) with what it lists.
    pub fn wait_subscribed(&self, subject: &str, n: usize, timeout: Duration) {
        let since = Instant::now();
        loop {
            let connz = self.monitor_json("/connz?subs=1");
            let subscribed = connz["connections"].as_array().map_or(0, |cs| {
                cs.iter()
                    .filter(|c| {
                        c["subscriptions_list"]
                            .as_array()
                            .is_some_and(|s| s.iter().any(|s| s == subject))
                    })
                    .count()
            });
            if subscribed >= n {
                return;
            }
            assert!(
                since.elapsed() < timeout,
                "{subscribed} of {n} clients subscribed to {subject} after {timeout:?}: {connz}"
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    fn monitor_addr(&self) -> SocketAddr {
        SocketAddr::from(([127, 0, 0, 1], self.ports.http))
    }

    /// The config file's text.
    fn config(&self) -> String {
        let mut conf = format!(
            "# Written by motorlab_testkit::nats::NatsServer.\n\
             host: 127.0.0.1\n\
             port: {}\n\
             http: \"127.0.0.1:{}\"\n\
             jetstream {{\n  store_dir: \"{}\"\n}}\n",
            self.ports.client,
            self.ports.http,
            self.store_dir.display()
        );
        if let Some(port) = self.ports.websocket {
            conf.push_str(&format!(
                "websocket {{\n  host: 127.0.0.1\n  port: {port}\n  no_tls: true\n}}\n"
            ));
        }
        if let Some(token) = &self.options.token {
            conf.push_str(&format!("authorization {{\n  token: \"{token}\"\n}}\n"));
        } else if !self.options.users.is_empty() {
            conf.push_str("authorization {\n  users = [\n");
            for (user, password) in &self.options.users {
                conf.push_str(&format!(
                    "    {{ user: \"{user}\", password: \"{password}\" }}\n"
                ));
            }
            conf.push_str("  ]\n}\n");
        }
        for (i, _) in self.options.includes.iter().enumerate() {
            conf.push_str(&format!("include \"include-{i}.conf\"\n"));
        }
        conf
    }

    /// Writes the config, spawns the server and waits until it is ready.
    fn launch(&mut self) -> Result<(), PortInUse> {
        assert!(self.child.is_none(), "nats-server is already running");
        std::fs::write(&self.config_path, self.config()).expect("writing nats-server.conf");
        let dir = self
            .config_path
            .parent()
            .expect("the config is in the server's directory");
        for (i, path) in self.options.includes.iter().enumerate() {
            std::fs::copy(path, dir.join(format!("include-{i}.conf")))
                .unwrap_or_else(|e| panic!("copying {} to include it: {e}", path.display()));
        }
        let log_from = std::fs::metadata(&self.log_path).map_or(0, |m| m.len());
        let log = File::options()
            .create(true)
            .append(true)
            .open(&self.log_path)
            .expect("opening nats-server.log");
        let err = log.try_clone().expect("the log file, twice");
        let child = Command::new(&self.program)
            .arg("-c")
            .arg(&self.config_path)
            .envs(self.options.env.iter().map(|(k, v)| (k, v)))
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(err)
            .spawn()
            .unwrap_or_else(|e| {
                panic!("running {}: {e}: {INSTALL_SERVER}", self.program.display())
            });
        self.child = Some(child);
        let deadline = Instant::now() + READY_TIMEOUT;
        loop {
            if let Some(status) = self
                .child
                .as_mut()
                .and_then(|c| c.try_wait().ok().flatten())
            {
                self.child = None;
                let this_run = self
                    .log()
                    .get(log_from as usize..)
                    .unwrap_or("")
                    .to_string();
                if this_run.contains("address already in use") {
                    return Err(PortInUse);
                }
                panic!(
                    "nats-server exited ({status}) before it was ready; its config:\n{}\nits log:\n{}",
                    self.config(),
                    tail(&this_run)
                );
            }
            match self.not_ready() {
                None => return Ok(()),
                Some(why) if Instant::now() >= deadline => {
                    panic!(
                        "nats-server was not ready within {READY_TIMEOUT:?} ({why}); its log:\n{}",
                        self.log_tail()
                    )
                }
                Some(_) => std::thread::sleep(POLL),
            }
        }
    }

    /// Why the server is not ready yet, `None` when it is: `/healthz` answers ok,
    /// `/jsz` says JetStream is enabled, and the client port greets with `INFO`.
    fn not_ready(&self) -> Option<String> {
        // Short: a port held by another process must not hold up the loop, which
        // sees the server exit at its next turn.
        let probe = Duration::from_millis(500);
        match http_get(self.monitor_addr(), "/healthz", probe) {
            Ok((200, body)) if body.contains("\"ok\"") => {}
            Ok((status, body)) => return Some(format!("/healthz: {status} {body}")),
            Err(e) => return Some(format!("/healthz: {e}")),
        }
        // nats-server 2.9's `/healthz?js-enabled-only=true` answers ok without
        // JetStream too: `/jsz` tells.
        match http_get(self.monitor_addr(), "/jsz", probe) {
            Ok((200, body)) => {
                let jsz: Value = serde_json::from_str(&body).unwrap_or_default();
                if jsz["disabled"] == true || jsz["config"]["store_dir"].is_null() {
                    return Some(format!("/jsz: JetStream not enabled: {body}"));
                }
            }
            Ok((status, body)) => return Some(format!("/jsz: {status} {body}")),
            Err(e) => return Some(format!("/jsz: {e}")),
        }
        match client_greeting(self.ports.client) {
            Ok(line) if line.starts_with("INFO ") => None,
            Ok(line) => Some(format!("the client port greeted with {line:?}")),
            Err(e) => Some(format!("the client port: {e}")),
        }
    }

    fn log_tail(&self) -> String {
        tail(&self.log())
    }
}

impl Drop for NatsServer {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

/// The last 40 lines of a log.
fn tail(log: &str) -> String {
    let lines: Vec<&str> = log.lines().collect();
    lines[lines.len().saturating_sub(40)..].join("\n")
}

/// Waits up to `timeout` for `child` to exit.
fn wait_exit(child: &mut Child, timeout: Duration) -> Option<ExitStatus> {
    let deadline = Instant::now() + timeout;
    loop {
        match child.try_wait() {
            Ok(Some(status)) => return Some(status),
            Ok(None) if Instant::now() < deadline => std::thread::sleep(POLL),
            _ => return None,
        }
    }
}

/// `GET path` over HTTP/1.0 (the server closes the connection after its answer):
/// the status code and the body. `timeout` bounds each read and write.
fn http_get(addr: SocketAddr, path: &str, timeout: Duration) -> std::io::Result<(u16, String)> {
    let mut stream = TcpStream::connect_timeout(&addr, Duration::from_secs(1))?;
    stream.set_read_timeout(Some(timeout))?;
    stream.set_write_timeout(Some(timeout))?;
    write!(stream, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n")?;
    let mut response = String::new();
    stream.read_to_string(&mut response)?;
    let (head, body) = response.split_once("\r\n\r\n").unwrap_or((&response, ""));
    let status = head
        .split_whitespace()
        .nth(1)
        .and_then(|s| s.parse().ok())
        .ok_or_else(|| std::io::Error::other(format!("not an HTTP answer: {head:?}")))?;
    Ok((status, body.to_string()))
}

/// The first line the client port sends (a NATS server's is `INFO {...}`).
fn client_greeting(port: u16) -> std::io::Result<String> {
    let addr = SocketAddr::from(([127, 0, 0, 1], port));
    let stream = TcpStream::connect_timeout(&addr, Duration::from_secs(1))?;
    stream.set_read_timeout(Some(Duration::from_millis(500)))?;
    let mut line = String::new();
    BufReader::new(stream).read_line(&mut line)?;
    Ok(line.trim_end().to_string())
}

/// What every script starts with: nats-py imported (exit 3 when it is missing),
/// `connect()` with the URL and the credentials from the environment, `parse()` of a
/// payload, and `run(main)`, which runs the script's `main` (exit 2 with one line
/// when it cannot connect, or when it runs past its bound).
const PRELUDE: &str = r#"
import asyncio, json, os, sys, textwrap, time
try:
    import nats
    import nats.errors
    import nats.js.api as api
    import nats.js.errors
except ImportError as e:
    print("nats-py is not installed for %s: %s" % (sys.executable, e), file=sys.stderr)
    sys.exit(3)

URL = os.environ["MOTORLAB_NATS_URL"]
AUTH = json.loads(os.environ["MOTORLAB_NATS_AUTH"])

def _no_constant(name):
    raise ValueError(name)

def parse(data):
    """A payload as JSON when it is JSON (NaN and Infinity are not), else as text."""
    text = data.decode("utf-8", "replace")
    try:
        return json.loads(text, parse_constant=_no_constant)
    except ValueError:
        return text

class Failed(Exception):
    """A failure said in one line, without a traceback: exit 2."""

async def connect(**options):
    errors = []
    async def on_error(e):
        errors.append(repr(e))
    try:
        return await nats.connect(URL, connect_timeout=5, allow_reconnect=False,
                                  max_reconnect_attempts=0, error_cb=on_error, **AUTH, **options)
    except Exception as e:
        raise Failed("nats-py could not connect to %s: %r; the server said: %s" % (URL, e, errors))

def run(main, timeout=60):
    """Runs the coroutine function `main`, bounded by `timeout` seconds (None: no bound)."""
    started = time.monotonic()
    try:
        asyncio.run(asyncio.wait_for(main(), timeout))
    except Failed as e:
        print(e, file=sys.stderr)
        sys.exit(2)
    except asyncio.TimeoutError as e:
        # nats-py's own timeouts (a request, an acknowledgement) are TimeoutErrors
        # too: only the script's bound is "did not finish".
        if timeout is not None and time.monotonic() - started >= timeout:
            print("nats-py: the script did not finish within %s s" % timeout, file=sys.stderr)
        else:
            print("nats-py: timed out waiting for the server: %r" % (e,), file=sys.stderr)
        sys.exit(2)
"#;

/// [`python`]'s script: the code as the body of `async def body(nc, js)`, its
/// return value printed as JSON.
const RUN: &str = r#"
exec("async def body(nc, js):\n" + textwrap.indent(textwrap.dedent(sys.argv[1]), "    ") + "\n    pass\n")

async def main():
    nc = await connect()
    try:
        result = await body(nc, nc.jetstream())
        await nc.flush()
    finally:
        await nc.close()
    print(json.dumps(result))

run(main)
"#;

/// Runs nats-py code against the server at `url` and returns what it returned, as
/// JSON; `Err` with the script's stderr when it fails (the server's refusal of the
/// credentials included). The code is the body of `async def body(nc, js)`: `nc`
/// the connection, `js` its JetStream context, `nats`, `api` (`nats.js.api`),
/// `json` and `parse(bytes)` in scope; indent it as you like. Panics, with
/// [`INSTALL_PY`], when python3 or nats-py is missing.
///
/// ```ignore
/// nats::try_python(&url, &Auth::None, "
///     await js.add_stream(name='S', subjects=['motorlab.>'])
///     ack = await js.publish('motorlab.x', b'{}', headers={'Nats-Msg-Id': 'a'})
///     return ack.seq
/// ")
/// ```
pub fn try_python(url: &str, auth: &Auth, code: &str) -> Result<Value, String> {
    let out = script(RUN, url, auth)
        .arg(code)
        .stdin(Stdio::null())
        .output();
    let out = match out {
        Ok(out) => out,
        Err(e) => panic!("python3 does not run ({e}): {INSTALL_PY}"),
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    missing_nats_py(out.status, &stderr);
    if !out.status.success() {
        return Err(format!("nats-py failed ({}):\n{stderr}", out.status));
    }
    serde_json::from_slice(&out.stdout).map_err(|e| {
        format!(
            "nats-py printed no JSON ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// [`try_python`], panicking with the script's stderr when it fails.
pub fn python(url: &str, auth: &Auth, code: &str) -> Value {
    try_python(url, auth, code).unwrap_or_else(|e| panic!("{e}"))
}

/// A request as a lab controller sends one (nats-py's `request`, core NATS, with
/// `headers` unless there are none), waiting at most `timeout` for its reply: the
/// reply as the requester got it, shaped as a [`Subscriber`]'s message (`{"subject":
/// the requester's inbox, "reply": null, "headers": … or null, "data": …}`), or
/// `None` when no one takes the subject (no responders). Panics as [`python`]
/// does, and when no reply comes within `timeout`.
pub fn request(
    url: &str,
    auth: &Auth,
    subject: &str,
    headers: &[(&str, &str)],
    payload: &str,
    timeout: Duration,
) -> Option<Value> {
    let headers: serde_json::Map<String, Value> = headers
        .iter()
        .map(|(k, v)| ((*k).to_string(), Value::from(*v)))
        .collect();
    // A JSON string literal is a Python one too, of the same text.
    let literal = |text: &str| Value::from(text).to_string();
    let code = format!(
        "
    try:
        m = await nc.request({subject}, {payload}.encode(), timeout={timeout},
                             headers=json.loads({headers}) or None)
    except nats.errors.NoRespondersError:
        return None
    return {{'subject': m.subject, 'reply': m.reply or None, 'headers': m.headers, 'data': parse(m.data)}}",
        subject = literal(subject),
        payload = literal(payload),
        headers = literal(&Value::Object(headers).to_string()),
        timeout = timeout.as_secs_f64(),
    );
    let reply = python(url, auth, &code);
    (!reply.is_null()).then_some(reply)
}

/// python3 (the venv's first, through [`tools`]) running `PRELUDE` then `main`,
/// with the URL and the credentials in its environment.
fn script(main: &str, url: &str, auth: &Auth) -> Command {
    let mut cmd = tools::command("python3");
    cmd.arg("-c")
        .arg(format!("{PRELUDE}\n{main}"))
        .env("MOTORLAB_NATS_URL", url)
        .env("MOTORLAB_NATS_AUTH", auth.connect_kwargs())
        .env("PYTHONUNBUFFERED", "1");
    cmd
}

/// Panics with [`INSTALL_PY`] when a script exited because nats-py is missing.
fn missing_nats_py(status: ExitStatus, stderr: &str) {
    if status.code() == Some(3) && stderr.contains("nats-py is not installed") {
        panic!("{}: {INSTALL_PY}", stderr.trim());
    }
}

/// Every message of the stream through an ephemeral pull consumer that starts at
/// its first message and takes no acks.
const READ_STREAM: &str = r#"
async def read(nc, js, stream):
    info = await js.stream_info(stream)
    if info.state.messages == 0:
        return []
    ci = await js.add_consumer(stream, api.ConsumerConfig(
        ack_policy=api.AckPolicy.NONE, deliver_policy=api.DeliverPolicy.ALL,
        inactive_threshold=30.0, mem_storage=True))
    sub = await js.pull_subscribe_bind(consumer=ci.name, stream=stream)
    # At least what the stream held when asked: a fetch that times out before
    # then is an error, not a shorter stream.
    last = info.state.last_seq
    out = []
    while True:
        try:
            msgs = await sub.fetch(256, timeout=5)
        except nats.errors.TimeoutError:
            got = out[-1]["seq"] if out else 0
            if got < last:
                raise RuntimeError(f"stream {stream}: the read stopped at seq {got} of {last}")
            break
        for m in msgs:
            out.append({
                "seq": m.metadata.sequence.stream,
                "subject": m.subject,
                "msg_id": (m.headers or {}).get("Nats-Msg-Id"),
                "headers": m.headers,
                "data": parse(m.data),
            })
        if msgs and msgs[-1].metadata.num_pending == 0:
            break
    return out

async def main():
    nc = await connect()
    try:
        result = await read(nc, nc.jetstream(), sys.argv[1])
    finally:
        await nc.close()
    print(json.dumps(result))

run(main)
"#;

/// Every message of the JetStream stream `stream`, in order, as nats-py reads it
/// through an ephemeral consumer from the stream's first message: one object each,
/// `{"seq": stream sequence, "subject": …, "msg_id": its Nats-Msg-Id header or
/// null, "headers": every header or null, "data": …}`, where `data` is the payload
/// parsed as JSON when it is JSON, else its text. Panics when the stream cannot be
/// read (no such stream, credentials refused: the message shows nats-py's error).
pub fn read_stream(url: &str, stream: &str, auth: &Auth) -> Vec<Value> {
    let value = run_script(
        READ_STREAM,
        url,
        auth,
        &[stream],
        &format!("reading the stream {stream}"),
    );
    serde_json::from_value(value).expect("read_stream prints a JSON list")
}

/// The last value of every key in a KV bucket (deleted keys left out).
const KV_ENTRIES: &str = r#"
async def entries(js, bucket):
    kv = await js.key_value(bucket)
    try:
        keys = await kv.keys()
    except nats.js.errors.NoKeysError:
        return {}
    out = {}
    for k in keys:
        entry = await kv.get(k)
        out[k] = parse(entry.value or b"")
    return out

async def main():
    nc = await connect()
    try:
        result = await entries(nc.jetstream(), sys.argv[1])
    finally:
        await nc.close()
    print(json.dumps(result))

run(main)
"#;

/// The KV bucket `bucket` as nats-py reads it: an object of every key's last value,
/// parsed as JSON when it is JSON, else its text; deleted and purged keys left out.
/// Panics as [`read_stream`] does.
pub fn kv_entries(url: &str, bucket: &str, auth: &Auth) -> Value {
    run_script(
        KV_ENTRIES,
        url,
        auth,
        &[bucket],
        &format!("reading the KV bucket {bucket}"),
    )
}

/// Runs one of the fixed scripts; what it printed, as JSON, or a panic headed
/// `what` with its stderr.
fn run_script(main: &str, url: &str, auth: &Auth, args: &[&str], what: &str) -> Value {
    let out = match script(main, url, auth)
        .args(args)
        .stdin(Stdio::null())
        .output()
    {
        Ok(out) => out,
        Err(e) => panic!("python3 does not run ({e}): {INSTALL_PY}"),
    };
    let stderr = String::from_utf8_lossy(&out.stderr);
    missing_nats_py(out.status, &stderr);
    assert!(
        out.status.success(),
        "nats-py failed {what} at {url} ({}):\n{stderr}",
        out.status
    );
    serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "nats-py printed no JSON {what} ({e}): {}",
            String::from_utf8_lossy(&out.stdout)
        )
    })
}

/// The subscriber's script: one JSON line per message, after a `{"ready": true}`
/// line once the subscription is flushed to the server. It ends when its stdin
/// closes (so it never outlives the test process), and with exit 2 when its
/// connection closes (it does not reconnect: a test waiting for more learns at once).
const SUBSCRIBE: &str = r#"
def emit(obj):
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()

async def main():
    closed = asyncio.Event()
    async def on_closed():
        closed.set()
    nc = await connect(closed_cb=on_closed)
    async def on_message(msg):
        emit({
            "subject": msg.subject,
            "reply": msg.reply or None,
            "headers": msg.headers,
            "data": parse(msg.data),
            "recv_unix_ms": time.time() * 1000.0,
        })
    await nc.subscribe(sys.argv[1], cb=on_message)
    await nc.flush()
    emit({"ready": True})
    stdin_closed = asyncio.get_running_loop().run_in_executor(None, sys.stdin.read)
    await asyncio.wait([stdin_closed, asyncio.ensure_future(closed.wait())],
                       return_when=asyncio.FIRST_COMPLETED)
    if closed.is_set():
        print("nats-py: the connection to %s closed" % URL, file=sys.stderr, flush=True)
        # Not sys.exit: the thread still reading stdin would hold up the exit.
        os._exit(2)
    await nc.close()

run(main, timeout=None)
"#;

/// What a [`Subscriber`]'s threads have seen.
#[derive(Debug, Default)]
struct Seen {
    ready: bool,
    /// How many of stdout and stderr have closed: at 2 the process is ending and
    /// everything it said is here.
    pipes_closed: u8,
    messages: Vec<Value>,
    /// Lines that were not JSON (none expected).
    other: Vec<String>,
    stderr: String,
}

impl Seen {
    /// Whether the process has closed both its pipes: it is ending.
    fn closed(&self) -> bool {
        self.pipes_closed == 2
    }
}

/// A nats-py process subscribed to a subject (core NATS, wildcards allowed), that
/// collects every message it receives from the moment [`Subscriber::start`]
/// returns. Each message is one JSON object: `{"subject": …, "reply": … or null,
/// "headers": {…} or null, "data": the payload as JSON when it is JSON, else its
/// text, "recv_unix_ms": the time nats-py received it, Unix milliseconds as a
/// float}`. Dropping it kills the process.
#[derive(Debug)]
pub struct Subscriber {
    child: Child,
    stdin: Option<ChildStdin>,
    seen: Arc<(Mutex<Seen>, Condvar)>,
    threads: Vec<JoinHandle<()>>,
    subject: String,
}

impl Subscriber {
    /// Starts the subscriber on `subject` at `url` and waits (up to
    /// [`READY_TIMEOUT`]) until its subscription is flushed to the server, so that
    /// no message published after this returns is missed. Panics with nats-py's
    /// error when it cannot connect or subscribe, with [`INSTALL_PY`] when nats-py
    /// is missing.
    pub fn start(url: &str, subject: &str, auth: &Auth) -> Subscriber {
        let mut child = script(SUBSCRIBE, url, auth)
            .arg(subject)
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("python3 does not run ({e}): {INSTALL_PY}"));
        let seen = Arc::new((Mutex::new(Seen::default()), Condvar::new()));
        let stdout = child.stdout.take().expect("piped stdout");
        let stderr = child.stderr.take().expect("piped stderr");
        let out_seen = Arc::clone(&seen);
        let out = std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines() {
                let Ok(line) = line else { break };
                let (lock, cvar) = &*out_seen;
                let mut seen = lock.lock().unwrap_or_else(|e| e.into_inner());
                match serde_json::from_str::<Value>(&line) {
                    Ok(v) if v["ready"] == true => seen.ready = true,
                    Ok(v) => seen.messages.push(v),
                    Err(_) => seen.other.push(line),
                }
                cvar.notify_all();
            }
            let (lock, cvar) = &*out_seen;
            lock.lock().unwrap_or_else(|e| e.into_inner()).pipes_closed += 1;
            cvar.notify_all();
        });
        let err_seen = Arc::clone(&seen);
        let err = std::thread::spawn(move || {
            let mut stderr = BufReader::new(stderr);
            let mut line = String::new();
            while stderr.read_line(&mut line).is_ok_and(|n| n > 0) {
                let (lock, cvar) = &*err_seen;
                lock.lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .stderr
                    .push_str(&line);
                cvar.notify_all();
                line.clear();
            }
            let (lock, cvar) = &*err_seen;
            lock.lock().unwrap_or_else(|e| e.into_inner()).pipes_closed += 1;
            cvar.notify_all();
        });
        let stdin = child.stdin.take();
        let mut sub = Subscriber {
            child,
            stdin,
            seen,
            threads: vec![out, err],
            subject: subject.to_string(),
        };
        sub.wait_ready();
        sub
    }

    fn wait_ready(&mut self) {
        let deadline = Instant::now() + READY_TIMEOUT;
        let (lock, cvar) = &*self.seen;
        let mut seen = lock.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if seen.ready {
                return;
            }
            if seen.closed() {
                drop(seen);
                let status = self.child.wait().expect("waiting for the subscriber");
                let stderr = lock
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .stderr
                    .clone();
                missing_nats_py(status, &stderr);
                panic!(
                    "the nats-py subscriber to {} exited ({status}) before it was ready:\n{stderr}",
                    self.subject
                );
            }
            let now = Instant::now();
            if now >= deadline {
                panic!(
                    "the nats-py subscriber to {} was not ready within {READY_TIMEOUT:?}:\n{}",
                    self.subject, seen.stderr
                );
            }
            seen = cvar
                .wait_timeout(seen, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// Waits until at least `n` messages have arrived, at most `timeout`, and returns
    /// all of them (in order of arrival); panics when the time is up or the process
    /// ended first, with what arrived and nats-py's stderr.
    pub fn wait_for(&self, n: usize, timeout: Duration) -> Vec<Value> {
        let deadline = Instant::now() + timeout;
        let (lock, cvar) = &*self.seen;
        let mut seen = lock.lock().unwrap_or_else(|e| e.into_inner());
        loop {
            if seen.messages.len() >= n {
                return seen.messages.clone();
            }
            let now = Instant::now();
            if seen.closed() || now >= deadline {
                let why = if seen.closed() {
                    "the subscriber exited".to_string()
                } else {
                    format!("{timeout:?} passed")
                };
                panic!(
                    "{why} with {} of {n} messages on {}: {:?}\nother output: {:?}\nstderr:\n{}",
                    seen.messages.len(),
                    self.subject,
                    seen.messages,
                    seen.other,
                    seen.stderr
                );
            }
            seen = cvar
                .wait_timeout(seen, deadline - now)
                .unwrap_or_else(|e| e.into_inner())
                .0;
        }
    }

    /// The messages that have arrived so far.
    pub fn received(&self) -> Vec<Value> {
        let (lock, _) = &*self.seen;
        lock.lock()
            .unwrap_or_else(|e| e.into_inner())
            .messages
            .clone()
    }
}

impl Drop for Subscriber {
    fn drop(&mut self) {
        // Closing stdin ends the script by itself; the kill makes sure.
        drop(self.stdin.take());
        let _ = self.child.kill();
        let _ = self.child.wait();
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn server(options: NatsServerBuilder, websocket: Option<u16>) -> NatsServer {
        let dir = tempfile::tempdir().unwrap();
        NatsServer {
            child: None,
            program: PathBuf::from("nats-server"),
            ports: Ports {
                client: 4222,
                http: 8222,
                websocket,
            },
            config_path: dir.path().join("c"),
            log_path: dir.path().join("l"),
            store_dir: PathBuf::from("/tmp/x/js"),
            options,
            _dir: dir,
        }
    }

    #[test]
    fn the_config_has_jetstream_monitoring_and_what_was_asked() {
        let plain = server(NatsServer::builder(), None).config();
        assert!(plain.contains("host: 127.0.0.1\nport: 4222\n"), "{plain}");
        assert!(plain.contains("http: \"127.0.0.1:8222\"\n"), "{plain}");
        assert!(plain.contains("store_dir: \"/tmp/x/js\""), "{plain}");
        assert!(!plain.contains("websocket") && !plain.contains("authorization"));

        let all = server(
            NatsServer::builder()
                .websocket(true)
                .user("bench", "s3cret")
                .user("ro", "pw"),
            Some(8080),
        )
        .config();
        assert!(
            all.contains("websocket {\n  host: 127.0.0.1\n  port: 8080\n  no_tls: true\n}"),
            "{all}"
        );
        assert!(
            all.contains(
                "users = [\n    { user: \"bench\", password: \"s3cret\" }\n    { user: \"ro\", password: \"pw\" }\n  ]"
            ),
            "{all}"
        );

        let token = server(NatsServer::builder().token("t0k"), None);
        assert!(token.config().contains("token: \"t0k\""));
        assert_eq!(token.auth(), Auth::token("t0k"));
    }

    #[test]
    fn a_port_taken_meanwhile_is_told_apart_from_other_failures() {
        // The ports the server is to bind, each in turn held by someone else.
        for taken in ["client", "http"] {
            let holder = TcpListener::bind("127.0.0.1:0").unwrap();
            let held = holder.local_addr().unwrap().port();
            let mut s = server(NatsServer::builder(), None);
            s.program = server_program();
            s.store_dir = s._dir.path().join("js");
            s.ports = Ports::free(false);
            match taken {
                "client" => s.ports.client = held,
                _ => s.ports.http = held,
            }
            assert!(s.launch().is_err(), "the {taken} port {held} was taken");
            assert!(!s.is_running());
            assert!(s.log().contains("address already in use"), "{}", s.log());
            drop(holder);
        }
    }

    #[test]
    fn free_ports_differ() {
        let p = Ports::free(true);
        let ws = p.websocket.unwrap();
        assert!(
            p.client != p.http && p.client != ws && p.http != ws,
            "{p:?}"
        );
        assert_eq!(Ports::free(false).websocket, None);
    }

    #[test]
    #[should_panic(expected = "not both")]
    fn users_and_a_token_together_are_refused() {
        NatsServer::builder().user("a", "b").token("t").start();
    }

    #[test]
    #[should_panic(expected = "a quote")]
    fn a_quote_in_a_password_is_refused() {
        NatsServer::builder().user("a", "b\"c").start();
    }

    #[test]
    fn credentials_become_nats_py_keywords() {
        let kwargs = |a: Auth| serde_json::from_str::<Value>(&a.connect_kwargs()).unwrap();
        assert_eq!(kwargs(Auth::None), serde_json::json!({}));
        assert_eq!(
            kwargs(Auth::user("u", "p")),
            serde_json::json!({"user": "u", "password": "p"})
        );
        assert_eq!(kwargs(Auth::token("t")), serde_json::json!({"token": "t"}));
    }
}
