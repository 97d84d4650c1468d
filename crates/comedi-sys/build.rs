//! Finds libcomedi through pkg-config (`comedilib`). When it is missing, the build stops
//! with one message that says which package to install, instead of a linker error.

fn main() {
    match pkg_config::Config::new()
        .atleast_version("0.10")
        .probe("comedilib")
    {
        Ok(lib) => {
            // Exported to dependents as DEP_COMEDI_INCLUDE (the header check uses it).
            if let Some(dir) = lib.include_paths.first() {
                println!("cargo:include={}", dir.display());
            }
        }
        Err(e) => {
            // The hint goes last, where a reader of a long build log looks first.
            eprintln!(
                "pkg-config said: {e}\n\n\
                 comedi-sys: libcomedi was not found through pkg-config (package `comedilib`).\n\
                 Install it with:  sudo apt-get install libcomedi-dev   (Debian/Ubuntu)\n\
                 Only `--features comedi` builds and the Comedi tests need it; the simulated\n\
                 card does not.\n"
            );
            std::process::exit(1);
        }
    }
}
