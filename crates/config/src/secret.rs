//! Webhook signing secrets: `whsec_` + base64, as the Standard Webhooks
//! specification writes them.
//!
//! Key decision: one decoder, used where a configuration is checked and where the
//! daemon signs and a receiver verifies, so a secret the configuration accepts is
//! the key that signs, byte for byte. The rules are the configuration's: the
//! `whsec_` prefix (a pasted value without it is more likely the wrong thing than
//! a bare key), standard base64, and a key of at least [`MIN_KEY_BYTES`].

use base64::Engine as _;

/// The shortest key accepted (bytes): the specification's secrets have 24 to 64.
pub const MIN_KEY_BYTES: usize = 16;

/// Why a secret is not a usable signing key.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum SecretError {
    /// No `whsec_` prefix.
    #[error("must start with \"whsec_\" (Standard Webhooks)")]
    NoPrefix,
    /// The rest is not standard base64.
    #[error("the part after \"whsec_\" is not base64 ({0})")]
    NotBase64(String),
    /// The key is too short to be a secret.
    #[error(
        "the key after \"whsec_\" is {0} bytes; use at least {MIN_KEY_BYTES} (24 to 64 is usual)"
    )]
    TooShort(usize),
}

/// The signing key of a `whsec_…` secret.
pub fn webhook_key(secret: &str) -> Result<Vec<u8>, SecretError> {
    let b64 = secret.strip_prefix("whsec_").ok_or(SecretError::NoPrefix)?;
    let key = base64::engine::general_purpose::STANDARD
        .decode(b64)
        .map_err(|e| SecretError::NotBase64(e.to_string()))?;
    if key.len() < MIN_KEY_BYTES {
        return Err(SecretError::TooShort(key.len()));
    }
    Ok(key)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_specifications_example_secret_decodes() {
        // The Standard Webhooks test vector's secret: 24 bytes.
        let key = webhook_key("whsec_MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw").expect("a valid secret");
        assert_eq!(key.len(), 24);
    }

    #[test]
    fn each_bad_secret_says_why() {
        assert_eq!(
            webhook_key("MfKQ9r8GKYqrTwjUPD8ILPZIo2LaLaSw"),
            Err(SecretError::NoPrefix)
        );
        assert!(matches!(
            webhook_key("whsec_not base64!"),
            Err(SecretError::NotBase64(_))
        ));
        // "shortshortshort": 15 bytes.
        assert_eq!(
            webhook_key("whsec_c2hvcnRzaG9ydHNob3J0"),
            Err(SecretError::TooShort(15))
        );
    }
}
