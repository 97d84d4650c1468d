//! `cargo xtask setup`: every step in order, each one line, each doing nothing when
//! there is nothing to do.
//!
//! The order matters: the Debian packages come first (npm, python3-venv), then
//! Node.js (which may need npm to fetch a local copy), then the venv, then
//! `web/node_modules` (which `npm ci` installs with the node chosen before).

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;

use crate::stamp::{Key, Stamp};
use crate::{Workspace, debian, node, python, sh};

/// What the tests are run with: the venv, and the local node when the system's will
/// not do.
#[derive(Debug, Clone)]
pub struct Tools {
    /// The virtual environment (`target/xtask/venv`).
    pub venv: PathBuf,
    /// The local node's `bin` directory, when it is used.
    pub node_bin: Option<PathBuf>,
}

impl Tools {
    /// The tool directories to put first on PATH, in order: the venv's scripts, then
    /// the local node.
    pub fn dirs(&self) -> Vec<PathBuf> {
        std::iter::once(self.venv.join("bin"))
            .chain(self.node_bin.clone())
            .collect()
    }

    /// PATH for the tests: [`Tools::dirs`], then the system's PATH.
    pub fn path(&self, ws: &Workspace) -> OsString {
        sh::path_with_first(&self.dirs(), &ws.sys_path)
    }

    /// Sets a command's environment as the venv's `activate` script would, with the
    /// local node first too.
    pub fn apply(&self, ws: &Workspace, cmd: &mut Command) {
        cmd.env("PATH", self.path(ws))
            .env("VIRTUAL_ENV", &self.venv)
            .env_remove("PYTHONHOME");
    }
}

/// Runs every step; what the tests need on PATH.
pub fn run(ws: &Workspace) -> Result<Tools, String> {
    debian::ensure(ws)?;
    let node_bin = node::ensure(ws)?;
    let base = python::base_python(&ws.sys_path)
        .ok_or("no Python 3.11 or newer with venv support (Debian: python3 python3-venv)")?;
    python::ensure(ws, &base)?;
    let tools = Tools {
        venv: ws.state.join("venv"),
        node_bin,
    };
    web_node_modules(ws, &tools)?;
    Ok(tools)
}

/// The stamp of `web/node_modules`, inside it: deleting node_modules deletes it.
const WEB_STAMP: &str = "web/node_modules/.xtask-stamp";

/// `npm ci` in `web/` unless `web/node_modules` was installed from this very
/// lockfile (the browser test's playwright-core, the bundle test's vite).
fn web_node_modules(ws: &Workspace, tools: &Tools) -> Result<(), String> {
    let lock = ws.root.join("web/package-lock.json");
    let key = Key::new().file("web/package-lock.json", &lock)?;
    let stamp = Stamp::at(ws.root.join(WEB_STAMP));
    // npm's own record of what it installed: without it node_modules is not whole.
    let installed = ws
        .root
        .join("web/node_modules/.package-lock.json")
        .is_file();
    if installed && stamp.is_current(&key) {
        crate::step("web/node_modules", "up to date with web/package-lock.json");
        return Ok(());
    }
    let why = if Path::new(&ws.root.join("web/node_modules")).exists() {
        "re-installing (web/package-lock.json changed since)"
    } else {
        "installing"
    };
    crate::step(
        "web/node_modules",
        &format!("{why}: npm ci --no-audit --no-fund in web/"),
    );
    let npm = sh::which_in("npm", &ws.sys_path).ok_or("npm is not on PATH")?;
    let mut cmd = Command::new(npm);
    cmd.args(["ci", "--no-audit", "--no-fund", "--loglevel=error"])
        .current_dir(ws.root.join("web"));
    tools.apply(ws, &mut cmd);
    sh::run_quiet(&mut cmd, "npm ci in web/")?;
    stamp.record(&key)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ws() -> Workspace {
        Workspace {
            root: "/w".into(),
            state: "/w/target/xtask".into(),
            sys_path: "/usr/bin:/bin".into(),
        }
    }

    #[test]
    fn the_venv_then_the_local_node_then_the_system() {
        let with_node = Tools {
            venv: "/w/target/xtask/venv".into(),
            node_bin: Some("/w/target/xtask/node/bin".into()),
        };
        assert_eq!(
            with_node.path(&ws()),
            OsString::from("/w/target/xtask/venv/bin:/w/target/xtask/node/bin:/usr/bin:/bin")
        );
        let system_node = Tools {
            node_bin: None,
            ..with_node
        };
        assert_eq!(
            system_node.path(&ws()),
            OsString::from("/w/target/xtask/venv/bin:/usr/bin:/bin")
        );
    }
}
