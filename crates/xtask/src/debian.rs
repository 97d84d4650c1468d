//! The Debian packages the build and the tests need, each probed by what they need
//! of it (`pkg-config --exists comedilib`, a C compiler that finds `<stdio.h>`,
//! Chromium where the browser test looks for it, nats-server on PATH or in
//! /usr/sbin, …), not by asking dpkg, so a tool installed another way counts too.
//!
//! Key decision: when something is missing, apt-get installs it only when that needs
//! no one to type anything: as root, or with sudo that asks no password
//! (`sudo -n`). Otherwise the exact command is printed and setup fails: a setup
//! step that waits at a password prompt would hang CI, and one that carries on
//! without the packages would only fail later, less clearly, in the build.

use std::ffi::{OsStr, OsString};
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use crate::Workspace;
use crate::python;
use crate::sh;

/// How a requirement is checked.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Probe {
    /// An executable of this name on PATH.
    Program(&'static str),
    /// A daemon's executable: on PATH, else in [`SBIN_DIRS`], where Debian installs
    /// daemons and where the tests look too (a non-root PATH often lacks them).
    Daemon(&'static str),
    /// `pkg-config --exists` of this pkg-config package (comedi-sys' build script).
    PkgConfig(&'static str),
    /// `$CC` (else `cc`) preprocesses `<stdio.h>` and `<stddef.h>`, as the header
    /// check in crates/testkit and the C parts of the build need.
    CCompiler,
    /// Chromium where the browser test looks for it: `$CHROMIUM`, else
    /// `/usr/bin/chromium` or `/usr/bin/chromium-browser`.
    Chromium,
    /// A Python that can make the venv (see [`python::base_python`]).
    PythonVenv,
}

/// Something the tests need, and the Debian packages that provide it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Requirement {
    /// What is needed, for messages.
    pub what: &'static str,
    /// The packages that provide it.
    pub packages: &'static [&'static str],
    /// How to tell whether it is there.
    pub probe: Probe,
}

/// Everything the workspace's build and tests run that Debian provides. `getconf`
/// (wsload) is left out: libc-bin is Essential, on every Debian system.
pub const REQUIREMENTS: &[Requirement] = &[
    Requirement {
        what: "pkg-config",
        packages: &["pkg-config"],
        probe: Probe::Program("pkg-config"),
    },
    Requirement {
        what: "libcomedi (pkg-config comedilib; crates/comedi-sys)",
        packages: &["libcomedi-dev"],
        probe: Probe::PkgConfig("comedilib"),
    },
    Requirement {
        what: "a C compiler with the C library's headers",
        packages: &["gcc", "libc6-dev"],
        probe: Probe::CCompiler,
    },
    Requirement {
        what: "npm (the dashboard's build)",
        packages: &["nodejs", "npm"],
        probe: Probe::Program("npm"),
    },
    Requirement {
        what: "Chromium (tests/browser.rs)",
        packages: &["chromium"],
        probe: Probe::Chromium,
    },
    Requirement {
        what: "curl (tests/clients.rs)",
        packages: &["curl"],
        probe: Probe::Program("curl"),
    },
    Requirement {
        what: "bash (tests/clients.rs)",
        packages: &["bash"],
        probe: Probe::Program("bash"),
    },
    Requirement {
        what: "kill (the daemon tests)",
        packages: &["procps"],
        probe: Probe::Program("kill"),
    },
    Requirement {
        what: "systemd-analyze (tests/packaging.rs)",
        packages: &["systemd"],
        probe: Probe::Program("systemd-analyze"),
    },
    Requirement {
        what: "nats-server (the bus tests)",
        packages: &["nats-server"],
        probe: Probe::Daemon("nats-server"),
    },
    Requirement {
        what: "Python 3.11 or newer with venv support",
        packages: &["python3", "python3-venv"],
        probe: Probe::PythonVenv,
    },
];

/// Where Debian installs daemons (`/usr/sbin/nats-server`): searched after PATH by
/// [`Probe::Daemon`], because a user other than root often has neither on PATH.
pub const SBIN_DIRS: &[&str] = &["/usr/sbin", "/sbin"];

