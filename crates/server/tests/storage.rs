//! The storage's guarantees (issue 12, findings 4–6), against the real daemon on
//! real SQLite files: one daemon per storage directory; a full store is loud (lost
//! samples counted, the experiment with the hole failed saying how many, 507 for
//! new experiments, health degraded) and recovers by itself when space returns; a
//! damaged database is refused at start and left byte for byte as it was.
//!
//! Every wait polls a condition with a bounded deadline.

use std::path::Path;
use std::time::{Duration, Instant};

use serde_json::Value;

mod common;

use common::{Api, Receiver, WAIT, paced, start_on};

// ---------------------------------------------------------------- finding 4

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_second_daemon_on_the_same_storage_is_refused_and_the_first_runs_on() {
    let receiver = Receiver::start().await;
    let dir = tempfile::tempdir().unwrap();
    let first = start_on(paced(&receiver.config()), dir.path())
        .await
        .unwrap();
    let api = Api::of(&first);
    let id = api
        .post_experiment(r#"{"duration_s": 3, "faults": []}"#)
        .await;
    api.wait_for(
        "the run",
        &format!("/api/experiments/{id}"),
        WAIT,
        |_, e| e["phase"] == "running",
    )
    .await;

    let second = start_on(paced(&receiver.config()), dir.path()).await;
    let message = match second {
        Ok(_) => panic!("a second daemon started on the same storage"),
        Err(e) => e.to_string(),
    };
    assert!(
        message.contains(&format!("storage directory {}", dir.path().display()))
            && message.contains("in use by another motorlab daemon")
            && message.contains(&format!("PID {}", std::process::id())),
        "{message}"
    );

    // The first one's experiment is untouched: still running, then finished, with
    // one end event.
    let (_, e) = api.get(&format!("/api/experiments/{id}")).await;
    assert_eq!(e["state"], "running", "{e}");
    let e = api
        .wait_state(id, &["finished", "failed", "stopped", "interrupted"])
        .await;
    assert_eq!(e["state"], "finished", "{e}");
    receiver
        .wait_for("the webhook of the end", WAIT, |r| r.ends_of(id) >= 1)
        .await;
    first.shutdown().await.unwrap();
    assert_eq!(receiver.ends_of(id), 1, "one end event per experiment");

    // Once it has stopped, the storage is free again.
    let again = start_on(paced(""), dir.path()).await.unwrap();
    again.shutdown().await.unwrap();
}

// ---------------------------------------------------------------- finding 5

/// What makes the store full, and frees it again.
enum Filler {
    /// `[storage] max_bytes`, and a ballast table in the database the test deletes.
    Limit,
    /// A small tmpfs mounted for the storage (root only), and a ballast file.
    Tmpfs,
}

async fn full_store_is_loud_and_recovers(filler: Filler) {
    let outer = tempfile::tempdir().unwrap();
    let dir = outer.path().join("storage");
    std::fs::create_dir_all(&dir).unwrap();
    let ballast = dir.join("ballast");
    let extra = match filler {
        Filler::Limit => "[storage]\nmax_bytes = 1048576\n".to_string(),
        Filler::Tmpfs => {
            let ok = std::process::Command::new("mount")
                .args(["-t", "tmpfs", "-o", "size=3m", "tmpfs"])
                .arg(&dir)
                .status()
                .unwrap()
                .success();
            assert!(ok, "mount a tmpfs for the storage");
            String::new()
        }
    };
    // Unmounted however the test ends.
    struct Unmount(std::path::PathBuf, bool);
    impl Drop for Unmount {
        fn drop(&mut self) {
            if self.1 {
                let _ = std::process::Command::new("umount")
                    .arg("-l")
                    .arg(&self.0)
                    .status();
            }
        }
    }
    let _unmount = Unmount(dir.clone(), matches!(filler, Filler::Tmpfs));

    // The run's end event comes while the store is full: it must still arrive.
    let receiver = Receiver::start().await;
    let server = start_on(
        common::setup(&format!("{extra}\n{}", receiver.config())),
        &dir,
    )
    .await
    .unwrap();
    let api = Api::of(&server);
    let db = server.daemon.store.path().to_path_buf();
    match filler {
        Filler::Limit => {
            // Half the limit in ballast rows, written beside the daemon (WAL).
            let c = rusqlite::Connection::open(&db).unwrap();
            c.busy_timeout(Duration::from_secs(10)).unwrap();
            c.execute_batch(
                "CREATE TABLE ballast (x BLOB);
                 INSERT INTO ballast SELECT zeroblob(4000) FROM generate_series(1, 128);",
            )
            .unwrap_or_else(|_| {
                // No generate_series in this SQLite: one row at a time.
                for _ in 0..128 {
                    c.execute("INSERT INTO ballast VALUES (zeroblob(4000))", [])
                        .unwrap();
                }
            });
        }
        Filler::Tmpfs => {
            // Leave about 1.5 MiB for the database.
            std::fs::write(&ballast, vec![0u8; 1536 * 1024]).unwrap();
        }
    }

    // A long accelerated run: far more ticks than fit (two hours, about 2 MB).
    let id = api
        .post_experiment(r#"{"duration_s": 7200, "faults": []}"#)
        .await;
    let st = api
        .wait_for(
            "samples lost and the run over",
            "/api/status",
            WAIT,
            |_, s| s["storage"]["samples_lost"].as_u64() > Some(0) && s["experiment"].is_null(),
        )
        .await;
    assert_eq!(st["storage"]["writable"], false, "{st}");
    let metrics = api.text("/metrics").await;
    let lost_metric: f64 = metrics
        .lines()
        .find_map(|l| l.strip_prefix("motorlab_storage_samples_lost_total "))
        .expect("the lost samples in /metrics")
        .parse()
        .unwrap();
    assert!(lost_metric > 0.0, "{metrics}");

    let (status, health) = api.get("/api/health").await;
    assert_eq!(
        (status, &health["status"]),
        (503, &Value::from("degraded")),
        "{health}"
    );
    let (status, refused) = api
        .send(
            "POST",
            "/api/experiments",
            Some(r#"{"duration_s": 1, "faults": []}"#),
        )
        .await;
    assert_eq!(status, 507, "{refused}");
    let message = refused["message"].as_str().unwrap();
    assert!(message.contains(&dir.display().to_string()), "{message}");

    // Space returns: recording resumes by itself.
    match filler {
        Filler::Limit => {
            let c = rusqlite::Connection::open(&db).unwrap();
            c.busy_timeout(Duration::from_secs(10)).unwrap();
            c.execute_batch("DELETE FROM ballast;").unwrap();
        }
        Filler::Tmpfs => std::fs::remove_file(&ballast).unwrap(),
    }
    api.wait_for("health ok again", "/api/health", WAIT, |status, h| {
        status == 200 && h["status"] == "ok"
    })
    .await;

    // The run with the hole: failed, saying how many of how many are missing, not
    // scored; its end, which may have waited for space, has landed.
    let e = api
        .wait_state(id, &["failed", "finished", "stopped", "interrupted"])
        .await;
    assert_eq!(e["state"], "failed", "{e}");
    assert!(e["score"].is_null(), "no score for a run with a hole: {e}");
    let message = e["message"].as_str().unwrap();
    let (n, m) = message
        .split_once(" samples could not be recorded")
        .and_then(|(head, _)| head.split_once(" of "))
        .map(|(n, m)| (n.parse::<u64>().unwrap(), m.parse::<u64>().unwrap()))
        .unwrap_or_else(|| panic!("no count in {message:?}"));
    assert!(n > 0 && n <= m, "{message}");
    assert_eq!(
        e["samples"].as_u64().unwrap() + n,
        m,
        "recorded + lost = all: {e}"
    );
    // Its end event, queued while the outbox could not be written, waited in memory
    // and was sent once space returned: once.
    receiver
        .wait_for(
            "the end event of the run with the hole at its webhook",
            WAIT,
            |r| r.ends_of(id) >= 1,
        )
        .await;

    // A new run records whole.
    let id = api
        .post_experiment(r#"{"duration_s": 2, "faults": []}"#)
        .await;
    let e = api
        .wait_state(id, &["failed", "finished", "stopped", "interrupted"])
        .await;
    assert_eq!(e["state"], "finished", "{e}");
    let ticks = e["score"]["ticks"].as_u64().unwrap();
    assert!(ticks > 0);
    assert_eq!(
        e["samples"].as_u64(),
        Some(ticks),
        "every row of the new run: {e}"
    );
    let st = api.get("/api/status").await.1;
    assert_eq!(st["storage"]["writable"], true, "{st}");
    assert_eq!(st["webhooks"]["stats"]["unwritten"], 0, "{st}");
    assert_eq!(st["webhooks"]["stats"]["lost"], 0, "{st}");
    server.shutdown().await.unwrap();
    assert_eq!(receiver.ends_of(id), 1, "one end event per experiment");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_store_at_its_size_limit_is_loud_and_recovers_by_itself() {
    full_store_is_loud_and_recovers(Filler::Limit).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_disk_is_loud_and_recovers_by_itself() {
    if !motorlab_testkit::privileges::may_mount() {
        eprintln!(
            "skipped: mounting a tmpfs needs CAP_SYS_ADMIN (the size-limit test covers the same path)"
        );
        return;
    }
    full_store_is_loud_and_recovers(Filler::Tmpfs).await;
}

// ---------------------------------------------------------------- finding 6

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_damaged_database_is_refused_and_left_untouched() {
    let dir = tempfile::tempdir().unwrap();
    // An accelerated hour: pages enough that one in the middle holds ticks.
    let server = start_on(common::setup(""), dir.path()).await.unwrap();
    let api = Api::of(&server);
    let id = api
        .post_experiment(r#"{"duration_s": 3600, "faults": []}"#)
        .await;
    api.wait_state(id, &["finished"]).await;
    let db = server.daemon.store.path().to_path_buf();
    server.shutdown().await.unwrap();
    {
        // Everything into the main file, so the damage below is all there is.
        let c = rusqlite::Connection::open(&db).unwrap();
        c.busy_timeout(Duration::from_secs(10)).unwrap();
        c.query_row("PRAGMA wal_checkpoint(TRUNCATE)", [], |_| Ok(()))
            .unwrap();
    }
    let mut bytes = std::fs::read(&db).unwrap();
    let page = 4096;
    let pages = bytes.len() / page;
    assert!(pages > 20, "a database of {pages} pages");
    // A page in the middle (a samples page), garbage; the header stays valid.
    let at = (pages / 2) * page;
    for (i, b) in bytes[at..at + page].iter_mut().enumerate() {
        *b = (i as u8).wrapping_mul(37) ^ 0x5a;
    }
    std::fs::write(&db, &bytes).unwrap();

    let refused = start_on(common::setup(""), dir.path()).await;
    let message = match refused {
        Ok(_) => panic!("a daemon started on a damaged database"),
        Err(e) => e.to_string(),
    };
    assert!(
        message.contains(&db.display().to_string()) && message.contains("damaged"),
        "{message}"
    );
    assert!(
        message.contains("restore a backup") || message.contains("move it aside"),
        "{message}"
    );
    assert_eq!(std::fs::read(&db).unwrap(), bytes, "not a byte written");
}

// ------------------------------------------------- finding 5: state changes

/// An end that could not be written is kept and retried until it lands: the
/// experiment never stays `running` for the rest of the daemon's life.
fn an_end_that_cannot_be_written_lands_when_space_returns(filler: Filler) {
    use motorlab_server::model::ExperimentState;
    use motorlab_server::store::{NewExperiment, Store};
    let outer = tempfile::tempdir().unwrap();
    let dir = outer.path().join("storage");
    std::fs::create_dir_all(&dir).unwrap();
    struct Unmount(std::path::PathBuf, bool);
    impl Drop for Unmount {
        fn drop(&mut self) {
            if self.1 {
                let _ = std::process::Command::new("umount")
                    .arg("-l")
                    .arg(&self.0)
                    .status();
            }
        }
    }
    let tmpfs = matches!(filler, Filler::Tmpfs);
    if tmpfs {
        let ok = std::process::Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
            .arg(&dir)
            .status()
            .unwrap()
            .success();
        assert!(ok, "mount a tmpfs for the storage");
    }
    let _unmount = Unmount(dir.clone(), tmpfs);
    let opened = Store::open_limited(&dir, (!tmpfs).then_some(256 * 1024)).unwrap();
    let (store, recorder) = (opened.store, opened.recorder);
    let id = recorder
        .create(NewExperiment {
            name: None,
            schedule: serde_json::json!({"duration_s": 1}),
            provenance: serde_json::json!({}),
        })
        .unwrap();
    recorder.started(id);
    assert!(recorder.flush(WAIT));
    // No room left at all.
    let ballast = dir.join("ballast");
    if tmpfs {
        let chunk = vec![0u8; 64 * 1024];
        let mut f = std::fs::File::create(&ballast).unwrap();
        use std::io::Write as _;
        for _ in 0..64 {
            if f.write_all(&chunk).and_then(|()| f.sync_all()).is_err() {
                break;
            }
        }
    } else {
        let c = rusqlite::Connection::open(store.path()).unwrap();
        c.busy_timeout(Duration::from_secs(10)).unwrap();
        c.execute_batch("CREATE TABLE ballast (x BLOB);").unwrap();
        for _ in 0..80 {
            c.execute("INSERT INTO ballast VALUES (zeroblob(4000))", [])
                .unwrap();
        }
    }
    // An end with a long message: it needs pages the store cannot have.
    let message = "x".repeat(100_000);
    recorder.ended(id, ExperimentState::Finished, Some(message.clone()));
    let since = Instant::now();
    while recorder.pending_changes() == 0 {
        assert!(
            since.elapsed() < WAIT,
            "the end was written on a full store?"
        );
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(recorder.failing().is_some());
    assert_eq!(
        store.get(id).unwrap().unwrap().state,
        ExperimentState::Running
    );

    // Space returns: the end lands by itself, and the store says it writes again.
    if tmpfs {
        std::fs::remove_file(&ballast).unwrap();
    } else {
        let c = rusqlite::Connection::open(store.path()).unwrap();
        c.busy_timeout(Duration::from_secs(10)).unwrap();
        c.execute_batch("DROP TABLE ballast;").unwrap();
    }
    let since = Instant::now();
    loop {
        let row = store.get(id).unwrap().unwrap();
        if row.state == ExperimentState::Finished && recorder.failing().is_none() {
            assert_eq!(row.message.as_deref(), Some(message.as_str()));
            break;
        }
        assert!(
            since.elapsed() < WAIT,
            "the end never landed: {:?}, pending {}",
            row.state,
            recorder.pending_changes()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(recorder.pending_changes(), 0);
}

#[test]
fn an_end_that_cannot_be_written_lands_once_the_size_limit_allows() {
    an_end_that_cannot_be_written_lands_when_space_returns(Filler::Limit);
}

#[test]
fn an_end_that_cannot_be_written_lands_once_the_disk_has_room() {
    if !motorlab_testkit::privileges::may_mount() {
        eprintln!(
            "skipped: mounting a tmpfs needs CAP_SYS_ADMIN (the size-limit test covers the same path)"
        );
        return;
    }
    an_end_that_cannot_be_written_lands_when_space_returns(Filler::Tmpfs);
}

// ------------------------------------------------------- finding 4: the card

/// A daemon whose card's device node another process holds (`flock(1)` here,
/// exactly the lock a running daemon takes) is refused before it writes anything:
/// the message names the card's node and the holder's PID, and the storage
/// directory gets no database. A regular file stands in for `/dev/comedi0`: the
/// lock is taken before libcomedi opens the node, and `flock` works the same on both.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_card_held_by_another_process_is_refused_before_anything_is_written() {
    use std::io::BufRead;

    let dir = tempfile::tempdir().unwrap();
    let node = dir.path().join("comedi0");
    std::fs::write(&node, b"").unwrap();
    let mut holder = std::process::Command::new("flock")
        .arg("--exclusive")
        .arg(&node)
        .args(["-c", "echo locked; cat"])
        .stdin(std::process::Stdio::piped())
        .stdout(std::process::Stdio::piped())
        .spawn()
        .expect("flock(1) from util-linux");
    // The holder says so once the lock is its own.
    let mut line = String::new();
    std::io::BufReader::new(holder.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    assert_eq!(line.trim(), "locked");

    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/pci6229.toml");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("\"/dev/comedi0\"", &format!("{node:?}"))
        .replace("priority = 80", "")
        .replace("lock_memory = true", "lock_memory = false");
    let setup = motorlab_config::parse(&text, &path).unwrap();
    let storage = dir.path().join("storage");
    std::fs::create_dir(&storage).unwrap();
    let refused = start_on(setup, &storage).await;
    let _ = holder.kill();
    let _ = holder.wait();
    let message = match refused {
        Ok(_) => panic!("a daemon started on a card another process holds"),
        Err(e) => e.to_string(),
    };
    assert!(
        message.contains(&format!("card {} is in use", node.display()))
            && message.contains(&format!("PID {}", holder.id())),
        "{message}"
    );
    assert!(
        !storage.join("motorlab.sqlite3").exists(),
        "the refused daemon created its database"
    );
}
