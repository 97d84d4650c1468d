//! The NATS client protocol as a lab view's browser speaks it over nats-server's
//! WebSocket listener (`--nats-ws`): the server's `INFO`, `MSG`, `HMSG`, `PING`,
//! `PONG`, `+OK` and `-ERR`, parsed from the bytes of the WebSocket's data frames,
//! and what one viewer counts.
//!
//! Key decision: the WebSocket frames are only a transport, so [`NatsParser`] is
//! fed bytes and keeps what it has not parsed yet: an operation may be split across
//! frames (nats-server cuts its writes where its buffers end, not at a message) and
//! one frame may carry several. [`NatsSession`] is the viewer's whole protocol as a
//! pure function of the bytes received and the time: it says what to send back
//! (`CONNECT`, `SUB` and `PING` after the first `INFO`, `PONG` for each `PING`), so
//! the tool's I/O loop only moves bytes, and all of it is unit-tested here.

use serde::{Deserialize, Serialize};

use crate::latency::LatencyHistogram;

/// Longest control line accepted (the `MSG …` line without its payload): nats-server's
/// own default `max_control_line`.
pub const MAX_CONTROL_LINE_BYTES: usize = 4096;
/// Largest message accepted (headers and payload): nats-server's `max_payload`
/// cannot be set above 64 MiB.
pub const MAX_MESSAGE_BYTES: usize = 64 << 20;
/// The subscription id of the viewer's one `SUB`.
pub const SID: &str = "1";

/// One operation from the server.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum NatsOp {
    /// `INFO {json}`: the server's description (the JSON as sent).
    Info(String),
    /// `MSG` or `HMSG`: a message on a subscription.
    Msg(NatsMsg),
    /// `PING`: the server checks the client (answer `PONG`).
    Ping,
    /// `PONG`: the answer to the client's `PING`.
    Pong,
    /// `+OK` (only in verbose mode, which the viewer turns off).
    Ok,
    /// `-ERR 'reason'`: the reason, quotes removed. The server usually closes the
    /// connection after it.
    Err(String),
}

/// A message: `MSG <subject> <sid> [reply] <bytes>` or `HMSG <subject> <sid>
/// [reply] <header bytes> <total bytes>`, and what followed.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NatsMsg {
    /// The subject it was published on.
    pub subject: String,
    /// The subscription it came on.
    pub sid: String,
    /// Its reply subject, if any.
    pub reply: Option<String>,
    /// The header block (`NATS/1.0\r\n…\r\n\r\n`) of an `HMSG`; `None` for a `MSG`.
    pub headers: Option<Vec<u8>>,
    /// The payload (without the headers).
    pub payload: Vec<u8>,
    /// Bytes of the whole operation on the wire: control line, headers, payload and
    /// both CRLFs.
    pub wire_bytes: usize,
}

/// What the server sent that is not the protocol.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NatsProtoError(pub String);

impl std::fmt::Display for NatsProtoError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "NATS protocol: {}", self.0)
    }
}

impl std::error::Error for NatsProtoError {}

/// The server's operations from a stream of bytes: [`NatsParser::feed`] what
/// arrives, then take [`NatsParser::next_op`] until it gives `Ok(None)` (the rest is
/// incomplete and waits for more bytes). After an error the stream cannot be read
/// on: the connection is to be dropped.
#[derive(Debug, Default, Clone)]
pub struct NatsParser {
    buf: Vec<u8>,
    /// Bytes of `buf` already parsed, dropped at the next feed (so a frame of many
    /// messages is not shifted once per message).
    pos: usize,
}

fn proto_err<T>(why: impl Into<String>) -> Result<T, NatsProtoError> {
    Err(NatsProtoError(why.into()))
}

fn parse_len(token: &str, what: &str) -> Result<usize, NatsProtoError> {
    match token.parse::<usize>() {
        Ok(n) if n <= MAX_MESSAGE_BYTES => Ok(n),
        Ok(n) => proto_err(format!(
            "{what} {n} is above the {MAX_MESSAGE_BYTES}-byte limit"
        )),
        Err(_) => proto_err(format!("{what} {token:?} is not a number")),
    }
}

