//! Builds the dashboard (`web/`, with Node.js) into `$OUT_DIR/dashboard`, which the
//! crate embeds, so that a bench PC needs only the binary.
//!
//! - `MOTORLAB_WEB_DIST=DIR`: embed an already built dashboard from DIR instead.
//! - Otherwise the sources are copied into `$OUT_DIR` and built there (`npm ci`,
//!   `npm run build`), never in the source tree, so parallel builds cannot collide.
//! - Without npm the build stops with one message saying what to install. It never
//!   embeds an empty page.

use std::path::{Path, PathBuf};
use std::process::Command;

/// What of `web/` the build reads.
const SOURCES: [&str; 6] = [
    "package.json",
    "package-lock.json",
    "index.html",
    "vite.config.js",
    "src",
    "public",
];

fn main() {
    println!("cargo:rerun-if-env-changed=MOTORLAB_WEB_DIST");
    let out = PathBuf::from(std::env::var("OUT_DIR").expect("cargo sets OUT_DIR"));
    let dest = out.join("dashboard");
    let _ = std::fs::remove_dir_all(&dest);

    if let Ok(dist) = std::env::var("MOTORLAB_WEB_DIST") {
        let dist = PathBuf::from(dist);
        if !dist.join("index.html").is_file() {
            fail(&format!(
                "MOTORLAB_WEB_DIST={}: no index.html there (build it with `npm run build` in web/)",
                dist.display()
            ));
        }
        copy_dir(&dist, &dest);
        return;
    }

    let web = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../web");
    for s in SOURCES {
        println!("cargo:rerun-if-changed={}", web.join(s).display());
    }
    if !web.join("package.json").is_file() {
        fail(&format!(
            "{}: no package.json: the dashboard's sources are missing",
            web.display()
        ));
    }
    let npm = std::env::var("NPM").unwrap_or_else(|_| "npm".to_string());
    match Command::new(&npm).arg("--version").output() {
        Ok(o) if o.status.success() => {}
        _ => fail(
            "the dashboard is built with Node.js, and `npm` was not found.\n\
             Install Node.js 20 or newer with npm (Debian: sudo apt-get install -y nodejs npm),\n\
             then build again. The first build downloads the dashboard's packages from the npm registry.",
        ),
    }
    let work = out.join("web");
    let _ = std::fs::create_dir_all(&work);
    for s in SOURCES {
        let from = web.join(s);
        let to = work.join(s);
        if from.is_dir() {
            let _ = std::fs::remove_dir_all(&to);
            copy_dir(&from, &to);
        } else if from.is_file()
            && let Err(e) = std::fs::copy(&from, &to)
        {
            fail(&format!("copying {}: {e}", from.display()));
        }
    }
    // `npm ci` only when the lockfile changed since the last install here.
    let stamp = work.join("node_modules/.motorlab-lock");
    let lock = std::fs::read(work.join("package-lock.json")).unwrap_or_default();
    if std::fs::read(&stamp).ok().as_deref() != Some(lock.as_slice()) {
        run(
            Command::new(&npm)
                .args(["ci", "--no-audit", "--no-fund", "--loglevel=error"])
                .current_dir(&work),
            "npm ci (installing the dashboard's packages)",
        );
        let _ = std::fs::write(&stamp, &lock);
    }
    run(
        Command::new(&npm)
            .args(["run", "build", "--", "--outDir"])
            .arg(&dest)
            .arg("--emptyOutDir")
            .current_dir(&work),
        "npm run build (building the dashboard)",
    );
    if !dest.join("index.html").is_file() {
        fail("the dashboard's build produced no index.html");
    }
}

fn run(cmd: &mut Command, what: &str) {
    match cmd.output() {
        Ok(o) if o.status.success() => {}
        Ok(o) => fail(&format!(
            "{what} failed:\n{}{}",
            String::from_utf8_lossy(&o.stdout),
            String::from_utf8_lossy(&o.stderr)
        )),
        Err(e) => fail(&format!("{what}: {e}")),
    }
}

fn copy_dir(from: &Path, to: &Path) {
    if let Err(e) = std::fs::create_dir_all(to) {
        fail(&format!("creating {}: {e}", to.display()));
    }
    let entries = match std::fs::read_dir(from) {
        Ok(e) => e,
        Err(e) => fail(&format!("reading {}: {e}", from.display())),
    };
    for entry in entries.flatten() {
        let path = entry.path();
        let target = to.join(entry.file_name());
        if path.is_dir() {
            copy_dir(&path, &target);
        } else if let Err(e) = std::fs::copy(&path, &target) {
            fail(&format!("copying {}: {e}", path.display()));
        }
    }
}

fn fail(message: &str) -> ! {
    eprintln!("\nmotorlab-server: {message}\n");
    std::process::exit(1);
}
