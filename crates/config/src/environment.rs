//! The secrets a deployment gives in the environment instead of the file:
//! `MOTORLAB_TOKEN` (the API's bearer token), `MOTORLAB_NATS_PASSWORD` and
//! `MOTORLAB_NATS_TOKEN` (the lab bus's credentials), so that a service's
//! `EnvironmentFile` or a container's secret need not be written into its
//! configuration.
//!
//! Key decision: the binary reads them once ([`Environment::read`]) and the
//! configuration applies them to the parsed file *before* it is validated
//! ([`crate::load_in`]), so one check sees what the daemon will run with. Nothing
//! else reads the environment: a check that guessed at it (is the variable set?)
//! beside a binary that applied it later could disagree, and did (a token
//! variable beside a file's user and password was accepted, then ignored).

use crate::{Config, MIN_TOKEN_CHARS};

/// The API's bearer token.
pub const TOKEN_VAR: &str = "MOTORLAB_TOKEN";
/// The lab bus's password, for `[nats] user`.
pub const NATS_PASSWORD_VAR: &str = "MOTORLAB_NATS_PASSWORD";
/// The lab bus's token, instead of a user and password.
pub const NATS_TOKEN_VAR: &str = "MOTORLAB_NATS_TOKEN";

/// The secrets the environment gives; none by default (a test, a library caller).
#[derive(Clone, Default, PartialEq, Eq)]
pub struct Environment {
    /// `MOTORLAB_TOKEN`: wins over `[server] token`.
    pub token: Option<String>,
    /// `MOTORLAB_NATS_PASSWORD`: wins over `[nats] password`; needs `[nats] user`.
    pub nats_password: Option<String>,
    /// `MOTORLAB_NATS_TOKEN`: wins over `[nats] token`; refused beside `[nats] user`.
    pub nats_token: Option<String>,
}

// Never shown: these are secrets.
impl std::fmt::Debug for Environment {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let set = |v: &Option<String>| if v.is_some() { "set" } else { "unset" };
        f.debug_struct("Environment")
            .field("token", &set(&self.token))
            .field("nats_password", &set(&self.nats_password))
            .field("nats_token", &set(&self.nats_token))
            .finish()
    }
}

impl Environment {
    /// Reads the three variables. A variable set but empty is an error, not
    /// "unset": a compose file's unset `${VAR}` is empty, and for the token that
    /// would pass the listen guard and then leave every change unauthenticated.
    /// `MOTORLAB_TOKEN` is held to the file token's rule (at least
    /// [`MIN_TOKEN_CHARS`]).
    pub fn read() -> Result<Self, String> {
        let token = raw(TOKEN_VAR)?;
        if let Some(t) = &token {
            let chars = t.chars().count();
            if chars < MIN_TOKEN_CHARS {
                let got = match chars {
                    0 => "empty".to_string(),
                    n => format!("{n} characters"),
                };
                return Err(format!(
                    "{TOKEN_VAR} is set but {got}: a token must be at least {MIN_TOKEN_CHARS} characters (unset the variable to run without one on loopback)"
                ));
            }
        }
        Ok(Self {
            token,
            nats_password: var(NATS_PASSWORD_VAR)?,
            nats_token: var(NATS_TOKEN_VAR)?,
        })
    }

    /// Puts the variables in the file's place. The bus's are for a `[nats]` that
    /// signs in their way; without `[nats]` there is no bus and they are unused.
    pub(crate) fn apply(&self, c: &mut Config) -> Result<Vec<&'static str>, String> {
        let mut applied = Vec::new();
        if let Some(t) = &self.token {
            c.server.token = Some(t.clone());
            applied.push(TOKEN_VAR);
        }
        let Some(n) = c.nats.as_mut() else {
            return Ok(applied);
        };
        if let Some(p) = &self.nats_password {
            if n.user.is_none() {
                return Err(format!(
                    "{NATS_PASSWORD_VAR} is set, but [nats] names no user: set nats.user (or unset the variable and sign in with nats.token)"
                ));
            }
            n.password = Some(p.clone());
            applied.push(NATS_PASSWORD_VAR);
        }
        if let Some(t) = &self.nats_token {
            if let Some(u) = &n.user {
                return Err(format!(
                    "{NATS_TOKEN_VAR} is set, but [nats] signs in as nats.user = {u:?}: give one way to sign in (remove nats.user and nats.password, or unset the variable)"
                ));
            }
            n.token = Some(t.clone());
            applied.push(NATS_TOKEN_VAR);
        }
        Ok(applied)
    }
}

