//! The hand-written bindings against the installed C header: compiles a C program
//! with `comedilib.h` (flags from `pkg-config --cflags comedilib`) that prints the size
//! and field offsets of every struct and the value of every constant declared in
//! `src/lib.rs`, and compares them with the Rust declarations. A comedilib upgrade that
//! moves a field or renumbers a constant fails here, naming it.

use std::mem::{offset_of, size_of};

use comedi_sys::*;

/// (name as printed by the C program, the Rust value).
fn rust_values() -> Vec<(&'static str, u64)> {
    macro_rules! size {
        ($t:ident) => {
            (concat!("sizeof ", stringify!($t)), size_of::<$t>() as u64)
        };
    }
    macro_rules! off {
        ($t:ident, $f:ident) => {
            off!($t, $f, $f)
        };
        ($t:ident, $rust:ident, $c:ident) => {
            (
                concat!("offsetof ", stringify!($t), ".", stringify!($c)),
                offset_of!($t, $rust) as u64,
            )
        };
    }
    macro_rules! konst {
        ($($c:ident),* $(,)?) => {
            vec![$((stringify!($c), $c as u32 as u64)),*]
        };
    }
    let mut v = vec![
        size!(comedi_range),
        off!(comedi_range, min),
        off!(comedi_range, max),
        off!(comedi_range, unit),
        size!(comedi_polynomial_t),
        off!(comedi_polynomial_t, coefficients),
        off!(comedi_polynomial_t, expansion_origin),
        off!(comedi_polynomial_t, order),
        size!(comedi_insn),
        off!(comedi_insn, insn),
        off!(comedi_insn, n),
        off!(comedi_insn, data),
        off!(comedi_insn, subdev),
        off!(comedi_insn, chanspec),
        off!(comedi_insn, unused),
        size!(comedi_insnlist),
        off!(comedi_insnlist, n_insns),
        off!(comedi_insnlist, insns),
        size!(comedi_devinfo),
        off!(comedi_devinfo, version_code),
        off!(comedi_devinfo, n_subdevs),
        off!(comedi_devinfo, driver_name),
        off!(comedi_devinfo, board_name),
        off!(comedi_devinfo, read_subdevice),
        off!(comedi_devinfo, write_subdevice),
        off!(comedi_devinfo, unused),
        size!(comedi_subdinfo),
        off!(comedi_subdinfo, type_, type),
        off!(comedi_subdinfo, n_chan),
        off!(comedi_subdinfo, subd_flags),
        off!(comedi_subdinfo, timer_type),
        off!(comedi_subdinfo, len_chanlist),
        off!(comedi_subdinfo, maxdata),
        off!(comedi_subdinfo, flags),
        off!(comedi_subdinfo, range_type),
        off!(comedi_subdinfo, settling_time_0),
        off!(comedi_subdinfo, insn_bits_support),
        off!(comedi_subdinfo, unused),
        size!(comedi_chaninfo),
        off!(comedi_chaninfo, subdev),
        off!(comedi_chaninfo, maxdata_list),
        off!(comedi_chaninfo, flaglist),
        off!(comedi_chaninfo, rangelist),
        size!(comedi_rangeinfo),
        off!(comedi_rangeinfo, range_type),
        off!(comedi_rangeinfo, range_ptr),
        size!(comedi_krange),
        off!(comedi_krange, min),
        off!(comedi_krange, max),
        off!(comedi_krange, flags),
        size!(lsampl_t),
        size!(sampl_t),
    ];
    v.extend(konst![
        AREF_GROUND,
        AREF_COMMON,
        AREF_DIFF,
        AREF_OTHER,
        COMEDI_SUBD_UNUSED,
        COMEDI_SUBD_AI,
        COMEDI_SUBD_AO,
        COMEDI_SUBD_DI,
        COMEDI_SUBD_DO,
        COMEDI_SUBD_DIO,
        COMEDI_SUBD_COUNTER,
        COMEDI_SUBD_TIMER,
        COMEDI_SUBD_MEMORY,
        COMEDI_SUBD_CALIB,
        COMEDI_SUBD_PROC,
        COMEDI_SUBD_SERIAL,
        COMEDI_SUBD_PWM,
        SDF_BUSY,
        SDF_MAXDATA,
        SDF_FLAGS,
        SDF_RANGETYPE,
        SDF_CMD,
        SDF_SOFT_CALIBRATED,
        SDF_CMD_WRITE,
        SDF_CMD_READ,
        SDF_READABLE,
        SDF_WRITABLE,
        SDF_INTERNAL,
        SDF_GROUND,
        SDF_COMMON,
        SDF_DIFF,
        SDF_OTHER,
        SDF_LSAMPL,
        INSN_READ,
        INSN_WRITE,
        INSN_BITS,
        INSN_GTOD,
        INSN_WAIT,
        UNIT_volt,
        UNIT_mA,
        UNIT_none,
        COMEDI_OOR_NUMBER,
        COMEDI_OOR_NAN,
        COMEDI_TO_PHYSICAL,
        COMEDI_FROM_PHYSICAL,
        COMEDI_NOERROR,
        COMEDI_NAMELEN,
        COMEDI_MAX_NUM_POLYNOMIAL_COEFFICIENTS,
        COMEDI_DEVINFO,
        COMEDI_SUBDINFO,
        COMEDI_CHANINFO,
        COMEDI_LOCK,
        COMEDI_UNLOCK,
        COMEDI_CANCEL,
        COMEDI_RANGEINFO,
        COMEDI_CMD,
        COMEDI_CMDTEST,
        COMEDI_INSNLIST,
        COMEDI_INSN,
        COMEDI_POLL,
    ]);
    v.push(("CR_PACK(7,3,2)", CR_PACK(7, 3, 2) as u64));
    v.push(("CR_CHAN(0x02030007)", CR_CHAN(0x0203_0007) as u64));
    v.push(("CR_RANGE(0x02030007)", CR_RANGE(0x0203_0007) as u64));
    v.push(("CR_AREF(0x02030007)", CR_AREF(0x0203_0007) as u64));
    v.push(("RANGE_LENGTH(0x01020004)", RANGE_LENGTH(0x0102_0004) as u64));
    v
}

#[test]
fn bindings_match_the_installed_header() {
    let mismatches = motorlab_testkit::header_mismatches(
        "comedilib",
        &["comedilib.h", "comedi_errno.h"],
        &rust_values(),
    );
    assert!(
        mismatches.is_empty(),
        "bindings differ from the header:\n{}",
        mismatches.join("\n")
    );
}

#[test]
fn the_library_links_and_answers() {
    // A call that needs no device proves the link: comedilib's own error strings.
    // SAFETY: comedi_strerror returns a pointer to a static NUL-terminated string.
    let text = unsafe { std::ffi::CStr::from_ptr(comedi_strerror(COMEDI_NOERROR)) };
    assert!(!text.to_bytes().is_empty());
}
