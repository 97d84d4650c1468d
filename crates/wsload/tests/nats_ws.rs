//! End-to-end: `motorlab-wsload --nats-ws` against a real nats-server (Debian's,
//! started by `motorlab_testkit::nats` on loopback ports with its WebSocket
//! listener), with the messages published by nats-py, an independent client: core
//! messages, a JetStream message with headers (delivered as `HMSG`), and one large
//! enough to come in several pieces. The tool's JSON report must count each of them
//! once per viewer, and sample nats-server's CPU and RSS.

mod common;

use std::time::Duration;

use common::{Tool, json_of};

use motorlab_testkit::nats::{self, Auth, NatsServer};

/// How long the tool may take past its `--seconds` (its grace is 2 s).
const SLACK: Duration = Duration::from_secs(20);

#[test]
fn viewers_count_every_message_of_a_real_nats_server() {
    let server = NatsServer::builder().websocket(true).start();
    let ws = server.ws_url().unwrap();
    let server_pid = server.pid().unwrap().to_string();
    let tool = Tool::start(&[
        "--nats-ws",
        &ws,
        "--clients",
        "3",
        // The window must hold the subscriptions, python's start and the
        // publishing; 10 s leaves a loaded machine room (it ran in 4 idle).
        "--seconds",
        "10",
        "--also-pid",
        &server_pid,
        "--json",
    ]);
    server.wait_subscribed("motorlab.>", 3, Duration::from_secs(20));
    nats::python(
        &server.url(),
        &Auth::None,
        "
        await js.add_stream(name='motorlab_events', subjects=['motorlab.*.alarm'])
        for i in range(5):
            body = {'type': 'samples_minmax', 'unix_ms': time.time() * 1000.0}
            await nc.publish('motorlab.b1.samples', json.dumps(body).encode())
        await js.publish('motorlab.b1.alarm', b'{}', headers={'Nats-Msg-Id': 'a-1'})
        await nc.publish('motorlab.b1.status', b'x' * 300000)
        await nc.publish('elsewhere.b1.status', b'not for the viewers')
        ",
    );
    let (code, out, err) = tool.finish(Duration::from_secs(10) + SLACK);
    assert_eq!(code, Some(0), "stderr: {err}");
    let r = json_of(&out);
    assert_eq!(r["connect"]["connected"], 3, "{r}");
    assert_eq!(r["subscribed"], 3, "{r}");
    let m = &r["messages"];
    assert_eq!(m["total"], 3 * 7, "{r}");
    assert_eq!(
        (m["per_client_min"].clone(), m["per_client_max"].clone()),
        (7.into(), 7.into())
    );
    assert_eq!(m["by_kind"]["samples"], 15, "{r}");
    assert_eq!(m["by_kind"]["alarm"], 3, "{r}");
    assert_eq!(m["by_kind"]["status"], 3, "{r}");
    assert_eq!(
        m["with_headers"], 3,
        "the JetStream message comes as HMSG: {r}"
    );
    assert!(
        r["bytes"]["payload_total"].as_u64().unwrap() >= 3 * 300_000,
        "{r}"
    );
    assert_eq!(r["samples_latency_ms"]["frames"], 15, "{r}");
    assert_eq!(r["server_errors"]["clients"], 0, "{r}");
    assert_eq!(r["disconnects"]["disconnected"], 0, "{r}");
    let p = &r["processes"][0];
    assert_eq!(p["name"], "nats-server", "{r}");
    assert_eq!(p["role"], "also-pid", "{r}");
    assert!(p["samples"].as_u64().unwrap() >= 2, "{r}");
}

#[test]
fn no_viewers_only_samples_the_processes() {
    let server = NatsServer::builder().websocket(true).start();
    let ws = server.ws_url().unwrap();
    let pid = server.pid().unwrap().to_string();
    let (code, out, err) = Tool::start(&[
        "--nats-ws",
        &ws,
        "--clients",
        "0",
        "--seconds",
        "1",
        "--pid",
        &pid,
    ])
    .finish(Duration::from_secs(1) + SLACK);
    assert_eq!(code, Some(0), "stderr: {err}");
    assert!(
        out.contains("viewers     0 requested: 0 connected"),
        "{out}"
    );
    assert!(
        out.contains(&format!("process     nats-server pid {pid} (pid): CPU avg")),
        "{out}"
    );
}

#[test]
fn nats_options_are_refused_outside_their_mode() {
    for args in [
        &["--subject", "motorlab.>"][..],
        &["--also-pid", "1"],
        &["--nats-ws", "ws://127.0.0.1:1", "--slow", "1"],
        &[
            "--nats-ws",
            "ws://127.0.0.1:1",
            "--url",
            "ws://127.0.0.1:2/ws",
        ],
        &["--nats-ws", "http://127.0.0.1:1"],
        &["--nats-ws", "ws://127.0.0.1:1", "--subject", "a b"],
    ] {
        let (code, out, err) = Tool::start(args).finish(SLACK);
        assert_eq!(code, Some(1), "{args:?}: {out}");
        assert!(
            err.starts_with("motorlab-wsload: error: ") && err.lines().count() == 1,
            "{args:?}: {err}"
        );
    }
}