impl NatsParser {
    /// An empty parser.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds bytes received.
    pub fn feed(&mut self, bytes: &[u8]) {
        if self.pos > 0 {
            self.buf.drain(..self.pos);
            self.pos = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes received and not parsed yet.
    pub fn pending_bytes(&self) -> usize {
        self.buf.len() - self.pos
    }

    /// The next complete operation; `Ok(None)` when the bytes so far end within one.
    pub fn next_op(&mut self) -> Result<Option<NatsOp>, NatsProtoError> {
        let rest = &self.buf[self.pos..];
        let Some(eol) = rest.windows(2).position(|w| w == b"\r\n") else {
            if rest.len() > MAX_CONTROL_LINE_BYTES {
                return proto_err(format!(
                    "no end of line in {} bytes (at most {MAX_CONTROL_LINE_BYTES})",
                    rest.len()
                ));
            }
            return Ok(None);
        };
        let line_len = eol + 2;
        let line = std::str::from_utf8(&rest[..eol])
            .map_err(|_| NatsProtoError("a control line that is not UTF-8".into()))?;
        let (op, args) = match line.find([' ', '\t']) {
            Some(i) => (&line[..i], line[i + 1..].trim_start_matches([' ', '\t'])),
            None => (line, ""),
        };
        // Operation names are case-insensitive in the protocol.
        let op = op.to_ascii_uppercase();
        let simple = match op.as_str() {
            "PING" => Some(NatsOp::Ping),
            "PONG" => Some(NatsOp::Pong),
            "+OK" => Some(NatsOp::Ok),
            "-ERR" => Some(NatsOp::Err(
                args.trim().trim_matches('\'').trim().to_string(),
            )),
            "INFO" => Some(NatsOp::Info(args.trim().to_string())),
            "MSG" | "HMSG" => None,
            _ => {
                let shown: String = line.chars().take(40).collect();
                return proto_err(format!("unknown operation in {shown:?}"));
            }
        };
        if let Some(op) = simple {
            self.pos += line_len;
            return Ok(Some(op));
        }
        let t: Vec<&str> = args.split_ascii_whitespace().collect();
        let (subject, sid, reply, header_len, total_len) = match (op.as_str(), t.len()) {
            ("MSG", 3) => (t[0], t[1], None, 0, parse_len(t[2], "payload size")?),
            ("MSG", 4) => (t[0], t[1], Some(t[2]), 0, parse_len(t[3], "payload size")?),
            ("HMSG", 4) => (
                t[0],
                t[1],
                None,
                parse_len(t[2], "header size")?,
                parse_len(t[3], "total size")?,
            ),
            ("HMSG", 5) => (
                t[0],
                t[1],
                Some(t[2]),
                parse_len(t[3], "header size")?,
                parse_len(t[4], "total size")?,
            ),
            _ => return proto_err(format!("{op} with {} arguments: {line:?}", t.len())),
        };
        if header_len > total_len {
            return proto_err(format!(
                "HMSG header size {header_len} above its total size {total_len}"
            ));
        }
        let wire_bytes = line_len + total_len + 2;
        if rest.len() < wire_bytes {
            return Ok(None);
        }
        let body = &rest[line_len..line_len + total_len];
        if &rest[line_len + total_len..wire_bytes] != b"\r\n" {
            return proto_err(format!(
                "{op} on {subject}: no CRLF after its {total_len} bytes"
            ));
        }
        let msg = NatsMsg {
            subject: subject.to_string(),
            sid: sid.to_string(),
            reply: reply.map(str::to_string),
            headers: (op == "HMSG").then(|| body[..header_len].to_vec()),
            payload: body[header_len..].to_vec(),
            wire_bytes,
        };
        self.pos += wire_bytes;
        Ok(Some(NatsOp::Msg(msg)))
    }
}

/// What a viewer sends once the server's `INFO` came: `CONNECT` (no `+OK`s,
/// headers on as a browser's nats.ws asks, so JetStream-published messages come as
/// `HMSG`), its one `SUB` on `subject`, and a `PING` whose `PONG` says the
/// subscription is in place.
pub fn nats_opening(subject: &str) -> String {
    format!(
        "CONNECT {{\"verbose\":false,\"pedantic\":false,\"protocol\":1,\"headers\":true,\"no_responders\":true,\"name\":\"motorlab-wsload\",\"lang\":\"rust\",\"version\":\"{}\"}}\r\nSUB {subject} {SID}\r\nPING\r\n",
        env!("CARGO_PKG_VERSION")
    )
}

/// Messages by the last token of their subject (`motorlab.<bench>.<kind>`).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct NatsKindCounts {
    /// `….samples`.
    pub samples: u64,
    /// `….status`.
    pub status: u64,
    /// `….alarm`.
    pub alarm: u64,
    /// `….experiment`.
    pub experiment: u64,
    /// Any other subject.
    pub other: u64,
}

impl NatsKindCounts {
    fn count(&mut self, subject: &str) {
        match subject.rsplit('.').next() {
            Some("samples") => self.samples += 1,
            Some("status") => self.status += 1,
            Some("alarm") => self.alarm += 1,
            Some("experiment") => self.experiment += 1,
            _ => self.other += 1,
        }
    }