/// `sys_path` (PATH's syntax) followed by those of [`SBIN_DIRS`] that it lacks.
pub fn with_sbin(sys_path: &OsStr) -> OsString {
    let mut dirs: Vec<PathBuf> = std::env::split_paths(sys_path).collect();
    for sbin in SBIN_DIRS {
        if !dirs.iter().any(|d| d == Path::new(sbin)) {
            dirs.push(PathBuf::from(sbin));
        }
    }
    std::env::join_paths(dirs).unwrap_or_else(|_| sys_path.to_os_string())
}

impl Probe {
    /// Whether the requirement is met on this machine, with `sys_path` as PATH.
    pub fn is_met(self, sys_path: &OsStr) -> bool {
        match self {
            Probe::Program(name) => sh::which_in(name, sys_path).is_some(),
            Probe::Daemon(name) => sh::which_in(name, &with_sbin(sys_path)).is_some(),
            Probe::PkgConfig(pkg) => sh::which_in("pkg-config", sys_path)
                .is_some_and(|p| sh::succeeds(Command::new(p).args(["--exists", pkg]))),
            Probe::CCompiler => c_compiler_works(sys_path),
            Probe::Chromium => match std::env::var_os("CHROMIUM") {
                Some(path) => Path::new(&path).is_file(),
                None => ["/usr/bin/chromium", "/usr/bin/chromium-browser"]
                    .iter()
                    .any(|p| Path::new(p).is_file()),
            },
            Probe::PythonVenv => python::base_python(sys_path).is_some(),
        }
    }
}

fn c_compiler_works(sys_path: &OsStr) -> bool {
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".to_string());
    let cc = cc.split_whitespace().next().unwrap_or("cc");
    let found = if cc.contains('/') {
        Some(PathBuf::from(cc)).filter(|p| sh::is_executable(p))
    } else {
        sh::which_in(cc, sys_path)
    };
    let Some(cc) = found else { return false };
    let child = Command::new(cc)
        .args(["-E", "-x", "c", "-o", "/dev/null", "-"])
        .stdin(Stdio::piped())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn();
    let Ok(mut child) = child else { return false };
    if let Some(mut stdin) = child.stdin.take() {
        let _ = stdin.write_all(b"#include <stdio.h>\n#include <stddef.h>\n");
    }
    child.wait().is_ok_and(|s| s.success())
}

/// The packages to install for the requirements that are not met, each once, in
/// the order of the requirements.
pub fn missing_packages<'a>(
    results: impl IntoIterator<Item = (&'a Requirement, bool)>,
) -> Vec<&'static str> {
    let mut packages = Vec::new();
    for (req, met) in results {
        if met {
            continue;
        }
        for p in req.packages {
            if !packages.contains(p) {
                packages.push(*p);
            }
        }
    }
    packages
}

/// How apt-get can be run here.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Installer {
    /// Directly: this process is root.
    Root,
    /// Through `sudo -n`: sudo works without a password.
    Sudo,
    /// Not at all: a person must run the command.
    Nobody,
}

impl Installer {
    /// Decides from the effective user id and, only when that is not root, whether
    /// `sudo -n true` works.
    pub fn decide(euid: Option<u32>, sudo_works: impl FnOnce() -> bool) -> Installer {
        if euid == Some(0) {
            Installer::Root
        } else if sudo_works() {
            Installer::Sudo
        } else {
            Installer::Nobody
        }
    }

    /// The command line of `apt-get ARGS`, non-interactive (DEBIAN_FRONTEND is passed
    /// through `env`, because sudo resets the environment). `None` for
    /// [`Installer::Nobody`].
    pub fn apt_get(self, args: &[&str]) -> Option<Vec<String>> {
        let prefix: &[&str] = match self {
            Installer::Root => &["env"],
            Installer::Sudo => &["sudo", "-n", "env"],
            Installer::Nobody => return None,
        };
        Some(
            prefix
                .iter()
                .chain(&["DEBIAN_FRONTEND=noninteractive", "apt-get"])
                .chain(args)
                .map(|s| s.to_string())
                .collect(),
        )
    }
}

