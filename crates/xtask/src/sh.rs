//! Running programs for the setup steps: finding them on a PATH, probing whether one
//! works, and running a step's command with its output held back unless it fails, so
//! that a step that works is one line and a step that fails shows why.

use std::ffi::{OsStr, OsString};
use std::io::Write;
use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

/// The executable `name` in the first of the `path` directories (PATH's syntax) that
/// has one, as `command -v` finds it.
pub fn which_in(name: &str, path: &OsStr) -> Option<PathBuf> {
    std::env::split_paths(path)
        .map(|dir| dir.join(name))
        .find(|p| is_executable(p))
}

/// Whether `path` is a file that someone may execute.
pub fn is_executable(path: &Path) -> bool {
    path.metadata()
        .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o111 != 0)
}

/// `path` (PATH's syntax) without its directories inside `dir`: the PATH of the
/// system as it is, even when the caller runs with the project's own tools first on
/// PATH (inside `cargo xtask test`, or with the venv activated by hand).
pub fn path_without(path: &OsStr, dir: &Path) -> OsString {
    let kept: Vec<PathBuf> = std::env::split_paths(path)
        .filter(|p| !p.starts_with(dir))
        .collect();
    // The entries came out of a PATH, so they contain no separator: joining cannot fail.
    std::env::join_paths(kept).unwrap_or_default()
}

/// `dirs` followed by `path` (PATH's syntax).
pub fn path_with_first(dirs: &[PathBuf], path: &OsStr) -> OsString {
    let all: Vec<PathBuf> = dirs
        .iter()
        .cloned()
        .chain(std::env::split_paths(path))
        .collect();
    std::env::join_paths(all).unwrap_or_else(|_| path.to_os_string())
}

/// Whether `cmd` runs and exits 0; its output is discarded.
pub fn succeeds(cmd: &mut Command) -> bool {
    cmd.stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

/// The trimmed stdout of `cmd` when it runs and exits 0.
pub fn stdout_of(cmd: &mut Command) -> Option<String> {
    let out = cmd
        .stdin(Stdio::null())
        .stderr(Stdio::null())
        .output()
        .ok()?;
    out.status
        .success()
        .then(|| String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// Runs a step's command with its output captured. When it fails, the output goes
/// to stderr and the error names the step (`what`).
pub fn run_quiet(cmd: &mut Command, what: &str) -> Result<(), String> {
    let out = cmd
        .stdin(Stdio::null())
        .output()
        .map_err(|e| format!("{what}: cannot run {:?}: {e}", cmd.get_program()))?;
    if out.status.success() {
        return Ok(());
    }
    let mut err = std::io::stderr().lock();
    let _ = err.write_all(&out.stdout);
    let _ = err.write_all(&out.stderr);
    Err(format!(
        "{what} failed ({}); its output is above",
        out.status
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn path_without_drops_only_the_directories_inside() {
        let path = OsString::from("/w/target/xtask/venv/bin:/usr/bin:/w/target/xtaskish:/bin");
        assert_eq!(
            path_without(&path, Path::new("/w/target/xtask")),
            OsString::from("/usr/bin:/w/target/xtaskish:/bin")
        );
    }

    #[test]
    fn path_with_first_puts_the_directories_in_front_in_order() {
        let dirs = [PathBuf::from("/a/bin"), PathBuf::from("/b/bin")];
        assert_eq!(
            path_with_first(&dirs, OsStr::new("/usr/bin:/bin")),
            OsString::from("/a/bin:/b/bin:/usr/bin:/bin")
        );
    }

    #[test]
    fn which_in_finds_the_first_executable_and_skips_plain_files() {
        let dir = std::env::temp_dir().join(format!("xtask-which-{}", std::process::id()));
        let (first, second) = (dir.join("first"), dir.join("second"));
        std::fs::create_dir_all(&first).unwrap();
        std::fs::create_dir_all(&second).unwrap();
        std::fs::write(first.join("tool"), "not executable").unwrap();
        std::fs::write(second.join("tool"), "#!/bin/sh\n").unwrap();
        std::fs::set_permissions(second.join("tool"), PermissionsExt::from_mode(0o755)).unwrap();
        let path = std::env::join_paths([&first, &second]).unwrap();
        assert_eq!(which_in("tool", &path), Some(second.join("tool")));
        assert_eq!(which_in("other", &path), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
