//! Makes Cargo rebuild the crate when the dashboard bundle changes, and stops with
//! one message when it is missing.
//!
//! Key decision: the built dashboard is committed at `web/dist/` (built there by
//! `npm run build`), and `src/dashboard.rs` embeds it as it is, so building the
//! daemon needs neither Node.js nor the network. Nothing is built here.
//!
//! Why a build script at all: `include_dir!` embeds each file with `include_bytes!`,
//! so rustc already notices a changed or deleted file, but not a new one (tracking a
//! directory needs the nightly-only `proc_macro::tracked_path`). A rebuild of the
//! bundle renames its hashed assets; index.html changes with them, but a file added
//! on its own (say a favicon) would not be embedded until something else changed.
//! `rerun-if-changed` on the directory makes Cargo scan it recursively (additions,
//! changes, deletions); when nothing in it changed, the script does not run and the
//! crate is not recompiled.

use std::path::Path;

fn main() {
    // crates/server → the workspace root, where web/ is (as in dashboard.rs).
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).ancestors().nth(2);
    let dist = root
        .expect("crates/server is two levels down")
        .join("web/dist");
    println!("cargo:rerun-if-changed={}", dist.display());
    if !dist.join("index.html").is_file() {
        // Without this, include_dir! fails with a bare "not a directory" (or embeds a
        // page-less directory that every request answers with 404).
        eprintln!(
            "\nmotorlab-server: {}: no index.html. The dashboard bundle is committed \
             there: restore it (`git checkout -- web/dist`) or rebuild it \
             (`cd web && npm ci && npm run build`).\n",
            dist.display()
        );
        std::process::exit(1);
    }
}
