//! The constants the emulator declares itself (those `comedi-sys` does not need),
//! compared with the installed `comedi.h`: a C program prints each one, the test
//! compares. Same approach as `comedi-sys/tests/header.rs`.

use std::process::Command;

use crate::board::{SDF_DEGLITCH, SDF_DITHER};
use crate::device::{
    COMEDI_INPUT, COMEDI_OUTPUT, INSN_CONFIG, INSN_CONFIG_DIO_INPUT, INSN_CONFIG_DIO_OUTPUT,
    INSN_CONFIG_DIO_QUERY, INSN_INTTRIG, INSN_MASK_READ, INSN_MASK_SPECIAL, INSN_MASK_WRITE,
    SDF_LOCK_OWNER, SDF_LOCKED,
};
use crate::interpose::{
    COMEDI_BUFCONFIG, COMEDI_BUFINFO, COMEDI_DEVCONFIG, COMEDI_SETRSUBD, COMEDI_SETWSUBD,
    COMEDI_SUPPORTED, COMEDI_UNSUPPORTED,
};

fn rust_values() -> Vec<(&'static str, u64)> {
    macro_rules! konst {
        ($($c:ident),* $(,)?) => {
            vec![$((stringify!($c), u64::from($c))),*]
        };
    }
    let mut v = konst![
        SDF_DITHER,
        SDF_DEGLITCH,
        SDF_LOCKED,
        SDF_LOCK_OWNER,
        INSN_MASK_WRITE,
        INSN_MASK_READ,
        INSN_MASK_SPECIAL,
        INSN_CONFIG,
        INSN_INTTRIG,
        INSN_CONFIG_DIO_INPUT,
        INSN_CONFIG_DIO_OUTPUT,
        INSN_CONFIG_DIO_QUERY,
        COMEDI_INPUT,
        COMEDI_OUTPUT,
        COMEDI_SUPPORTED,
        COMEDI_UNSUPPORTED,
        COMEDI_DEVCONFIG,
        COMEDI_BUFCONFIG,
        COMEDI_BUFINFO,
        COMEDI_SETRSUBD,
        COMEDI_SETWSUBD,
    ];
    // The payload layouts the emulator reads as plain words.
    v.extend([
        ("sizeof(comedi_bufconfig)", 32),
        ("sizeof(comedi_bufinfo)", 44),
        ("offsetof(comedi_cmd, subdev)", 0),
        ("sizeof(comedi_cmd)", 80),
    ]);
    v
}

#[test]
fn private_constants_match_the_installed_header() {
    let rust = rust_values();
    let mut src = String::from(
        "#include <stdio.h>\n#include <stddef.h>\n#include <comedilib.h>\nint main(void) {\n",
    );
    for (name, _) in &rust {
        src.push_str(&format!(
            "  printf(\"%s=%llu\\n\", \"{name}\", (unsigned long long)(unsigned int)({name}));\n"
        ));
    }
    src.push_str("  return 0;\n}\n");

    let dir = std::env::temp_dir().join(format!("comedi-emu-header-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let c = dir.join("check.c");
    let exe = dir.join("check");
    std::fs::write(&c, src).unwrap();
    let cflags = Command::new("pkg-config")
        .args(["--cflags", "comedilib"])
        .output()
        .expect("pkg-config runs");
    assert!(
        cflags.status.success(),
        "pkg-config --cflags comedilib failed"
    );
    let cflags = String::from_utf8(cflags.stdout).unwrap();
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
        "the check did not compile:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let run = Command::new(&exe).output().unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let printed = String::from_utf8(run.stdout).unwrap();
    let c_values: std::collections::BTreeMap<&str, u64> = printed
        .lines()
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k, v.parse().unwrap()))
        .collect();
    let wrong: Vec<String> = rust
        .iter()
        .filter(|(name, value)| c_values.get(name) != Some(value))
        .map(|(name, value)| format!("{name}: Rust {value:#x}, C {:?}", c_values.get(name)))
        .collect();
    assert!(
        wrong.is_empty(),
        "differ from comedi.h:\n{}",
        wrong.join("\n")
    );
}
