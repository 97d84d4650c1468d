//! `motorlab_testkit::nats` against a real nats-server and nats-py: JetStream's
//! deduplication as the reader sees it, a stream and a KV bucket kept across a
//! restart, credentials refused with the server's own words, a subscriber that
//! misses nothing published after it starts. Every wait is for a condition.

use std::time::{Duration, SystemTime, UNIX_EPOCH};

use motorlab_testkit::nats::{self, Auth, NatsServer, Subscriber};
use serde_json::{Value, json};

/// What a panic said.
fn panic_message(f: impl FnOnce() + std::panic::UnwindSafe) -> String {
    let payload = std::panic::catch_unwind(f).expect_err("it panics");
    payload
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| payload.downcast_ref::<&str>().map(|s| s.to_string()))
        .unwrap_or_default()
}

#[test]
fn a_message_published_twice_with_one_msg_id_is_read_once() {
    let server = NatsServer::start();
    assert!(
        server.url().starts_with("nats://127.0.0.1:"),
        "{}",
        server.url()
    );
    assert_eq!(server.ws_url(), None);
    let acks = nats::python(
        &server.url(),
        &Auth::None,
        r#"
        await js.add_stream(name="EVENTS", subjects=["motorlab.>"])
        acks = []
        for subject, msg_id, data in [
            ("motorlab.alarm", "alarm-1", b'{"kind": "abrupt", "value": 0.5}'),
            ("motorlab.alarm", "alarm-1", b'{"kind": "abrupt", "value": 0.5}'),
            ("motorlab.note", None, b"not json"),
        ]:
            headers = {"Nats-Msg-Id": msg_id} if msg_id else None
            ack = await js.publish(subject, data, headers=headers)
            acks.append([ack.seq, bool(ack.duplicate)])
        return acks
        "#,
    );
    assert_eq!(acks, json!([[1, false], [1, true], [2, false]]));

    let msgs = nats::read_stream(&server.url(), "EVENTS", &Auth::None);
    assert_eq!(msgs.len(), 2, "{msgs:?}");
    assert_eq!(msgs[0]["seq"], 1);
    assert_eq!(msgs[0]["subject"], "motorlab.alarm");
    assert_eq!(msgs[0]["msg_id"], "alarm-1");
    assert_eq!(msgs[0]["headers"]["Nats-Msg-Id"], "alarm-1");
    assert_eq!(msgs[0]["data"], json!({"kind": "abrupt", "value": 0.5}));
    assert_eq!(msgs[1]["seq"], 2);
    assert_eq!(msgs[1]["msg_id"], Value::Null);
    assert_eq!(msgs[1]["data"], "not json");

    // The server's own account of the stream agrees.
    let stream = server.stream("EVENTS").expect("/jsz lists the stream");
    assert_eq!(stream["state"]["messages"], 2, "{stream}");
    assert_eq!(stream["config"]["storage"], "file", "{stream}");
    assert_eq!(server.stream("NOSUCH"), None);

    // An empty stream reads as nothing; a missing one fails with nats-py's words.
    nats::python(
        &server.url(),
        &Auth::None,
        "await js.add_stream(name='EMPTY', subjects=['empty.>'])",
    );
    assert_eq!(
        nats::read_stream(&server.url(), "EMPTY", &Auth::None),
        Vec::<Value>::new()
    );
    let url = server.url();
    let err = panic_message(|| {
        nats::read_stream(&url, "NOSUCH", &Auth::None);
    });
    assert!(
        err.contains("reading the stream NOSUCH") && err.contains("stream not found"),
        "{err}"
    );
}

#[test]
fn stop_and_restart_keep_the_stream_and_the_bucket() {
    let mut server = NatsServer::builder().websocket(true).start();
    let (url, ws, monitor) = (server.url(), server.ws_url(), server.monitor_url());
    let ws_port: u16 = ws
        .as_deref()
        .and_then(|u| u.strip_prefix("ws://127.0.0.1:"))
        .and_then(|p| p.parse().ok())
        .expect("a ws:// URL on loopback");
    assert_eq!(server.monitor_json("/varz")["websocket"]["port"], ws_port);
    nats::python(
        &url,
        &Auth::None,
        r#"
        await js.add_stream(name="EVENTS", subjects=["motorlab.>"])
        for i in range(3):
            await js.publish("motorlab.tick", json.dumps({"i": i}).encode(),
                             headers={"Nats-Msg-Id": "tick-%d" % i})
        kv = await js.create_key_value(bucket="STATE")
        await kv.put("mode", b'"running"')
        await kv.put("speed", b'{"rpm": 1500}')
        await kv.put("speed", b'{"rpm": 1200}')
        await kv.put("gone", b"1")
        await kv.delete("gone")
        "#,
    );
    let expected_kv = json!({"mode": "running", "speed": {"rpm": 1200}});
    assert_eq!(nats::kv_entries(&url, "STATE", &Auth::None), expected_kv);

    let pid = server.pid().expect("it runs");
    server.stop();
    assert!(!server.is_running());
    assert_eq!(server.pid(), None);
    assert!(
        server.log().contains("Server Exiting") || server.log().contains("Shutdown"),
        "SIGTERM shut it down gracefully:\n{}",
        server.log()
    );
    assert!(server.store_dir().join("jetstream").is_dir());
    server.stop(); // stopping a stopped server is nothing

    server.restart();
    assert!(server.is_running());
    assert_ne!(server.pid(), Some(pid));
    assert_eq!(
        (server.url(), server.ws_url(), server.monitor_url()),
        (url.clone(), ws, monitor),
        "the same ports"
    );
    let msgs = nats::read_stream(&url, "EVENTS", &Auth::None);
    let data: Vec<&Value> = msgs.iter().map(|m| &m["data"]).collect();
    assert_eq!(data, [&json!({"i": 0}), &json!({"i": 1}), &json!({"i": 2})]);
    assert_eq!(nats::kv_entries(&url, "STATE", &Auth::None), expected_kv);
    assert_eq!(server.jsz()["streams"], 2, "EVENTS and KV_STATE");
    assert_eq!(
        server.log().matches("Starting nats-server").count(),
        2,
        "one log over both runs"
    );
}