    /// Adds another viewer's counts.
    pub fn add(&mut self, o: &NatsKindCounts) {
        self.samples += o.samples;
        self.status += o.status;
        self.alarm += o.alarm;
        self.experiment += o.experiment;
        self.other += o.other;
    }
}

/// What one viewer counts.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct NatsClientStats {
    /// `INFO`s received (one at the start; more when the cluster changes).
    pub infos: u64,
    /// Whether the `PONG` to the opening's `PING` came: the subscription is in place.
    pub subscribed: bool,
    /// Messages (`MSG` and `HMSG`).
    pub messages: u64,
    /// Of which `HMSG`, with headers.
    pub with_headers: u64,
    /// Messages by subject.
    pub by_kind: NatsKindCounts,
    /// Payload bytes (headers not counted).
    pub payload_bytes: u64,
    /// Every byte of the WebSocket data frames received.
    pub wire_bytes: u64,
    /// `PING`s of the server answered.
    pub pings_answered: u64,
    /// `-ERR`s received.
    pub server_errors: u64,
    /// The first `-ERR`'s reason.
    pub first_error: Option<String>,
}

/// The part of a samples message the latency reads.
#[derive(Deserialize)]
struct Stamp {
    unix_ms: Option<f64>,
}

/// One viewer's protocol: the parser, the counts, and what to answer.
#[derive(Debug, Clone)]
pub struct NatsSession {
    subject: String,
    parser: NatsParser,
    opened: bool,
    /// The counts so far.
    pub stats: NatsClientStats,
}

impl NatsSession {
    /// A viewer that will subscribe to `subject`.
    pub fn new(subject: &str) -> Self {
        Self {
            subject: subject.to_string(),
            parser: NatsParser::new(),
            opened: false,
            stats: NatsClientStats::default(),
        }
    }

