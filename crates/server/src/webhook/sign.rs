//! Standard Webhooks signatures: `whsec_` secrets, `v1,` + base64 HMAC-SHA256 over
//! `{id}.{timestamp}.{body}`, and their verification (the receivers' side, for
//! tests and the example receiver).

use base64::Engine as _;
use base64::engine::general_purpose::{STANDARD, STANDARD_PAD_INDIFFERENT};
use hmac::{Hmac, KeyInit, Mac};
use sha2::Sha256;

use super::error::*;

pub(super) type HmacSha256 = Hmac<Sha256>;

/// The key of a `whsec_…` secret: the configuration's own decoder
/// ([`motorlab_config::secret::webhook_key`]), so the key that signs is the one the
/// configuration accepted.
pub(super) fn decode_secret(secret: &str) -> Result<Vec<u8>, WebhookError> {
    motorlab_config::secret::webhook_key(secret).map_err(|e| WebhookError::Secret(e.to_string()))
}

pub(super) fn mac(
    key: &[u8],
    msg_id: &str,
    timestamp: i64,
    body: &[u8],
) -> Result<HmacSha256, WebhookError> {
    // HMAC takes a key of any length (a long one is hashed first), so this does not
    // fail in practice; the error is mapped rather than unwrapped all the same.
    let mut mac = <HmacSha256 as KeyInit>::new_from_slice(key)
        .map_err(|e| WebhookError::Secret(format!("HMAC key: {e}")))?;
    mac.update(msg_id.as_bytes());
    mac.update(b".");
    mac.update(timestamp.to_string().as_bytes());
    mac.update(b".");
    mac.update(body);
    Ok(mac)
}

pub(super) fn sign_with_key(
    key: &[u8],
    msg_id: &str,
    timestamp: i64,
    body: &[u8],
) -> Result<String, WebhookError> {
    let tag = mac(key, msg_id, timestamp, body)?.finalize().into_bytes();
    Ok(format!("v1,{}", STANDARD.encode(tag)))
}

/// The Standard Webhooks signature (`v1,<base64>`) of a message: HMAC-SHA256, keyed
/// with the base64-decoded part of `secret` after `whsec_`, over
/// `{msg_id}.{timestamp}.{body}`.
pub fn sign(
    secret: &str,
    msg_id: &str,
    timestamp: i64,
    body: &[u8],
) -> Result<String, WebhookError> {
    let key = decode_secret(secret)?;
    sign_with_key(&key, msg_id, timestamp, body)
}

/// Verifies a message as a receiver would: `timestamp` must lie within
/// `tolerance_s` seconds of `now` (both unix seconds), and one of the
/// space-separated signatures of `signature_header` (several during a key rotation)
/// must be a `v1` signature of `{msg_id}.{timestamp}.{body}`. Compares in constant
/// time.
pub fn verify(
    secret: &str,
    msg_id: &str,
    timestamp: i64,
    body: &[u8],
    signature_header: &str,
    now: i64,
    tolerance_s: i64,
) -> bool {
    if now.abs_diff(timestamp) > tolerance_s.unsigned_abs() {
        return false;
    }
    let Ok(key) = decode_secret(secret) else {
        return false;
    };
    let Ok(mac) = mac(&key, msg_id, timestamp, body) else {
        return false;
    };
    signature_header.split(' ').any(|candidate| {
        let Some(b64) = candidate.strip_prefix("v1,") else {
            return false;
        };
        match STANDARD_PAD_INDIFFERENT.decode(b64) {
            Ok(tag) => mac.clone().verify_slice(&tag).is_ok(),
            Err(_) => false,
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn standard_webhooks_test_vector() {
        let sig = sign(
            "whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw",
            "msg_p5jXN8AQM9LWM0D4loKWxJek",
            1_614_265_330,
            br#"{"test": 2432232314}"#,
        );
        assert_eq!(
            sig.ok().as_deref(),
            Some("v1,g0hM9SsE+OTPJTGt/tmIKtSyZlE3uFJELVlNIOLJ1OE=")
        );
    }
}
