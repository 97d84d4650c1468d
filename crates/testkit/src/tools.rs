//! The programs the tests run, found where `cargo xtask setup` installs them: the
//! Python venv's `target/xtask/venv/bin` (python3 with websockets and schemathesis,
//! hadolint), then `target/xtask/node/bin` (a local Node.js, there only when the
//! system's is too old), else PATH as before.
//!
//! Key decision: the place is fixed, `<workspace>/target/xtask`, whatever
//! CARGO_TARGET_DIR says (the xtask keeps its state there for the same reason), so
//! a plain `cargo test` after `cargo xtask setup` finds the tools with nothing
//! activated or exported, and a developer who installed them another way (on PATH)
//! needs no setup at all.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;

/// How to get the tools: the end of every "not found" message.
pub const SETUP: &str = "run `cargo xtask setup`";

/// `<workspace>/target/xtask`, where `cargo xtask setup` keeps what it installs.
pub fn xtask_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/xtask")
}

/// The venv `cargo xtask setup` made, when it is there.
pub fn venv() -> Option<PathBuf> {
    let venv = xtask_dir().join("venv");
    venv.join("bin").is_dir().then_some(venv)
}

/// The project's tool directories that exist, in lookup order.
pub fn dirs() -> Vec<PathBuf> {
    let node = xtask_dir().join("node/bin");
    venv()
        .map(|v| v.join("bin"))
        .into_iter()
        .chain(node.is_dir().then_some(node))
        .collect()
}

/// Where the program `name` is: in [`dirs`], else on PATH (`None`: in neither). A
/// name with a `/` in it is a path already.
pub fn find(name: &str) -> Option<PathBuf> {
    if name.contains('/') {
        return Some(PathBuf::from(name));
    }
    dirs()
        .into_iter()
        .chain(std::env::split_paths(
            &std::env::var_os("PATH").unwrap_or_default(),
        ))
        .map(|dir| dir.join(name))
        .find(|p| p.is_file())
}

/// PATH with [`dirs`] first, for programs that run tools themselves (a shell script
/// that runs python3, npm that runs node).
pub fn path() -> OsString {
    let path = std::env::var_os("PATH").unwrap_or_default();
    let all: Vec<PathBuf> = dirs()
        .into_iter()
        .chain(std::env::split_paths(&path))
        .collect();
    std::env::join_paths(all).unwrap_or(path)
}

/// A command that runs `name` as [`find`] finds it (the bare name when nowhere, so
/// that it fails as "not found"), with [`path`] as PATH and, when the venv is used,
/// VIRTUAL_ENV set, as the venv's `activate` would.
pub fn command(name: &str) -> Command {
    let mut cmd = Command::new(find(name).unwrap_or_else(|| name.into()));
    cmd.env("PATH", path());
    if let Some(venv) = venv() {
        cmd.env("VIRTUAL_ENV", venv).env_remove("PYTHONHOME");
    }
    cmd
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_xtask_dir_is_the_workspaces_target_xtask() {
        let dir = xtask_dir();
        assert!(dir.ends_with("target/xtask"), "{}", dir.display());
        let root = dir.parent().and_then(Path::parent).unwrap();
        assert!(
            root.join("crates/xtask/Cargo.toml").is_file(),
            "{}",
            root.display()
        );
    }

    #[test]
    fn a_path_is_taken_as_it_is_and_a_program_on_path_is_found() {
        assert_eq!(find("/no/such/tool"), Some(PathBuf::from("/no/such/tool")));
        let sh = find("sh").expect("sh is on PATH");
        assert!(sh.is_absolute() && sh.is_file(), "{}", sh.display());
        assert_eq!(find("no-such-tool-xtask-0123"), None);
    }

    #[test]
    fn the_tool_dirs_come_first_on_path() {
        let path = path();
        let entries: Vec<PathBuf> = std::env::split_paths(&path).collect();
        assert_eq!(entries[..dirs().len()], dirs()[..]);
    }
}
