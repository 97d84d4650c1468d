//! One daemon per storage directory and per card: exclusive `flock(2)` locks, taken
//! before anything is written.
//!
//! The key decision: **`flock`, held for the daemon's life, with the holder's PID
//! written into the lock file.** The kernel releases a `flock` when its process dies
//! (even by `kill -9`), so a stale lock never blocks the next start and nothing has
//! to be cleaned up by hand; a second daemon fails at once (non-blocking) with one
//! message naming what is locked and by which PID. `flock` locks belong to an open
//! file, not a process, so a second daemon in the same process is refused too (the
//! tests rely on it). `fcntl` locks would tell the holder's PID themselves but are
//! per process and silently shared by two daemons in one.
//!
//! - **Storage**: `motorlab.lock` in `[storage] dir`, taken before the database is
//!   opened, so a second daemon never marks the first one's running experiment
//!   `interrupted`.
//! - **Card**: the Comedi device node itself (`/dev/comediN`), opened read-only
//!   just to hold the lock, so two daemons with different storage still cannot drive
//!   one output. The simulated card is in-process and drives nothing: it needs no
//!   lock. A node that does not exist is left to the card's own open, which names it
//!   (the emulated card's paths exist only inside libcomedi's interposer).

use std::fs::File;
use std::io::{Read, Seek, Write};
use std::path::{Path, PathBuf};

use motorlab_daq::CardSetup;
use rustix::fs::{FlockOperation, flock};

/// The lock file's name inside `[storage] dir`.
pub const LOCK_FILE: &str = "motorlab.lock";

/// Why a lock could not be taken.
#[derive(Debug, thiserror::Error)]
pub enum LockError {
    /// Another daemon holds it.
    #[error(
        "{what} {path} is in use by another motorlab daemon ({holder}); stop that daemon first, or give this one its own {remedy}"
    )]
    Held {
        /// "storage directory" or "card".
        what: &'static str,
        /// The directory or device node.
        path: String,
        /// "PID 1234", or why it is not known.
        holder: String,
        /// The setting to change.
        remedy: &'static str,
    },
    /// The lock file or node could not be opened or locked.
    #[error("cannot lock {path}: {source}")]
    Io {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
}

/// The locks a running daemon holds; released when dropped (or when the process
/// dies).
#[derive(Debug)]
pub struct Locks {
    _storage: File,
    _card: Option<File>,
}

impl Locks {
    /// Takes the storage directory's lock (creating the directory and the lock file)
    /// and the card's, or says who holds them.
    pub fn acquire(storage_dir: &Path, card: &CardSetup) -> Result<Locks, LockError> {
        let storage = lock_storage(storage_dir)?;
        let card = match card {
            CardSetup::Sim(_) => None,
            CardSetup::Comedi(cfg) => lock_node(&cfg.device)?,
        };
        Ok(Locks {
            _storage: storage,
            _card: card,
        })
    }
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> LockError + '_ {
    move |source| LockError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Locks `dir/motorlab.lock` and writes this process's PID into it.
pub fn lock_storage(dir: &Path) -> Result<File, LockError> {
    std::fs::create_dir_all(dir).map_err(io(dir))?;
    let path = dir.join(LOCK_FILE);
    let mut file = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .open(&path)
        .map_err(io(&path))?;
    if !try_lock(&file).map_err(io(&path))? {
        return Err(LockError::Held {
            what: "storage directory",
            path: dir.display().to_string(),
            holder: holder(&mut file, &path),
            remedy: "[storage] dir (or --storage)",
        });
    }
    // Ours now: the PID a refused daemon will name. Best effort; the lock is what
    // protects, the PID only explains.
    let _ = file
        .set_len(0)
        .and_then(|()| file.rewind())
        .and_then(|()| writeln!(file, "{}", std::process::id()))
        .and_then(|()| file.sync_data());
    Ok(file)
}

/// Locks a device node; None when it does not exist (the card's open reports that).
fn lock_node(node: &PathBuf) -> Result<Option<File>, LockError> {
    let file = match File::open(node) {
        Ok(f) => f,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(io(node)(e)),
    };
    if !try_lock(&file).map_err(io(node))? {
        return Err(LockError::Held {
            what: "card",
            path: node.display().to_string(),
            // A device node carries no PID; /proc tells who has it open.
            holder: holders_of(node),
            remedy: "card (card.comedi.device)",
        });
    }
    Ok(Some(file))
}

/// Takes an exclusive lock without waiting: false when another open file has it.
fn try_lock(file: &File) -> std::io::Result<bool> {
    match flock(file, FlockOperation::NonBlockingLockExclusive) {
        Ok(()) => Ok(true),
        Err(rustix::io::Errno::WOULDBLOCK) => Ok(false),
        Err(e) => Err(e.into()),
    }
}

/// The PID the holder wrote into the lock file.
fn holder(file: &mut File, path: &Path) -> String {
    let mut text = String::new();
    let _ = file.rewind().and_then(|()| file.read_to_string(&mut text));
    match text.trim().parse::<u32>() {
        Ok(pid) => format!("PID {pid}, lock file {}", path.display()),
        Err(_) => format!("PID not recorded yet, lock file {}", path.display()),
    }
}

/// The PIDs of the processes that have `node` open (from `/proc/*/fd`; only those
/// this user may inspect).
fn holders_of(node: &Path) -> String {
    let mut pids = Vec::new();
    let me = std::process::id();
    if let Ok(procs) = std::fs::read_dir("/proc") {
        for p in procs.flatten() {
            let Some(pid) = p.file_name().to_str().and_then(|s| s.parse::<u32>().ok()) else {
                continue;
            };
            let Ok(fds) = std::fs::read_dir(p.path().join("fd")) else {
                continue;
            };
            if pid != me
                && fds
                    .flatten()
                    .any(|fd| std::fs::read_link(fd.path()).is_ok_and(|t| t == node))
            {
                pids.push(pid.to_string());
            }
        }
    }
    if pids.is_empty() {
        "PID not visible to this user".to_string()
    } else {
        format!("PID {}", pids.join(", "))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // A regular file stands in for the device node: flock works the same on both.
    #[test]
    fn a_card_node_is_locked_once() {
        let dir = tempfile::tempdir().unwrap();
        let node = dir.path().join("comedi0");
        std::fs::write(&node, b"").unwrap();
        let first = lock_node(&node).unwrap();
        assert!(first.is_some());
        let err = lock_node(&node).unwrap_err().to_string();
        assert!(err.contains("card"), "{err}");
        assert!(err.contains(&node.display().to_string()), "{err}");
        drop(first);
        assert!(
            lock_node(&node).unwrap().is_some(),
            "released with its file"
        );
    }

    #[test]
    fn a_missing_node_is_left_to_the_card() {
        assert!(
            lock_node(&PathBuf::from("/dev/comedi-absent7"))
                .unwrap()
                .is_none()
        );
    }
}