    /// Takes the bytes of one WebSocket data frame received at `now_unix_ms` and
    /// returns what to send back (empty: nothing). A `….samples` message with a
    /// `unix_ms` (when the daemon sent it) records its age in `latency`. An error
    /// means the server's bytes are not NATS: drop the connection.
    pub fn on_data(
        &mut self,
        bytes: &[u8],
        now_unix_ms: f64,
        latency: &LatencyHistogram,
    ) -> Result<Vec<u8>, NatsProtoError> {
        self.stats.wire_bytes += bytes.len() as u64;
        self.parser.feed(bytes);
        let mut reply = Vec::new();
        while let Some(op) = self.parser.next_op()? {
            match op {
                NatsOp::Info(_) => {
                    self.stats.infos += 1;
                    if !self.opened {
                        self.opened = true;
                        reply.extend_from_slice(nats_opening(&self.subject).as_bytes());
                    }
                }
                NatsOp::Ping => {
                    self.stats.pings_answered += 1;
                    reply.extend_from_slice(b"PONG\r\n");
                }
                // Only the opening sends a PING.
                NatsOp::Pong => self.stats.subscribed = true,
                NatsOp::Ok => {}
                NatsOp::Err(reason) => {
                    self.stats.server_errors += 1;
                    self.stats.first_error.get_or_insert(reason);
                }
                NatsOp::Msg(m) => {
                    let s = &mut self.stats;
                    s.messages += 1;
                    s.with_headers += u64::from(m.headers.is_some());
                    s.payload_bytes += m.payload.len() as u64;
                    s.by_kind.count(&m.subject);
                    if m.subject.ends_with(".samples")
                        && let Ok(Stamp {
                            unix_ms: Some(sent),
                        }) = serde_json::from_slice::<Stamp>(&m.payload)
                    {
                        latency.record_ms(now_unix_ms - sent);
                    }
                }
            }
        }
        Ok(reply)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every operation in `bytes`, fed in pieces of `chunk` bytes.
    fn ops_in_chunks(bytes: &[u8], chunk: usize) -> Vec<NatsOp> {
        let mut p = NatsParser::new();
        let mut out = Vec::new();
        for piece in bytes.chunks(chunk) {
            p.feed(piece);
            while let Some(op) = p.next_op().unwrap() {
                out.push(op);
            }
        }
        assert_eq!(p.pending_bytes(), 0, "bytes left over");
        out
    }

    fn msg(subject: &str, reply: Option<&str>, payload: &str, wire: usize) -> NatsOp {
        NatsOp::Msg(NatsMsg {
            subject: subject.into(),
            sid: "1".into(),
            reply: reply.map(Into::into),
            headers: None,
            payload: payload.as_bytes().to_vec(),
            wire_bytes: wire,
        })
    }

    const STREAM: &str = "INFO {\"server_id\":\"N1\",\"headers\":true}\r\n\
        PONG\r\n\
        MSG motorlab.b1.samples 1 11\r\n{\"a\":\"b c\"}\r\n\
        MSG motorlab.b1.alarm 1 _INBOX.x 2\r\n{}\r\n\
        PING\r\n\
        HMSG motorlab.b1.experiment 1 30 32\r\nNATS/1.0\r\nNats-Msg-Id: e-1\r\n\r\n{}\r\n\
        -ERR 'Slow Consumer'\r\n";

    fn expected() -> Vec<NatsOp> {
        vec![
            NatsOp::Info("{\"server_id\":\"N1\",\"headers\":true}".into()),
            NatsOp::Pong,
            msg("motorlab.b1.samples", None, "{\"a\":\"b c\"}", 30 + 11 + 2),
            msg("motorlab.b1.alarm", Some("_INBOX.x"), "{}", 36 + 2 + 2),
            NatsOp::Ping,
            NatsOp::Msg(NatsMsg {
                subject: "motorlab.b1.experiment".into(),
                sid: "1".into(),
                reply: None,
                headers: Some(b"NATS/1.0\r\nNats-Msg-Id: e-1\r\n\r\n".to_vec()),
                payload: b"{}".to_vec(),
                wire_bytes: 37 + 32 + 2,
            }),
            NatsOp::Err("Slow Consumer".into()),
        ]
    }

    #[test]
    fn several_operations_in_one_frame() {
        assert_eq!(ops_in_chunks(STREAM.as_bytes(), STREAM.len()), expected());
    }

    #[test]
    fn operations_split_across_frames_anywhere() {
        // Every cut: inside a control line, inside a CRLF, inside a payload, inside
        // the headers, between the payload and its CRLF.
        for chunk in 1..40 {
            assert_eq!(
                ops_in_chunks(STREAM.as_bytes(), chunk),
                expected(),
                "chunk {chunk}"
            );
        }
    }

    #[test]
    fn a_payload_may_hold_crlf_and_operation_names() {
        let bytes = b"MSG s 1 12\r\nPING\r\nPONG\r\n\r\nPING\r\n";
        assert_eq!(
            ops_in_chunks(bytes, 5),
            [
                msg("s", None, "PING\r\nPONG\r\n", 12 + 12 + 2),
                NatsOp::Ping
            ]
        );
    }

    #[test]
    fn hmsg_with_a_reply_and_headers_only() {
        let bytes = b"HMSG a.b 7 _INBOX.r 12 12\r\nNATS/1.0\r\n\r\n\r\n";
        let ops = ops_in_chunks(bytes, 3);
        let [NatsOp::Msg(m)] = ops.as_slice() else {
            panic!("{ops:?}")
        };
        assert_eq!(m.sid, "7");
        assert_eq!(m.reply.as_deref(), Some("_INBOX.r"));
        assert_eq!(m.headers.as_deref(), Some(&b"NATS/1.0\r\n\r\n"[..]));
        assert!(m.payload.is_empty());
        assert_eq!(m.wire_bytes, bytes.len());
    }

    #[test]
    fn operation_names_are_case_insensitive_and_tabs_separate() {
        assert_eq!(
            ops_in_chunks(b"ping\r\nmsg\ts\t1\t0\r\n\r\n+OK\r\n", 4),
            [NatsOp::Ping, msg("s", None, "", 11 + 2), NatsOp::Ok]
        );
    }

    #[test]
    fn what_is_not_nats_is_an_error() {
        for bad in [
            &b"HELLO\r\n"[..],
            b"MSG s 1\r\n",
            b"MSG s 1 x\r\n",
            b"HMSG s 1 5 4\r\n",
            b"MSG s 1 2\r\nabXY",
            b"MSG s 1 99999999999\r\n",
        ] {
            let mut p = NatsParser::new();
            p.feed(bad);
            assert!(p.next_op().is_err(), "{:?}", String::from_utf8_lossy(bad));
        }
        let mut p = NatsParser::new();
        p.feed(&[b'x'; MAX_CONTROL_LINE_BYTES]);
        assert_eq!(p.next_op(), Ok(None), "a long line may still end");
        p.feed(b"xx");
        assert!(p.next_op().is_err(), "a control line too long");
    }

    #[test]
    fn an_incomplete_message_waits_and_consumes_nothing() {
        let mut p = NatsParser::new();
        p.feed(b"PING\r\nMSG s 1 4\r\nab");
        assert_eq!(p.next_op(), Ok(Some(NatsOp::Ping)));
        assert_eq!(p.next_op(), Ok(None));
        assert_eq!(p.next_op(), Ok(None));
        assert_eq!(p.pending_bytes(), 13);
        p.feed(b"cd\r");
        assert_eq!(p.next_op(), Ok(None));
        p.feed(b"\n");
        assert_eq!(p.next_op(), Ok(Some(msg("s", None, "abcd", 11 + 4 + 2))));
        assert_eq!(p.pending_bytes(), 0);
    }

    #[test]
    fn the_session_opens_after_info_answers_pings_and_counts() {
        let lat = LatencyHistogram::new();
        let mut s = NatsSession::new("motorlab.>");
        assert_eq!(s.on_data(b"INF", 0.0, &lat).unwrap(), b"");
        let opening = s.on_data(b"O {}\r\n", 0.0, &lat).unwrap();
        let opening = String::from_utf8(opening).unwrap();
        assert!(
            opening.starts_with("CONNECT {\"verbose\":false,\"pedantic\":false,\"protocol\":1,")
        );
        assert!(
            opening.ends_with("}\r\nSUB motorlab.> 1\r\nPING\r\n"),
            "{opening}"
        );
        let connect: serde_json::Value = serde_json::from_str(
            opening
                .lines()
                .next()
                .unwrap()
                .trim_start_matches("CONNECT "),
        )
        .unwrap();
        assert_eq!(connect["headers"], true);
        assert!(!s.stats.subscribed);

        let payload = "{\"type\":\"samples_minmax\",\"unix_ms\":990.5}";
        let frame = format!(
            "PONG\r\nINFO {{}}\r\nMSG motorlab.b.samples 1 {}\r\n{payload}\r\nPING\r\n\
             HMSG motorlab.b.alarm 1 12 14\r\nNATS/1.0\r\n\r\n{{}}\r\nMSG other 1 0\r\n\r\n",
            payload.len()
        );
        let reply = s.on_data(frame.as_bytes(), 1000.0, &lat).unwrap();
        assert_eq!(reply, b"PONG\r\n", "one PONG, no second opening");
        let st = &s.stats;
        assert!(st.subscribed);
        assert_eq!((st.infos, st.messages, st.with_headers), (2, 3, 1));
        assert_eq!(st.payload_bytes, payload.len() as u64 + 2);
        assert_eq!(
            st.wire_bytes,
            (3 + 6 + frame.len()) as u64,
            "every frame's bytes"
        );
        assert_eq!(
            st.by_kind,
            NatsKindCounts {
                samples: 1,
                alarm: 1,
                other: 1,
                ..Default::default()
            }
        );
        assert_eq!(st.pings_answered, 1);
        assert_eq!(lat.count(), 1);
        assert_eq!(lat.quantile_ms(0.5), Some(9.5));

        s.on_data(b"-ERR 'Authorization Violation'\r\n-ERR 'x'\r\n", 0.0, &lat)
            .unwrap();
        assert_eq!(s.stats.server_errors, 2);
        assert_eq!(
            s.stats.first_error.as_deref(),
            Some("Authorization Violation")
        );
        assert!(s.on_data(b"BOGUS\r\n", 0.0, &lat).is_err());
    }

    #[test]
    fn a_samples_message_without_a_stamp_has_no_latency() {
        let lat = LatencyHistogram::new();
        let mut s = NatsSession::new("motorlab.>");
        s.on_data(b"MSG m.b.samples 1 2\r\n{}\r\nMSG m.b.samples 1 3\r\nabc\r\nMSG m.b.status 1 13\r\n{\"unix_ms\":1}\r\n", 5.0, &lat)
            .unwrap();
        assert_eq!(s.stats.messages, 3);
        assert_eq!(lat.count(), 0, "only a samples message with unix_ms");
    }
}
