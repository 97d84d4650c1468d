//! The daemon's memory does not grow with what WebSocket clients send (issue 12,
//! finding 8): ten clients each start a 15 MiB message; the daemon, which reads
//! nothing from clients but pongs and closes, refuses each at its frame's header
//! (4 KiB at most) instead of buffering it. Measured on the binary's own resident
//! set (`/proc/PID/status`), the WebSocket frames written by hand on raw sockets.

mod util;

use std::io::{Read, Write};
use std::net::TcpStream;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use util::repo;

/// The daemon, killed when the test ends.
struct Running(std::process::Child);

impl Drop for Running {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn rss_kib(pid: u32) -> u64 {
    let status = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .expect("VmRSS in /proc/PID/status")
}

/// A WebSocket client after its handshake (101 read).
fn ws_client(addr: &str) -> TcpStream {
    let mut s = TcpStream::connect(addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    s.set_write_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(
        s,
        "GET /ws HTTP/1.1\r\nHost: {addr}\r\nConnection: Upgrade\r\nUpgrade: websocket\r\nSec-WebSocket-Version: 13\r\nSec-WebSocket-Key: dGhlIHNhbXBsZSBub25jZQ==\r\n\r\n"
    )
    .unwrap();
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        assert_eq!(s.read(&mut byte).unwrap(), 1, "the handshake ended early");
        head.push(byte[0]);
        assert!(head.len() < 4096);
    }
    assert!(
        head.starts_with(b"HTTP/1.1 101"),
        "{}",
        String::from_utf8_lossy(&head)
    );
    s
}

#[test]
fn fifteen_mib_websocket_messages_do_not_grow_the_daemon() {
    let dir = tempfile::tempdir().unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_motorlab"))
        .args(["run", "--config"])
        .arg(repo("config/default.toml"))
        .args(["--listen", "127.0.0.1:0", "--storage"])
        .arg(dir.path())
        .env_remove("MOTORLAB_TOKEN")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let base = util::listening_address(&mut child);
    let daemon = Running(child);
    let pid = daemon.0.id();
    let addr = base.strip_prefix("http://").unwrap().to_string();
    // Warm up: one client connected and let go, so the baseline has the stream's
    // own buffers.
    drop(ws_client(&addr));
    let before = rss_kib(pid);
    const MIB: usize = 1024 * 1024;
    let payload = vec![0u8; MIB];
    let clients: Vec<_> = (0..10)
        .map(|_| {
            let addr = addr.clone();
            let payload = payload.clone();
            std::thread::spawn(move || {
                let mut s = ws_client(&addr);
                // One binary frame of 15 MiB, masked with a zero key (the payload
                // goes as is).
                let mut header = vec![0x82u8, 0x80 | 127];
                header.extend_from_slice(&((15 * MIB) as u64).to_be_bytes());
                header.extend_from_slice(&[0, 0, 0, 0]);
                let mut sent = 0usize;
                if s.write_all(&header).is_ok() {
                    for _ in 0..15 {
                        if s.write_all(&payload).is_err() {
                            break;
                        }
                        sent += MIB;
                    }
                }
                // The daemon closes: EOF or a reset, within the read timeout.
                let mut buf = [0u8; 4096];
                let since = Instant::now();
                let closed = loop {
                    match s.read(&mut buf) {
                        Ok(0) | Err(_) => break true,
                        Ok(_) if since.elapsed() < Duration::from_secs(20) => {}
                        Ok(_) => break false,
                    }
                };
                (sent, closed)
            })
        })
        .collect();
    let mut peak = before;
    let mut results = Vec::new();
    for c in clients {
        peak = peak.max(rss_kib(pid));
        results.push(c.join().unwrap());
    }
    peak = peak.max(rss_kib(pid));
    for (sent, closed) in &results {
        assert!(closed, "a client that sent {sent} bytes is still connected");
    }
    // The audit saw 15 → 168 MiB for this; a few MiB of slack for the allocator.
    let grown_mib = (peak.saturating_sub(before)) as f64 / 1024.0;
    assert!(
        grown_mib < 24.0,
        "the daemon grew by {grown_mib:.1} MiB (from {before} KiB) while clients sent 15 MiB messages"
    );
    // And it still serves.
    let mut s = TcpStream::connect(&addr).unwrap();
    s.set_read_timeout(Some(Duration::from_secs(10))).unwrap();
    write!(s, "GET /api/health HTTP/1.0\r\nHost: {addr}\r\n\r\n").unwrap();
    let mut answer = String::new();
    s.read_to_string(&mut answer).unwrap();
    assert!(
        answer.starts_with("HTTP/1.0 200") || answer.starts_with("HTTP/1.1 200"),
        "{answer}"
    );
}
