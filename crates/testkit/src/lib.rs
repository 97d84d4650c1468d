//! # motorlab-testkit: test support
//!
//! What the crates' tests share: a counting global allocator, a check of
//! hand-written FFI declarations against an installed C header, the fixed
//! configuration of the property-based (fuzz) tests, [`fixed_cases`], the
//! dashboard's Node.js tools checked before a test runs them, [`node`], what
//! the kernel will grant the real-time loop, [`privileges`], Parquet files as an
//! independent reader sees them, [`pyarrow`], and a real nats-server with nats-py's
//! reading of its streams, buckets and subjects, [`nats`]. The programs the tests
//! run are found through [`tools`]: where `cargo xtask setup` installed them
//! (`target/xtask`), else on PATH.
//!
//! [`CountingAllocator`] forwards to the system allocator and counts the calls made
//! on one thread while [`heap_calls_in`] measures — allocations, reallocations and,
//! if asked, frees. Counting is per thread (const-initialised thread-locals, which
//! never allocate themselves), so the test harness's other threads do not disturb
//! the count. A test binary installs it with:
//!
//! ```ignore
//! #[global_allocator]
//! static GLOBAL: motorlab_testkit::CountingAllocator = motorlab_testkit::CountingAllocator;
//! ```

pub mod nats;
pub mod node;
pub mod privileges;
pub mod pyarrow;
pub mod tools;

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::process::Command;
use std::sync::atomic::{AtomicUsize, Ordering};

thread_local! {
    static COUNTING: Cell<Option<Count>> = const { Cell::new(None) };
    static CALLS: Cell<usize> = const { Cell::new(0) };
}

/// What [`heap_calls_in`] counts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Count {
    /// Allocations and reallocations.
    Allocations,
    /// Allocations, reallocations and frees: the heap not touched at all.
    HeapCalls,
}

/// The system allocator, counting calls on a thread that is measuring.
#[derive(Debug, Clone, Copy, Default)]
pub struct CountingAllocator;

fn note(is_free: bool) {
    // try_with: thread-locals may already be gone while a thread exits.
    let _ = COUNTING.try_with(|c| match c.get() {
        Some(Count::HeapCalls) => bump(),
        Some(Count::Allocations) if !is_free => bump(),
        _ => {}
    });
}

fn bump() {
    let _ = CALLS.try_with(|n| n.set(n.get() + 1));
}

// SAFETY: every call is forwarded unchanged to `System`, which upholds the
// GlobalAlloc contract; the bookkeeping only touches const-initialised
// thread-local `Cell`s, which never allocate.
unsafe impl GlobalAlloc for CountingAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(false);
        // SAFETY: the caller's contract is passed through.
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(false);
        // SAFETY: the caller's contract is passed through.
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(false);
        // SAFETY: the caller's contract is passed through.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        note(true);
        // SAFETY: the caller's contract is passed through.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// Runs `f` and returns how many of `what` it made on this thread. Meaningful only in
/// a binary whose global allocator is [`CountingAllocator`]; anywhere else it
/// returns 0, so [`is_installed`] should be asserted first.
pub fn heap_calls_in(what: Count, f: impl FnOnce()) -> usize {
    CALLS.with(|n| n.set(0));
    COUNTING.with(|c| c.set(Some(what)));
    f();
    COUNTING.with(|c| c.set(None));
    CALLS.with(Cell::get)
}

/// Whether the global allocator counts (so that a zero count means something).
pub fn is_installed() -> bool {
    heap_calls_in(Count::Allocations, || {
        std::hint::black_box(Box::new(0u8));
    }) == 1
}

/// Compares values declared in Rust with the C header of a pkg-config package: a C
/// program that includes `headers` (with `pkg-config --cflags pkg`) prints every
/// expression, and each one whose value differs from the Rust side is returned as a
/// line naming it. An expression is C, or `sizeof T` / `offsetof T.field` for a
/// struct's size and a field's offset. Values are compared as `unsigned int`.
///
/// Panics (failing the test) when pkg-config or the C compiler (`$CC`, else `cc`)
/// cannot run or the program does not compile, with their messages.
pub fn header_mismatches(pkg: &str, headers: &[&str], values: &[(&str, u64)]) -> Vec<String> {
    static RUN: AtomicUsize = AtomicUsize::new(0);
    let mut src = String::from("#include <stdio.h>\n#include <stddef.h>\n");
    for h in headers {
        src.push_str(&format!("#include <{h}>\n"));
    }
    src.push_str("int main(void) {\n");
    for (name, _) in values {
        let expr = if let Some(t) = name.strip_prefix("sizeof ") {
            format!("sizeof({t})")
        } else if let Some((t, f)) = name
            .strip_prefix("offsetof ")
            .and_then(|r| r.split_once('.'))
        {
            format!("offsetof({t}, {f})")
        } else {
            name.to_string()
        };
        src.push_str(&format!(
            "  printf(\"%s=%llu\\n\", \"{name}\", (unsigned long long)(unsigned int)({expr}));\n"
        ));
    }
    src.push_str("  return 0;\n}\n");

    let dir = std::env::temp_dir().join(format!(
        "motorlab-header-{}-{}",
        std::process::id(),
        RUN.fetch_add(1, Ordering::Relaxed)
    ));
    std::fs::create_dir_all(&dir).expect("a temporary directory");
    let (c, exe) = (dir.join("check.c"), dir.join("check"));
    std::fs::write(&c, src).expect("writing the C program");
    let cflags = Command::new("pkg-config")
        .args(["--cflags", pkg])
        .output()
        .expect("pkg-config runs");
    assert!(cflags.status.success(), "pkg-config --cflags {pkg} failed");
    let cflags = String::from_utf8(cflags.stdout).expect("pkg-config prints text");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".to_string());
    let out = Command::new(&cc)
        .args(cflags.split_whitespace())
        .arg(&c)
        .arg("-o")
        .arg(&exe)
        .output()
        .unwrap_or_else(|e| panic!("running the C compiler `{cc}`: {e}"));
    assert!(
        out.status.success(),
        "the header check did not compile:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = Command::new(&exe).output().expect("the check runs");
    let _ = std::fs::remove_dir_all(&dir);
    assert!(run.status.success(), "the header check failed to run");
    let printed = String::from_utf8(run.stdout).expect("the check prints text");
    let from_c: BTreeMap<&str, u64> = printed
        .lines()
        .filter_map(|l| l.rsplit_once('='))
        .filter_map(|(k, v)| Some((k, v.parse().ok()?)))
        .collect();
    values
        .iter()
        .filter(|(name, value)| from_c.get(name) != Some(value))
        .map(|(name, value)| format!("{name}: Rust {value:#x}, C {:?}", from_c.get(name)))
        .collect()
}

/// The seed of every property-based test.
pub const PROPTEST_SEED: u64 = 20_260_501;

/// A proptest configuration running `n` cases from [`PROPTEST_SEED`], with no
/// failure files: the same cases on every run, so CI cannot pass or fail by chance.
/// Change the seed by hand to explore others.
pub fn fixed_cases(n: u32) -> proptest::test_runner::Config {
    proptest::test_runner::Config {
        cases: n,
        failure_persistence: Some(Box::new(proptest::test_runner::FileFailurePersistence::Off)),
        rng_seed: proptest::test_runner::RngSeed::Fixed(PROPTEST_SEED),
        ..proptest::test_runner::Config::default()
    }
}
