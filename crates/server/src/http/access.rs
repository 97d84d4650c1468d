//! Who may talk to the daemon, judged before anything else: the `Host` a request
//! names, the `Origin` (and `Sec-Fetch-Site`) a browser sends, the `Content-Type`
//! of a change.
//!
//! The key decision: a web page open on the bench PC is an attacker on loopback.
//! Closed CORS only keeps it from *reading* answers; it could still *send* a POST
//! that queues a run (a form, or `fetch` in `no-cors` mode, may send
//! `text/plain`, form-urlencoded or multipart bodies without a preflight), and
//! through a rebinding DNS name (`evil.example` first resolving to the attacker,
//! then to 127.0.0.1) it could even read them. So, for every request, REST and
//! `/ws` alike:
//!
//! - **Host** (421 `misdirected_request`): the authority must be the daemon's own:
//!   `localhost`, `127.0.0.1`, `[::1]` or its listen address, on its port, or a
//!   name of `[server] allowed_hosts`. Listening on every address (`0.0.0.0`,
//!   `[::]`, which needs a token), any IP literal on the daemon's port is accepted
//!   too: an address cannot be rebound, only a name can, and the daemon cannot
//!   know the names users give the machine, so those go in `allowed_hosts`. A
//!   request without any authority (HTTP/1.0) is not from a browser and passes.
//! - **Origin** (403 `forbidden_origin`): a change (any method but GET, HEAD,
//!   OPTIONS) or a WebSocket upgrade that carries `Origin` needs an origin whose
//!   host passes the rule above, or one listed in `[server] allowed_origins`;
//!   `Sec-Fetch-Site: cross-site` or `same-site` needs such an `Origin` too. The
//!   origin is compared with the daemon's own names, never with the request's
//!   `Host` (which the attacker chooses).
//! - **Content-Type** (415 `unsupported_media_type`): POST, PUT, PATCH and DELETE
//!   with a body need `application/json` (parameters such as `; charset=utf-8`
//!   allowed), a type no page can send cross-origin without a preflight, which
//!   closed CORS refuses. A change without a body (stop, apply, retry) may omit
//!   `Content-Type`, as the dashboard does; any other type is refused, empty body
//!   or not. A bodiless cross-origin POST still carries `Origin` (every current
//!   browser sends it on POST), so the origin rule stops it.

use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;

