//! The configuration every command runs on: the file, with the environment's
//! secrets in their keys' place (`motorlab_config::environment`), validated once.
//!
//! Key decision: every command loads it this way, not only `run`, so that
//! `check-config` (and `simulate` on a bench's own file) judge the configuration
//! the daemon would run with.

use std::path::Path;

use anyhow::{Result, anyhow};

/// The configuration at `path`, with `MOTORLAB_TOKEN`, `MOTORLAB_NATS_PASSWORD`
/// and `MOTORLAB_NATS_TOKEN` applied.
pub fn load(path: &Path) -> Result<motorlab_config::Setup> {
    let env = motorlab_config::Environment::read().map_err(|e| anyhow!(e))?;
    Ok(motorlab_config::load_in(path, &env)?)
}
