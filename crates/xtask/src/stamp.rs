//! Stamps: what a step was last done from, so that the step is redone only when that
//! changed.
//!
//! A stamp is a file that holds the step's [`Key`]: the inputs themselves (the
//! requirements files' or the lockfile's contents, the interpreter), not a hash of
//! them. The inputs are small, equal bytes cannot collide, and std has no stable hash
//! to rely on across Rust releases. A stamp lives inside what it describes (the venv,
//! `node_modules`), so deleting that deletes its stamp too, and it is written only
//! after the step succeeded, so an interrupted step is redone.

use std::path::{Path, PathBuf};

/// What a step is done from, as bytes: labelled parts, each with its length, so that
/// no two different lists of parts make the same key.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Key(Vec<u8>);

impl Key {
    /// An empty key.
    pub fn new() -> Key {
        Key::default()
    }

    /// Adds a part: its label, its length and its bytes.
    pub fn part(mut self, label: &str, bytes: &[u8]) -> Key {
        self.0
            .extend_from_slice(format!("{label} {}\n", bytes.len()).as_bytes());
        self.0.extend_from_slice(bytes);
        self.0.push(b'\n');
        self
    }

    /// Adds a file's contents, labelled with its name as given.
    pub fn file(self, label: &str, path: &Path) -> Result<Key, String> {
        let bytes = std::fs::read(path).map_err(|e| format!("reading {}: {e}", path.display()))?;
        Ok(self.part(label, &bytes))
    }

    /// The key's bytes, as the stamp stores them.
    pub fn as_bytes(&self) -> &[u8] {
        &self.0
    }
}

/// A stamp file.
#[derive(Debug, Clone)]
pub struct Stamp(PathBuf);

impl Stamp {
    /// The stamp stored at `path`.
    pub fn at(path: PathBuf) -> Stamp {
        Stamp(path)
    }

    /// Whether the step was last done from exactly `key`.
    pub fn is_current(&self, key: &Key) -> bool {
        std::fs::read(&self.0).is_ok_and(|stored| stored == key.as_bytes())
    }

    /// Records that the step was done from `key`.
    pub fn record(&self, key: &Key) -> Result<(), String> {
        std::fs::write(&self.0, key.as_bytes())
            .map_err(|e| format!("writing the stamp {}: {e}", self.0.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("xtask-stamp-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn a_stamp_is_current_only_for_the_key_it_recorded() {
        let dir = scratch("record");
        let stamp = Stamp::at(dir.join("stamp"));
        let key = Key::new().part("python", b"3.11.7");
        assert!(!stamp.is_current(&key), "no stamp yet");
        stamp.record(&key).unwrap();
        assert!(stamp.is_current(&key));
        assert!(!stamp.is_current(&Key::new().part("python", b"3.11.8")));
        assert!(!stamp.is_current(&Key::new()));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn changing_a_file_changes_the_key() {
        let dir = scratch("file");
        let req = dir.join("requirements.txt");
        std::fs::write(&req, "websockets==17.4\n").unwrap();
        let stamp = Stamp::at(dir.join("stamp"));
        let before = Key::new().file("requirements.txt", &req).unwrap();
        stamp.record(&before).unwrap();
        assert!(stamp.is_current(&Key::new().file("requirements.txt", &req).unwrap()));
        std::fs::write(&req, "websockets==17.5\n").unwrap();
        let after = Key::new().file("requirements.txt", &req).unwrap();
        assert_ne!(before, after);
        assert!(!stamp.is_current(&after));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn parts_cannot_run_into_each_other() {
        // Without the lengths these two would be the same bytes ("a\nx\nb\ny\n").
        let a = Key::new().part("a", b"x\nb\ny");
        let b = Key::new().part("a", b"x").part("b", b"y");
        assert_ne!(a, b);
        // The label counts: the same contents under another name is another key.
        assert_ne!(Key::new().part("a", b"1"), Key::new().part("b", b"1"));
    }

    #[test]
    fn a_missing_file_is_an_error_naming_it() {
        let err = Key::new()
            .file("nothing", Path::new("/nonexistent/requirements.txt"))
            .unwrap_err();
        assert!(err.contains("/nonexistent/requirements.txt"), "{err}");
    }
}