use axum::extract::{Request, State};
use axum::http::{Method, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use motorlab_config::ServerSection;

use crate::http::error::ApiError;

/// The media type every request body must have.
pub const JSON: &str = "application/json";

/// The daemon's own names and the configured exceptions.
#[derive(Debug, Clone)]
pub struct Access {
    /// The port it listens on (the real one, also for `--listen 127.0.0.1:0`).
    port: u16,
    /// The address it listens on.
    ip: IpAddr,
    /// `[server] allowed_hosts`, lower case.
    hosts: Vec<String>,
    /// `[server] allowed_origins`, as written.
    origins: Vec<String>,
}

impl Access {
    /// The rules for a daemon listening on `addr` with `server`'s lists.
    pub fn new(addr: SocketAddr, server: &ServerSection) -> Self {
        Self {
            port: addr.port(),
            ip: addr.ip(),
            hosts: server
                .allowed_hosts
                .iter()
                .map(|h| h.to_ascii_lowercase())
                .collect(),
            origins: server.allowed_origins.clone(),
        }
    }

    /// Whether `authority` (a `Host` value: `name`, `name:port`, `[v6]:port`)
    /// names this daemon; `default_port` is the scheme's (80 for http).
    pub fn host_allowed(&self, authority: &str, default_port: u16) -> bool {
        let Ok(a) = authority.parse::<axum::http::uri::Authority>() else {
            return false;
        };
        // Userinfo has no place in a Host header.
        if a.as_str().contains('@') {
            return false;
        }
        let host = a.host().to_ascii_lowercase();
        let host = host.strip_suffix('.').unwrap_or(&host);
        let port = a.port_u16().unwrap_or(default_port);
        for entry in &self.hosts {
            let matches = match entry.rsplit_once(':') {
                // `[::1]` alone has colons but no port after the bracket.
                Some((h, p)) if !entry.ends_with(']') => {
                    h == host && p.parse::<u16>().is_ok_and(|p| p == port)
                }
                _ => entry == host && port == self.port,
            };
            if matches {
                return true;
            }
        }
        if port != self.port {
            return false;
        }
        if matches!(host, "localhost" | "127.0.0.1" | "[::1]") {
            return true;
        }
        let literal: Option<IpAddr> = match host.strip_prefix('[') {
            Some(v6) => v6.strip_suffix(']').and_then(|v| v.parse().ok()),
            None => host.parse().ok(),
        };
        match literal {
            Some(ip) if self.ip.is_unspecified() => !ip.is_unspecified(),
            Some(ip) => ip == self.ip,
            None => false,
        }
    }

    /// Whether a browser page of `origin` (`scheme://host[:port]`) may change
    /// things or open the stream.
    pub fn origin_allowed(&self, origin: &str) -> bool {
        if self.origins.iter().any(|o| o == origin) {
            return true;
        }
        let (rest, default_port) = if let Some(r) = origin.strip_prefix("http://") {
            (r, 80)
        } else if let Some(r) = origin.strip_prefix("https://") {
            (r, 443)
        } else {
            // "null" (a sandboxed frame, a file: page), or anything else.
            return false;
        };
        !rest.is_empty() && !rest.contains('/') && self.host_allowed(rest, default_port)
    }

    /// The refusal for `req`, if any (see the module's rules).
    fn judge(&self, req: &Request) -> Option<ApiError> {
        let headers = req.headers();
        let authority = req
            .uri()
            .authority()
            .map(|a| a.as_str().to_string())
            .or_else(|| {
                headers
                    .get(header::HOST)
                    .map(|h| String::from_utf8_lossy(h.as_bytes()).into_owned())
            });
        if let Some(a) = authority
            && !self.host_allowed(&a, 80)
        {
            return Some(
                ApiError::new(
                    StatusCode::MISDIRECTED_REQUEST,
                    "misdirected_request",
                    format!(
                        "Host {a:?} is not this daemon's (localhost, 127.0.0.1, [::1] or its listen address, on port {}); add the name to server.allowed_hosts",
                        self.port
                    ),
                )
                .field("Host"),
            );
        }
        let method = req.method();
        let upgrade = headers
            .get(header::UPGRADE)
            .and_then(|v| v.to_str().ok())
            .is_some_and(|v| v.eq_ignore_ascii_case("websocket"));
        let changes = !matches!(*method, Method::GET | Method::HEAD | Method::OPTIONS);
        if changes || upgrade {
            let origin = headers
                .get(header::ORIGIN)
                .map(|o| String::from_utf8_lossy(o.as_bytes()).into_owned());
            let origin_ok = origin.as_deref().map(|o| self.origin_allowed(o));
            let cross = headers
                .get("sec-fetch-site")
                .and_then(|v| v.to_str().ok())
                .is_some_and(|v| {
                    v.eq_ignore_ascii_case("cross-site") || v.eq_ignore_ascii_case("same-site")
                });
            if origin_ok == Some(false) || (cross && origin_ok != Some(true)) {
                let shown = origin.unwrap_or_else(|| "(none)".to_string());
                return Some(
                    ApiError::new(
                        StatusCode::FORBIDDEN,
                        "forbidden_origin",
                        format!(
                            "a page of origin {shown:?} may not {}: only the daemon's own pages and server.allowed_origins may",
                            if upgrade { "open the stream" } else { "change the bench" }
                        ),
                    )
                    .field("Origin"),
                );
            }
        }
        if matches!(
            *method,
            Method::POST | Method::PUT | Method::PATCH | Method::DELETE
        ) {
            let ct = headers.get(header::CONTENT_TYPE);
            let ok = match ct {
                Some(v) => v.to_str().ok().is_some_and(is_json),
                None => !has_body(req),
            };
            if !ok {
                let given = ct.map_or_else(
                    || "none".to_string(),
                    |v| format!("{:?}", String::from_utf8_lossy(v.as_bytes())),
                );
                return Some(
                    ApiError::new(
                        StatusCode::UNSUPPORTED_MEDIA_TYPE,
                        "unsupported_media_type",
                        format!(
                            "{method} needs Content-Type: {JSON} (given: {given}); a request without a body may omit it"
                        ),
                    )
                    .field("Content-Type"),
                );
            }
        }
        None
    }
}

/// Whether a `Content-Type` value is `application/json`, with or without
/// parameters, in any case.
pub fn is_json(value: &str) -> bool {
    value
        .split(';')
        .next()
        .is_some_and(|t| t.trim().eq_ignore_ascii_case(JSON))
}

/// Whether a request has (or may have) a body: a non-zero `Content-Length`, or a
/// `Transfer-Encoding`.
fn has_body(req: &Request) -> bool {
    let h = req.headers();
    if h.contains_key(header::TRANSFER_ENCODING) {
        return true;
    }
    h.get(header::CONTENT_LENGTH)
        .is_some_and(|v| v.to_str().ok().and_then(|v| v.trim().parse::<u64>().ok()) != Some(0))
}

/// The middleware: refuses what [`Access`] refuses, before the router sees it.
pub async fn check(State(access): State<Arc<Access>>, req: Request, next: Next) -> Response {
    match access.judge(&req) {
        Some(e) => e.into_response(),
        None => next.run(req).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn access(listen: &str, hosts: &[&str], origins: &[&str]) -> Access {
        let server = ServerSection {
            allowed_hosts: hosts.iter().map(|s| s.to_string()).collect(),
            allowed_origins: origins.iter().map(|s| s.to_string()).collect(),
            ..ServerSection::default()
        };
        Access::new(listen.parse().unwrap(), &server)
    }

    #[test]
    fn the_daemons_own_names_pass_on_its_port_only() {
        let a = access("127.0.0.1:8080", &[], &[]);
        for ok in [
            "127.0.0.1:8080",
            "localhost:8080",
            "LOCALHOST:8080",
            "[::1]:8080",
        ] {
            assert!(a.host_allowed(ok, 80), "{ok}");
        }
        for bad in [
            "evil.example:8080",
            "127.0.0.1:8081",
            "localhost",
            "10.0.0.1:8080",
            "127.0.0.1.nip.io:8080",
            "user@127.0.0.1:8080",
            "",
        ] {
            assert!(!a.host_allowed(bad, 80), "{bad}");
        }
    }

    #[test]
    fn allowed_hosts_add_names_with_or_without_a_port() {
        let a = access("127.0.0.1:8080", &["bench.lab", "proxy.lab:443"], &[]);
        assert!(a.host_allowed("bench.lab:8080", 80));
        assert!(a.host_allowed("BENCH.LAB:8080", 80));
        assert!(!a.host_allowed("bench.lab:9000", 80));
        assert!(a.host_allowed("proxy.lab", 443));
        assert!(!a.host_allowed("proxy.lab:8080", 80));
    }

    #[test]
    fn on_every_address_ip_literals_pass_and_names_do_not() {
        let a = access("0.0.0.0:8080", &[], &[]);
        assert!(a.host_allowed("192.168.1.20:8080", 80));
        assert!(a.host_allowed("[fe80::1]:8080", 80));
        assert!(a.host_allowed("localhost:8080", 80));
        assert!(!a.host_allowed("bench.local:8080", 80));
        assert!(!a.host_allowed("0.0.0.0:8080", 80));
    }

    #[test]
    fn origins_are_judged_against_the_daemons_names_not_the_host_header() {
        let a = access("127.0.0.1:8080", &[], &["http://localhost:5173"]);
        assert!(a.origin_allowed("http://127.0.0.1:8080"));
        assert!(a.origin_allowed("http://localhost:8080"));
        assert!(a.origin_allowed("http://localhost:5173"));
        for bad in [
            "http://evil.example",
            "http://evil.example:8080",
            "http://127.0.0.1:9999",
            "null",
            "file://",
            "http://127.0.0.1:8080/x",
        ] {
            assert!(!a.origin_allowed(bad), "{bad}");
        }
    }

    #[test]
    fn json_with_parameters_is_json() {
        assert!(is_json("application/json"));
        assert!(is_json("Application/JSON; charset=utf-8"));
        assert!(!is_json("text/plain"));
        assert!(!is_json("application/x-www-form-urlencoded"));
        assert!(!is_json("application/jsonp"));
    }
}
