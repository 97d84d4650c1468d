//! Strict reading of what a request names: ids, query strings, JSON keys, the
//! bearer scheme.
//!
//! The key decision: one spelling means one thing. `+1` and `01` were read as
//! experiment 1 (two URLs for one resource, and a cache or a log that tells them
//! apart); `{"duration_s": 1, "duration_s": 3600}` was read as whichever key
//! came last, while another parser (a proxy's, a reviewer's eye) reads the first.
//! Such requests are refused, naming what is wrong; HTTP's own case rules
//! (`bearer` is the `Bearer` scheme) are honoured.

use axum::extract::rejection::QueryRejection;
use axum::http::StatusCode;
use serde::de::{DeserializeSeed, Deserializer, IgnoredAny, MapAccess, SeqAccess, Visitor};

use crate::http::error::ApiError;

/// A path id: decimal digits only, no sign, no leading zero (except `0` itself),
/// within `i64`.
pub fn id(raw: &str) -> Result<i64, ApiError> {
    let canonical = !raw.is_empty()
        && raw.bytes().all(|b| b.is_ascii_digit())
        && (raw == "0" || !raw.starts_with('0'));
    canonical
        .then(|| raw.parse::<i64>().ok())
        .flatten()
        .ok_or_else(|| {
            ApiError::new(
                StatusCode::BAD_REQUEST,
                "invalid_id",
                format!(
                    "id {raw:?} is not a plain decimal number (digits only, no sign, no leading zero)"
                ),
            )
            .field("id")
        })
}

/// A query string that does not parse, as a 400 naming its parameter.
pub fn query_error(e: &QueryRejection) -> ApiError {
    let text = e.body_text();
    let field = query_field(&text);
    let err = ApiError::new(StatusCode::BAD_REQUEST, "invalid_query", text);
    match field {
        Some(f) => err.field(f),
        None => err,
    }
}

/// The parameter a query-string error names: serde's "unknown field `x`" and
/// "missing field `x`", or the path that axum puts before a wrong value
/// ("Failed to deserialize query string: limit: invalid digit found in string").
fn query_field(text: &str) -> Option<String> {
    if let Some(start) = text.find('`') {
        let rest = &text[start + 1..];
        if let Some(len) = rest.find('`') {
            return Some(rest[..len].to_string());
        }
    }
    let detail = text.rsplit_once("query string: ").map_or(text, |(_, d)| d);
    let (name, _) = detail.split_once(": ")?;
    let plain = !name.is_empty()
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || b == b'_' || b == b'.');
    plain.then(|| name.to_string())
}

/// The token of an `Authorization` value of the Bearer scheme, in any case
/// (`Bearer`, `bearer`, `BEARER`: auth schemes are case-insensitive, RFC 9110
/// §11.1).
pub fn bearer(value: &str) -> Option<&str> {
    let (scheme, token) = value.split_once(' ')?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then(|| token.trim_start_matches(' '))
}

/// The first key that appears twice in one object of a JSON document, with the
/// path of that object (`faults[0].kind`), if any. A document that is not JSON
/// has none (its syntax error is reported where it is parsed).
pub fn duplicate_key(body: &[u8]) -> Option<String> {
    let mut de = serde_json::Deserializer::from_slice(body);
    let mut found = None;
    let _ = Walk {
        path: String::new(),
        found: &mut found,
    }
    .deserialize(&mut de);
    found
}

/// Walks a JSON value, noting the first duplicate key into `found`.
struct Walk<'a> {
    path: String,
    found: &'a mut Option<String>,
}

impl<'de> DeserializeSeed<'de> for Walk<'_> {
    type Value = ();

    fn deserialize<D: Deserializer<'de>>(self, d: D) -> Result<(), D::Error> {
        d.deserialize_any(self)
    }
}

impl<'de> Visitor<'de> for Walk<'_> {
    type Value = ();

    fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str("any JSON value")
    }

    fn visit_bool<E>(self, _: bool) -> Result<(), E> {
        Ok(())
    }
    fn visit_i64<E>(self, _: i64) -> Result<(), E> {
        Ok(())
    }
    fn visit_u64<E>(self, _: u64) -> Result<(), E> {
        Ok(())
    }
    fn visit_f64<E>(self, _: f64) -> Result<(), E> {
        Ok(())
    }
    fn visit_str<E>(self, _: &str) -> Result<(), E> {
        Ok(())
    }
    fn visit_unit<E>(self) -> Result<(), E> {
        Ok(())
    }

    fn visit_seq<A: SeqAccess<'de>>(self, mut seq: A) -> Result<(), A::Error> {
        let mut i = 0usize;
        loop {
            if self.found.is_some() {
                while seq.next_element::<IgnoredAny>()?.is_some() {}
                return Ok(());
            }
            let walk = Walk {
                path: format!("{}[{i}]", self.path),
                found: &mut *self.found,
            };
            if seq.next_element_seed(walk)?.is_none() {
                return Ok(());
            }
            i += 1;
        }
    }

    fn visit_map<A: MapAccess<'de>>(self, mut map: A) -> Result<(), A::Error> {
        let mut seen = std::collections::HashSet::new();
        while let Some(key) = map.next_key::<String>()? {
            if self.found.is_some() {
                map.next_value::<IgnoredAny>()?;
                continue;
            }
            let path = if self.path.is_empty() {
                key.clone()
            } else {
                format!("{}.{key}", self.path)
            };
            if !seen.insert(key) {
                *self.found = Some(path);
                map.next_value::<IgnoredAny>()?;
                continue;
            }
            map.next_value_seed(Walk {
                path,
                found: &mut *self.found,
            })?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_are_plain_decimals() {
        assert_eq!(id("1").ok(), Some(1));
        assert_eq!(id("0").ok(), Some(0));
        assert_eq!(id("1234").ok(), Some(1234));
        for bad in [
            "+1",
            "01",
            "-1",
            "00",
            " 1",
            "1 ",
            "",
            "1e3",
            "99999999999999999999",
        ] {
            assert!(id(bad).is_err(), "{bad:?}");
        }
    }

    #[test]
    fn duplicate_keys_are_found_with_their_path() {
        assert_eq!(duplicate_key(br#"{"a": 1, "b": 2}"#), None);
        assert_eq!(
            duplicate_key(br#"{"duration_s": 1, "duration_s": 2}"#).as_deref(),
            Some("duration_s")
        );
        assert_eq!(
            duplicate_key(br#"{"faults": [{"kind": "x"}, {"kind": "a", "kind": "b"}]}"#).as_deref(),
            Some("faults[1].kind")
        );
        // The same key in two objects is no duplicate.
        assert_eq!(duplicate_key(br#"[{"a": 1}, {"a": 2}]"#), None);
        assert_eq!(duplicate_key(b"not json"), None);
    }

    #[test]
    fn the_bearer_scheme_is_case_insensitive() {
        assert_eq!(bearer("Bearer abc"), Some("abc"));
        assert_eq!(bearer("bearer abc"), Some("abc"));
        assert_eq!(bearer("BEARER  abc"), Some("abc"));
        assert_eq!(bearer("Basic abc"), None);
        assert_eq!(bearer("Bearerabc"), None);
    }

    #[test]
    fn query_errors_name_their_parameter() {
        assert_eq!(
            query_field("Failed to deserialize query string: limit: invalid digit found in string")
                .as_deref(),
            Some("limit")
        );
        assert_eq!(
            query_field(
                "Failed to deserialize query string: unknown field `foo`, expected `limit` or `offset`"
            )
            .as_deref(),
            Some("foo")
        );
    }
}
