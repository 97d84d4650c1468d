//! Secrets out of sight: a webhook URL as it may be shown.
//!
//! For a Slack-style hook the URL *is* the credential, and others carry one in
//! their user info (`https://user:pass@…`) or query (`?key=…`). Everything the
//! daemon shows (API answers, provenance, error messages, log lines) passes URLs
//! through [`url`]; text that may quote one (an HTTP client's error: reqwest and
//! hyper print the URL they failed on) passes through [`text`]. The key decision:
//! keep what a user needs to recognise the endpoint (scheme, host, port, path, the
//! names of query parameters) and hide every value that may be secret (user
//! info, query values, fragment). Path segments are kept: a token in the path
//! (Slack's `/services/T…/B…/X…`) cannot be told from an ordinary path, and the
//! path is what tells endpoints apart; keep such a hook's URL out of shared
//! screenshots all the same.

/// What replaces a hidden part.
pub const HIDDEN: &str = "***";

/// `raw` with its user info, query values and fragment replaced by `***`:
/// `https://user:pass@hooks.example/x?key=abc&v=1` becomes
/// `https://***@hooks.example/x?key=***&v=***`. A string without `scheme://` (a
/// configuration's mistake) is read as if it followed one.
pub fn url(raw: &str) -> String {
    let (scheme, rest) = match raw.split_once("://") {
        Some((scheme, rest)) => (format!("{scheme}://"), rest),
        None => (String::new(), raw),
    };
    let end = rest.find(['/', '?', '#']).unwrap_or(rest.len());
    let (authority, tail) = rest.split_at(end);
    let host = match authority.rfind('@') {
        Some(at) => format!("{HIDDEN}@{}", &authority[at + 1..]),
        None => authority.to_string(),
    };
    let (before_fragment, fragment) = match tail.split_once('#') {
        Some((b, _)) => (b, Some(HIDDEN)),
        None => (tail, None),
    };
    let (path, query) = match before_fragment.split_once('?') {
        Some((p, q)) => (p, Some(q)),
        None => (before_fragment, None),
    };
    let mut out = format!("{scheme}{host}{path}");
    if let Some(q) = query {
        out.push('?');
        let pairs: Vec<String> = q
            .split('&')
            .map(|pair| match pair.split_once('=') {
                Some((k, _)) => format!("{k}={HIDDEN}"),
                None if pair.is_empty() => String::new(),
                None => HIDDEN.to_string(),
            })
            .collect();
        out.push_str(&pairs.join("&"));
    }
    if let Some(f) = fragment {
        out.push('#');
        out.push_str(f);
    }
    out
}

/// `text` with every `http://…` or `https://…` in it passed through [`url`]. A URL
/// ends at white space, a quote, `<`, `>`, `` ` `` or `)` (how error messages
/// enclose them: reqwest's "error sending request for url (…)").
pub fn text(text: &str) -> String {
    let mut out = String::with_capacity(text.len());
    let mut rest = text;
    loop {
        let start = [rest.find("http://"), rest.find("https://")]
            .into_iter()
            .flatten()
            .min();
        let Some(start) = start else {
            out.push_str(rest);
            return out;
        };
        out.push_str(&rest[..start]);
        let from = &rest[start..];
        let len = from
            .find(|c: char| c.is_whitespace() || "\"'<>`)".contains(c))
            .unwrap_or(from.len());
        out.push_str(&url(&from[..len]));
        rest = &from[len..];
    }
}

/// serde's `serialize_with` for a URL field: serialized redacted.
pub fn serialize_url<S: serde::Serializer>(raw: &str, s: S) -> Result<S::Ok, S::Error> {
    s.serialize_str(&url(raw))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn user_info_query_values_and_fragments_are_hidden() {
        assert_eq!(
            url("https://user:pass@hooks.example/x?key=secret&v=1#frag"),
            "https://***@hooks.example/x?key=***&v=***#***"
        );
        assert_eq!(
            url("http://127.0.0.1:9/hook?token"),
            "http://127.0.0.1:9/hook?***"
        );
        assert_eq!(url("http://a@[::1]:8080"), "http://***@[::1]:8080");
    }

    #[test]
    fn a_url_without_secrets_is_unchanged() {
        for u in [
            "https://hooks.example/services/x",
            "http://127.0.0.1:9000",
            "http://[::1]:80/a/b",
        ] {
            assert_eq!(url(u), u);
        }
    }

    #[test]
    fn urls_inside_messages_are_redacted() {
        let msg = "error sending request for url (http://u:pass@127.0.0.1:9/x?key=secret): connection refused";
        let shown = text(msg);
        assert_eq!(
            shown,
            "error sending request for url (http://***@127.0.0.1:9/x?key=***): connection refused"
        );
        assert!(!shown.contains("pass") && !shown.contains("secret"));
        assert_eq!(
            text("two: \"https://a:b@x/?k=v\" and https://c:d@y"),
            "two: \"https://***@x/?k=***\" and https://***@y"
        );
        assert_eq!(text("no url here"), "no url here");
    }

    #[test]
    fn a_string_that_is_no_url_still_hides_what_may_be_secret() {
        assert_eq!(url("ftp:/x?key=secret"), "ftp:/x?key=***");
        assert_eq!(url("user:pass@host/x"), "***@host/x");
    }
}