#[test]
fn a_wrong_token_is_refused_with_the_servers_words() {
    let server = NatsServer::builder().token("good-token").start();
    assert_eq!(server.auth(), Auth::token("good-token"));
    let url = server.url();
    nats::python(
        &url,
        &server.auth(),
        "await js.add_stream(name='EVENTS', subjects=['motorlab.>'])",
    );
    assert_eq!(
        nats::read_stream(&url, "EVENTS", &server.auth()),
        Vec::<Value>::new()
    );
    for wrong in [Auth::token("bad-token"), Auth::None] {
        let err = panic_message(|| {
            nats::read_stream(&url, "EVENTS", &wrong);
        });
        assert!(
            err.contains("could not connect") && err.contains("Authorization Violation"),
            "{wrong:?}: {err}"
        );
    }
}

#[test]
fn a_wrong_password_is_refused() {
    let server = NatsServer::builder()
        .user("bench", "s3cret")
        .user("viewer", "other")
        .start();
    assert_eq!(server.auth(), Auth::user("bench", "s3cret"));
    let url = server.url();
    assert_eq!(
        nats::try_python(&url, &Auth::user("viewer", "other"), "return 1"),
        Ok(json!(1))
    );
    let err = nats::try_python(&url, &Auth::user("bench", "wrong"), "return 1").unwrap_err();
    assert!(err.contains("Authorization Violation"), "{err}");
}

#[test]
fn the_subscriber_receives_what_is_published_after_it_started() {
    let server = NatsServer::builder().user("bench", "s3cret").start();
    let auth = server.auth();
    let sub = Subscriber::start(&server.url(), "motorlab.>", &auth);
    assert!(sub.received().is_empty());
    let before_ms = SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .unwrap()
        .as_secs_f64()
        * 1000.0;
    nats::python(
        &server.url(),
        &auth,
        r#"
        await nc.publish("other.subject", b"{}")
        await nc.publish("motorlab.state", b'{"rpm": 1500}', headers={"Motorlab-Kind": "state"})
        await nc.publish("motorlab.log", b"plain text")
        "#,
    );
    let msgs = sub.wait_for(2, Duration::from_secs(20));
    assert_eq!(msgs.len(), 2, "{msgs:?}");
    assert_eq!(msgs[0]["subject"], "motorlab.state");
    assert_eq!(msgs[0]["data"], json!({"rpm": 1500}));
    assert_eq!(msgs[0]["headers"]["Motorlab-Kind"], "state");
    assert_eq!(msgs[1]["subject"], "motorlab.log");
    assert_eq!(msgs[1]["data"], "plain text");
    assert_eq!(msgs[1]["headers"], Value::Null);
    let recv = msgs[0]["recv_unix_ms"].as_f64().expect("a float");
    assert!(
        recv >= before_ms - 1000.0 && recv < before_ms + 60_000.0,
        "{recv} vs {before_ms}"
    );

    // A subscriber the server refuses fails at once, with the server's words.
    let mut server = server;
    let url = server.url();
    let err = panic_message(move || {
        Subscriber::start(&url, "motorlab.>", &Auth::user("bench", "wrong"));
    });
    assert!(err.contains("Authorization Violation"), "{err}");

    // One whose server went away says so instead of waiting out the timeout.
    server.stop();
    let err = panic_message(std::panic::AssertUnwindSafe(|| {
        sub.wait_for(3, Duration::from_secs(60));
    }));
    assert!(
        err.contains("the subscriber exited with 2 of 3") && err.contains("connection to"),
        "{err}"
    );
    assert_eq!(sub.received().len(), 2);
}
