//! # xtask: the project's own tasks, `cargo xtask setup` and `cargo xtask test`
//!
//! `cargo xtask test` is the README's one test command. It runs `setup`, then
//! `cargo test --workspace --locked --no-fail-fast` with the project's tools first on
//! PATH, passes its exit status through and closes with the totals ([`test`]).
//! `cargo xtask setup` installs what the build and the tests need and is missing, one
//! line per step ([`setup`]):
//!
//! - [`debian`]: the Debian packages (libcomedi-dev, Chromium, curl, …), each probed
//!   by what the tests need of it; apt-get as root or with passwordless sudo, else
//!   the exact command is printed and setup fails;
//! - [`node`]: a Node.js that vite and playwright-core run on: the system's, else a
//!   local copy from the npm registry;
//! - [`python`]: a virtual environment with the pinned Python tools;
//! - `web/node_modules`, by `npm ci` from the lockfile.
//!
//! Key decision: what setup installs for the project lives in
//! `<workspace>/target/xtask` (`venv/`, `node/`), whatever CARGO_TARGET_DIR says.
//! The tests look there by the same fixed path (`motorlab_testkit::tools`), so a
//! plain `cargo test --workspace` after `cargo xtask setup` uses the tools with
//! nothing activated or exported, and a target directory moved for one command
//! cannot make the two disagree. Being under `target/`, git ignores it (and a plain
//! `cargo clean` removes it; setup puts it back).
//!
//! Each step is quick when there is nothing to do: the Debian requirements are
//! probed (milliseconds), the venv and `web/node_modules` carry a [`stamp`] of the
//! files they were installed from, and the local node is asked its version.
//!
//! std only, and no workspace crate: it builds in seconds on a fresh machine, before
//! libcomedi-dev (which comedi-sys needs) is there.

mod debian;
mod node;
mod python;
mod setup;
mod sh;
mod stamp;
mod test;

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

const HELP: &str = "\
cargo xtask: the project's own tasks (crates/xtask)

Usage:
  cargo xtask setup           install what the build and the tests need that is missing:
                              Debian packages (apt-get as root or with passwordless sudo,
                              else it prints the command), a Python venv with the pinned
                              tools (target/xtask/venv), Node.js when the system's is too
                              old for vite, ^20.19 || >=22.12 (target/xtask/node), and
                              web/node_modules (npm ci)
  cargo xtask test [ARGS...]  setup, then `cargo test --workspace --locked --no-fail-fast
                              [ARGS...]` with the venv and the local Node.js first on PATH;
                              prints the totals. With -p/--package, only those packages.
  cargo xtask help            this text

After `cargo xtask setup`, a plain `cargo test --workspace` finds the venv's tools too.
";

/// The workspace the xtask belongs to, and where setup keeps what it installs.
#[derive(Debug, Clone)]
pub struct Workspace {
    /// The workspace's root directory.
    pub root: PathBuf,
    /// `<root>/target/xtask`.
    pub state: PathBuf,
    /// PATH without the state directory's entries: the system as it is.
    pub sys_path: OsString,
}

impl Workspace {
    fn locate() -> Result<Workspace, String> {
        // The workspace is two levels above this crate. `cargo run` says where this
        // crate is at run time: that wins over where it was compiled, because two
        // checkouts sharing one CARGO_TARGET_DIR can share one xtask binary too.
        let runtime = std::env::var_os("CARGO_MANIFEST_DIR").map(PathBuf::from);
        let manifest = runtime
            .as_deref()
            .unwrap_or(Path::new(env!("CARGO_MANIFEST_DIR")));
        let root = manifest
            .join("../..")
            .canonicalize()
            .map_err(|e| format!("finding the workspace from {}: {e}", manifest.display()))?;
        let state = root.join("target/xtask");
        let sys_path = sh::path_without(&std::env::var_os("PATH").unwrap_or_default(), &state);
        Ok(Workspace {
            root,
            state,
            sys_path,
        })
    }

    /// `path` relative to the root, for messages (as is when outside it).
    pub fn rel(&self, path: &Path) -> String {
        path.strip_prefix(&self.root)
            .unwrap_or(path)
            .display()
            .to_string()
    }
}

/// Prints a setup step's one line.
pub fn step(name: &str, what: &str) {
    println!("xtask: {name}: {what}");
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let result = match args.first().map(String::as_str) {
        None | Some("help" | "-h" | "--help") => {
            print!("{HELP}");
            Ok(0)
        }
        Some("setup") if args.len() == 1 => Workspace::locate()
            .and_then(|ws| setup::run(&ws))
            .map(|_| 0),
        Some("setup") => Err("`cargo xtask setup` takes no arguments".to_string()),
        Some("test") => Workspace::locate().and_then(|ws| test::run(&ws, &args[1..])),
        Some(other) => Err(format!(
            "unknown task `{other}`: `cargo xtask help` lists setup, test and help"
        )),
    };
    match result {
        Ok(code) => ExitCode::from(u8::try_from(code).unwrap_or(1)),
        Err(e) => {
            eprintln!("xtask: error: {e}");
            ExitCode::FAILURE
        }
    }
}
