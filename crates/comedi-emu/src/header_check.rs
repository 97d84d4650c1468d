//! The constants the emulator declares itself (those `comedi-sys` does not need),
//! compared with the installed `comedi.h`: a C program prints each one, the test
//! compares. Same check as `comedi-sys/tests/header.rs` (`motorlab_testkit::header_mismatches`).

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
    let wrong = motorlab_testkit::header_mismatches("comedilib", &["comedilib.h"], &rust_values());
    assert!(
        wrong.is_empty(),
        "differ from comedi.h:\n{}",
        wrong.join("\n")
    );
}