/// `name`'s value when set; an error when it is not UTF-8.
fn raw(name: &str) -> Result<Option<String>, String> {
    std::env::var_os(name)
        .map(|v| {
            v.into_string()
                .map_err(|_| format!("{name}: not valid UTF-8"))
        })
        .transpose()
}

/// `name`'s value when set; an error when it is empty or not UTF-8.
fn var(name: &str) -> Result<Option<String>, String> {
    match raw(name)? {
        Some(v) if v.is_empty() => Err(format!(
            "{name} is set but empty: give its value, or unset the variable"
        )),
        v => Ok(v),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(extra: &str) -> Config {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
        let text = std::fs::read_to_string(path).unwrap();
        toml::from_str(&format!("{text}\n{extra}")).unwrap()
    }

    const NATS: &str = "[nats]\nurl = \"nats://127.0.0.1:4222\"\nbench = \"b\"\n";

    #[test]
    fn the_variables_win_over_the_file() {
        let env = Environment {
            token: Some("a-token-from-the-environment".into()),
            nats_password: Some("from-env".into()),
            nats_token: None,
        };
        let mut c = config(&format!(
            "{NATS}user = \"bench\"\npassword = \"from-file\"\n"
        ));
        assert_eq!(env.apply(&mut c).unwrap(), [TOKEN_VAR, NATS_PASSWORD_VAR]);
        assert_eq!(
            c.server.token.as_deref(),
            Some("a-token-from-the-environment")
        );
        assert_eq!(c.nats.unwrap().password.as_deref(), Some("from-env"));

        let env = Environment {
            nats_token: Some("t".into()),
            ..Environment::default()
        };
        let mut c = config(&format!("{NATS}token = \"from-file\"\n"));
        assert_eq!(env.apply(&mut c).unwrap(), [NATS_TOKEN_VAR]);
        assert_eq!(c.nats.unwrap().token.as_deref(), Some("t"));
    }

    #[test]
    fn a_variable_that_does_not_fit_the_file_is_refused_by_name() {
        let password = Environment {
            nats_password: Some("p".into()),
            ..Environment::default()
        };
        let e = password.apply(&mut config(NATS)).unwrap_err();
        assert!(
            e.starts_with("MOTORLAB_NATS_PASSWORD is set, but [nats] names no user"),
            "{e}"
        );
        let token = Environment {
            nats_token: Some("t".into()),
            ..Environment::default()
        };
        let e = token
            .apply(&mut config(&format!(
                "{NATS}user = \"bench\"\npassword = \"p\"\n"
            )))
            .unwrap_err();
        assert!(
            e.starts_with(
                "MOTORLAB_NATS_TOKEN is set, but [nats] signs in as nats.user = \"bench\""
            ),
            "{e}"
        );
        // Without [nats] there is no bus: nothing to refuse, nothing applied.
        assert_eq!(token.apply(&mut config("")).unwrap(), Vec::<&str>::new());
    }

    #[test]
    fn debug_never_shows_a_secret() {
        let env = Environment {
            token: Some("a-token-from-the-environment".into()),
            nats_password: Some("hunter2".into()),
            nats_token: None,
        };
        let shown = format!("{env:?}");
        assert!(
            !shown.contains("hunter2") && !shown.contains("a-token"),
            "{shown}"
        );
        assert!(shown.contains("nats_token: \"unset\""), "{shown}");
    }
}