/// The command a person runs to install `packages`: an update first, since a
/// fresh machine's package lists may be empty.
pub fn manual_command(packages: &[&str]) -> String {
    format!(
        "sudo apt-get update && sudo apt-get install -y {}",
        packages.join(" ")
    )
}

/// The effective user id from the text of `/proc/self/status` (its `Uid:` line:
/// real, effective, saved, filesystem).
pub fn effective_uid(status: &str) -> Option<u32> {
    status
        .lines()
        .find_map(|l| l.strip_prefix("Uid:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// Installs what is missing (one `apt-get update`, one `apt-get install -y`), or
/// prints the command and fails when it cannot.
pub fn ensure(ws: &Workspace) -> Result<(), String> {
    let probe = || -> Vec<(&'static Requirement, bool)> {
        REQUIREMENTS
            .iter()
            .map(|r| (r, r.probe.is_met(&ws.sys_path)))
            .collect()
    };
    let missing = missing_packages(probe());
    if missing.is_empty() {
        let all = missing_packages(REQUIREMENTS.iter().map(|r| (r, false)));
        crate::step(
            "Debian packages",
            &format!("nothing missing (checked what {} provide)", all.join(" ")),
        );
        return Ok(());
    }
    let list = missing.join(" ");
    if sh::which_in("apt-get", &ws.sys_path).is_none() {
        return Err(format!(
            "missing: {}; apt-get is not here (not Debian?): install what provides them (on Debian: {list})",
            unmet_names(&probe())
        ));
    }
    let euid = std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| effective_uid(&s));
    let installer = Installer::decide(euid, || {
        sh::which_in("sudo", &ws.sys_path)
            .is_some_and(|sudo| sh::succeeds(Command::new(sudo).args(["-n", "true"])))
    });
    let (Some(update), Some(install)) = (
        installer.apt_get(&["update", "-q"]),
        installer.apt_get(&[&["install", "-y", "-q"][..], &missing].concat()),
    ) else {
        crate::step(
            "Debian packages",
            &format!("missing {list}; not root and no passwordless sudo, so run this yourself:"),
        );
        println!("    {}", manual_command(&missing));
        return Err(format!(
            "missing Debian packages ({list}): run the command above, then `cargo xtask setup` again"
        ));
    };
    let how = if installer == Installer::Sudo {
        "sudo -n apt-get"
    } else {
        "apt-get"
    };
    // Chromium is most of the download: say why this step takes a while.
    let slow = if missing.contains(&"chromium") {
        "; a few minutes"
    } else {
        ""
    };
    crate::step(
        "Debian packages",
        &format!("installing {list} ({how} update, then install -y{slow})"),
    );
    sh::run_quiet(&mut to_command(&update), "apt-get update")?;
    sh::run_quiet(
        &mut to_command(&install),
        &format!("apt-get install {list}"),
    )?;
    let after = probe();
    if after.iter().any(|(_, met)| !met) {
        return Err(format!(
            "installed {list}, but still not found: {}",
            unmet_names(&after)
        ));
    }
    Ok(())
}

fn unmet_names(results: &[(&Requirement, bool)]) -> String {
    results
        .iter()
        .filter(|(_, met)| !met)
        .map(|(r, _)| r.what)
        .collect::<Vec<_>>()
        .join(", ")
}

fn to_command(argv: &[String]) -> Command {
    let mut cmd = Command::new(&argv[0]);
    cmd.args(&argv[1..]);
    cmd
}

#[cfg(test)]
mod tests {
    use super::*;

    fn req(name: &str) -> &'static Requirement {
        REQUIREMENTS
            .iter()
            .find(|r| r.packages.contains(&name))
            .unwrap_or_else(|| panic!("no requirement provided by {name}"))
    }

    #[test]
    fn nothing_to_install_when_every_probe_passes() {
        assert!(missing_packages(REQUIREMENTS.iter().map(|r| (r, true))).is_empty());
    }

    #[test]
    fn only_the_unmet_requirements_packages_each_once_in_order() {
        let results = REQUIREMENTS.iter().map(|r| {
            let met = !matches!(r.probe, Probe::Chromium | Probe::PkgConfig(_));
            (r, met)
        });
        assert_eq!(missing_packages(results), ["libcomedi-dev", "chromium"]);

        let gcc = req("gcc");
        let twice = [(gcc, false), (req("curl"), true), (gcc, false)];
        assert_eq!(missing_packages(twice), ["gcc", "libc6-dev"]);
    }

    #[test]
    fn every_package_the_tests_need_is_probed() {
        // The list .ci/run installed before the xtask, and what the tests run.
        for p in [
            "libcomedi-dev",
            "pkg-config",
            "gcc",
            "libc6-dev",
            "nodejs",
            "npm",
            "chromium",
            "curl",
            "python3",
            "python3-venv",
            "systemd",
            "procps",
            "nats-server",
        ] {
            req(p);
        }
        let all = missing_packages(REQUIREMENTS.iter().map(|r| (r, false)));
        assert_eq!(all.len(), 14, "{all:?}");
    }

    #[test]
    fn a_daemon_is_looked_for_on_path_then_in_sbin() {
        assert_eq!(
            with_sbin(OsStr::new("/usr/local/bin:/usr/bin:/bin")),
            OsString::from("/usr/local/bin:/usr/bin:/bin:/usr/sbin:/sbin")
        );
        assert_eq!(
            with_sbin(OsStr::new("/usr/sbin:/usr/bin")),
            OsString::from("/usr/sbin:/usr/bin:/sbin"),
            "a directory already on PATH keeps its place"
        );

        // On PATH counts, as for a program; with nothing on PATH, sbin still does.
        let sh = sh::which_in("sh", &std::env::var_os("PATH").unwrap_or_default())
            .expect("sh is on PATH");
        let dir = sh.parent().unwrap().as_os_str();
        assert!(Probe::Daemon("sh").is_met(dir));
        assert!(!Probe::Daemon("no-such-daemon-xtask-0123").is_met(dir));
        let in_sbin = SBIN_DIRS
            .iter()
            .any(|d| sh::is_executable(&Path::new(d).join("nats-server")));
        let nowhere = OsStr::new("/nonexistent-xtask-0123");
        assert_eq!(Probe::Daemon("nats-server").is_met(nowhere), in_sbin);
        assert!(!Probe::Program("nats-server").is_met(nowhere));
    }

    #[test]
    fn apt_get_as_root_with_sudo_or_not_at_all() {
        assert_eq!(
            Installer::decide(Some(0), || panic!("root needs no sudo")),
            Installer::Root
        );
        assert_eq!(Installer::decide(Some(1000), || true), Installer::Sudo);
        assert_eq!(Installer::decide(Some(1000), || false), Installer::Nobody);
        assert_eq!(Installer::decide(None, || false), Installer::Nobody);

        let root = Installer::Root.apt_get(&["install", "-y", "curl"]).unwrap();
        assert_eq!(
            root,
            [
                "env",
                "DEBIAN_FRONTEND=noninteractive",
                "apt-get",
                "install",
                "-y",
                "curl"
            ]
        );
        let sudo = Installer::Sudo.apt_get(&["update"]).unwrap();
        assert_eq!(
            sudo,
            [
                "sudo",
                "-n",
                "env",
                "DEBIAN_FRONTEND=noninteractive",
                "apt-get",
                "update"
            ]
        );
        assert_eq!(Installer::Nobody.apt_get(&["update"]), None);
    }

    #[test]
    fn the_printed_command_installs_exactly_what_is_missing() {
        assert_eq!(
            manual_command(&["libcomedi-dev", "chromium"]),
            "sudo apt-get update && sudo apt-get install -y libcomedi-dev chromium"
        );
    }

    #[test]
    fn effective_uid_is_the_second_uid_field() {
        let status =
            "Name:\txtask\nUmask:\t0022\nUid:\t1000\t0\t0\t0\nGid:\t1000\t1000\t1000\t1000\n";
        assert_eq!(effective_uid(status), Some(0));
        assert_eq!(effective_uid("Uid:\t1000\t1001\t1000\t1000\n"), Some(1001));
        assert_eq!(effective_uid("Name:\tx\n"), None);
        let here = std::fs::read_to_string("/proc/self/status").unwrap();
        assert!(
            effective_uid(&here).is_some(),
            "this machine's status parses"
        );
    }
}
