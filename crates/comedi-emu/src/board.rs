//! The emulated board: driver and board names and the subdevice table.
//!
//! The table is the one `ni_E_init()` (Linux `drivers/comedi/drivers/ni_mio_common.c`)
//! builds for the `ni_pcimio` board entry `pci-6229` (`ni_pcimio.c`: 32 AI channels,
//! 16 bit, gain table `ai_gain_622x`; 4 AO channels, 16 bit, `range_bipolar10`;
//! 32 DIO lines; no 8255; M series), after `__comedi_device_postconfig()` (`drivers.c`)
//! filled the defaults (`range_unknown` where a driver set no range table,
//! `len_chanlist` 1).
//!
//! The kernel sets the command flags (`SDF_CMD_READ`/`SDF_CMD_WRITE`, `len_chanlist`
//! 512/4, the read and write subdevices) only when the card got an interrupt. The
//! emulator does no streaming, so it describes the card as `ni_pcimio` attaches it
//! **without an IRQ**: instruction mode only, no `SDF_CMD*` flags, `len_chanlist` 1,
//! no read/write subdevice. That is a configuration the real driver produces, so the
//! table stays honest: `COMEDI_CMD` answers EIO ("subdevice does not support
//! commands") exactly as the kernel does for such a card.

use comedi_sys::{
    COMEDI_SUBD_AI, COMEDI_SUBD_AO, COMEDI_SUBD_CALIB, COMEDI_SUBD_COUNTER, COMEDI_SUBD_DIO,
    COMEDI_SUBD_MEMORY, COMEDI_SUBD_SERIAL, COMEDI_SUBD_UNUSED, SDF_COMMON, SDF_DIFF, SDF_GROUND,
    SDF_INTERNAL, SDF_LSAMPL, SDF_OTHER, SDF_READABLE, SDF_SOFT_CALIBRATED, SDF_WRITABLE,
    UNIT_none, comedi_krange,
};

/// `SDF_DITHER` (`comedi.h`): can do dithering. Not in `comedi-sys`; checked against the
/// header by the unit test `header_check`.
pub(crate) const SDF_DITHER: u32 = 0x0100_0000;
/// `SDF_DEGLITCH` (`comedi.h`): can do deglitching.
pub(crate) const SDF_DEGLITCH: u32 = 0x0200_0000;

/// How a subdevice behaves under instructions (what the driver wired to
/// `insn_read`/`insn_write`/`insn_bits`/`insn_config`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Kind {
    /// `COMEDI_SUBD_UNUSED`: every instruction fails with EIO.
    Unused,
    /// Analog input: `ni_ai_insn_read`; no `insn_write` (EINVAL).
    Ai,
    /// Analog output: `ni_ao_insn_write`; `insn_read` reads back the last value written
    /// (`comedi_alloc_subdev_readback`).
    Ao,
    /// Digital lines with `insn_bits` (DIO, PFI, RTSI): `INSN_READ`/`INSN_WRITE` are
    /// emulated on top of the bits (`insn_rw_emulate_bits`), `INSN_CONFIG` sets and
    /// queries the direction.
    Dio,
    /// M-series calibration subdevice: only `insn_config` (the PWM used for AI
    /// nonlinearity calibration), which the emulator does not model (EINVAL).
    Calib,
    /// The EEPROM: read-only bytes; the emulated one is erased (every byte 0xff).
    Eeprom,
    /// The serial subdevice: only `insn_config`, not modelled (EINVAL).
    Serial,
    /// A general-purpose counter: channel 0 the count, 1 and 2 the load registers. The
    /// emulated counters have no clock: they hold what was written.
    Counter,
    /// The frequency output: holds its divider.
    FreqOut,
}

/// One subdevice as the kernel describes it.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Subdevice {
    /// Instruction behaviour.
    pub(crate) kind: Kind,
    /// `COMEDI_SUBD_*`.
    pub(crate) type_: i32,
    /// Number of channels.
    pub(crate) n_chan: u32,
    /// `SDF_*` as set by the driver (`SDF_BUSY`, `SDF_LOCKED`, … are added per request).
    pub(crate) flags: u32,
    /// Maximum raw value.
    pub(crate) maxdata: u32,
    /// The range table; empty for UNUSED (the kernel leaves `range_table` NULL).
    pub(crate) ranges: Vec<comedi_krange>,
    /// Whether the driver has `insn_bits` (`insn_bits_support` 1, else 2).
    pub(crate) has_insn_bits: bool,
}

impl Subdevice {
    fn unused() -> Subdevice {
        Subdevice {
            kind: Kind::Unused,
            type_: COMEDI_SUBD_UNUSED,
            n_chan: 0,
            flags: 0,
            maxdata: 0,
            ranges: Vec::new(),
            has_insn_bits: false,
        }
    }

    /// The range of `range` in volts (or the range's unit), if it exists. Computed as
    /// libcomedi does (`krange × 1e-6`), so both sides agree to the last bit.
    pub(crate) fn range_volts(&self, range: u32) -> Option<(f64, f64)> {
        self.ranges
            .get(range as usize)
            .map(|r| (f64::from(r.min) * 1e-6, f64::from(r.max) * 1e-6))
    }
}

/// `BIP_RANGE(v)` of `comedidev.h`, with `v` in µV.
const fn bip(micro: i32) -> comedi_krange {
    comedi_krange {
        min: -micro,
        max: micro,
        flags: 0,
    }
}

/// `range_unknown` (`range.c`): 0…1, no unit.
const RANGE_UNKNOWN: comedi_krange = comedi_krange {
    min: 0,
    max: 1_000_000,
    flags: UNIT_none,
};

/// `range_digital`, which `comedidev.h` defines as `range_unipolar5`: 0…5 V.
const RANGE_DIGITAL: comedi_krange = comedi_krange {
    min: 0,
    max: 5_000_000,
    flags: 0,
};

/// A board behind the emulated device node: driver name, board name and the subdevice
/// table the kernel would report.
#[derive(Debug, Clone, PartialEq)]
pub struct Board {
    pub(crate) driver_name: String,
    pub(crate) board_name: String,
    pub(crate) subdevices: Vec<Subdevice>,
}

impl Board {
    /// The `ni_pcimio` layout of an NI PCI-6229 (attached without an IRQ, see the module
    /// docs), 14 subdevices:
    ///
    /// | # | type | channels | maxdata | ranges | flags |
    /// |---|---|---|---|---|---|
    /// | 0 | AI | 32 | 65535 | ±10, ±5, ±1, ±0.2 V | READABLE DIFF DITHER GROUND COMMON OTHER SOFT_CALIBRATED |
    /// | 1 | AO | 4 | 65535 | ±10 V | WRITABLE DEGLITCH GROUND SOFT_CALIBRATED |
    /// | 2 | DIO | 32 | 1 | 0…5 V (`range_digital`) | READABLE WRITABLE LSAMPL |
    /// | 3 | UNUSED (no 8255) | | | | |
    /// | 4 | UNUSED | | | | |
    /// | 5 | CALIB | 1 | 0 | unknown | INTERNAL |
    /// | 6 | MEMORY (EEPROM) | 1024 | 255 | unknown | READABLE INTERNAL |
    /// | 7 | DIO (PFI) | 16 | 1 | unknown | READABLE WRITABLE INTERNAL |
    /// | 8 | UNUSED (no CS5529) | | | | |
    /// | 9 | SERIAL | 1 | 255 | unknown | READABLE WRITABLE INTERNAL |
    /// | 10 | DIO (RTSI) | 8 | 1 | unknown | READABLE WRITABLE INTERNAL |
    /// | 11, 12 | COUNTER (GPCT 0, 1) | 3 | 0xffffffff | unknown | READABLE WRITABLE LSAMPL |
    /// | 13 | COUNTER (frequency output) | 1 | 15 | unknown | READABLE WRITABLE |
    ///
    /// Instructions on the UNUSED ones fail with EIO, as in the kernel.
    pub fn pci6229() -> Board {
        let digital = |n_chan, flags| Subdevice {
            kind: Kind::Dio,
            type_: COMEDI_SUBD_DIO,
            n_chan,
            flags,
            maxdata: 1,
            ranges: vec![RANGE_UNKNOWN],
            has_insn_bits: true,
        };
        let plain = |kind, type_, n_chan, flags, maxdata| Subdevice {
            kind,
            type_,
            n_chan,
            flags,
            maxdata,
            ranges: vec![RANGE_UNKNOWN],
            has_insn_bits: false,
        };
        let counter = plain(
            Kind::Counter,
            COMEDI_SUBD_COUNTER,
            3,
            SDF_READABLE | SDF_WRITABLE | SDF_LSAMPL,
            0xffff_ffff,
        );
        let subdevices = vec![
            // 0: NI_AI_SUBDEV
            Subdevice {
                kind: Kind::Ai,
                type_: COMEDI_SUBD_AI,
                n_chan: 32,
                flags: SDF_READABLE
                    | SDF_DIFF
                    | SDF_DITHER
                    | SDF_GROUND
                    | SDF_COMMON
                    | SDF_OTHER
                    | SDF_SOFT_CALIBRATED,
                maxdata: 0xffff,
                // range_ni_M_ai_622x
                ranges: vec![
                    bip(10_000_000),
                    bip(5_000_000),
                    bip(1_000_000),
                    bip(200_000),
                ],
                has_insn_bits: false,
            },
            // 1: NI_AO_SUBDEV
            Subdevice {
                kind: Kind::Ao,
                type_: COMEDI_SUBD_AO,
                n_chan: 4,
                flags: SDF_WRITABLE | SDF_DEGLITCH | SDF_GROUND | SDF_SOFT_CALIBRATED,
                maxdata: 0xffff,
                // range_bipolar10
                ranges: vec![bip(10_000_000)],
                has_insn_bits: false,
            },
            // 2: NI_DIO_SUBDEV (M series: SDF_LSAMPL, 32 lines on the PCI-6229)
            Subdevice {
                ranges: vec![RANGE_DIGITAL],
                ..digital(32, SDF_READABLE | SDF_WRITABLE | SDF_LSAMPL)
            },
            // 3: NI_8255_DIO_SUBDEV (the board has no 8255)
            Subdevice::unused(),
            // 4: NI_UNUSED_SUBDEV
            Subdevice::unused(),
            // 5: NI_CALIBRATION_SUBDEV (M series: PWM config only)
            plain(Kind::Calib, COMEDI_SUBD_CALIB, 1, SDF_INTERNAL, 0),
            // 6: NI_EEPROM_SUBDEV (M_SERIES_EEPROM_SIZE bytes)
            plain(
                Kind::Eeprom,
                COMEDI_SUBD_MEMORY,
                1024,
                SDF_READABLE | SDF_INTERNAL,
                0xff,
            ),
            // 7: NI_PFI_DIO_SUBDEV (M series: 16 lines)
            digital(16, SDF_READABLE | SDF_WRITABLE | SDF_INTERNAL),
            // 8: NI_CS5529_CALIBRATION_SUBDEV (67xx only)
            Subdevice::unused(),
            // 9: NI_SERIAL_SUBDEV
            plain(
                Kind::Serial,
                COMEDI_SUBD_SERIAL,
                1,
                SDF_READABLE | SDF_WRITABLE | SDF_INTERNAL,
                0xff,
            ),
            // 10: NI_RTSI_SUBDEV
            digital(8, SDF_READABLE | SDF_WRITABLE | SDF_INTERNAL),
            // 11, 12: NI_GPCT0_SUBDEV, NI_GPCT1_SUBDEV (M series: 32-bit)
            counter.clone(),
            counter,
            // 13: NI_FREQ_OUT_SUBDEV
            plain(
                Kind::FreqOut,
                COMEDI_SUBD_COUNTER,
                1,
                SDF_READABLE | SDF_WRITABLE,
                0xf,
            ),
        ];
        Board {
            driver_name: "ni_pcimio".to_owned(),
            board_name: "pci-6229".to_owned(),
            subdevices,
        }
    }

    /// The same layout under another board name (to test "wrong board"). Like the
    /// kernel's `strscpy` into `comedi_devinfo`, names longer than 19 bytes are cut.
    pub fn with_board_name(mut self, name: &str) -> Board {
        self.board_name = name.to_owned();
        self
    }

    /// The index of the first subdevice of a kind.
    pub(crate) fn find(&self, kind: Kind) -> Option<usize> {
        self.subdevices.iter().position(|s| s.kind == kind)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pci6229_has_the_kernel_layout() {
        let b = Board::pci6229();
        assert_eq!(b.subdevices.len(), 14);
        let types: Vec<i32> = b.subdevices.iter().map(|s| s.type_).collect();
        assert_eq!(types, [1, 2, 5, 0, 0, 9, 8, 5, 0, 11, 5, 6, 6, 6]);
        assert_eq!(b.find(Kind::Ai), Some(0));
        assert_eq!(b.find(Kind::Ao), Some(1));
        // µV × 1e-6, the arithmetic libcomedi's get_rangeinfo uses
        assert_eq!(
            b.subdevices[0].range_volts(3),
            Some((-200_000.0 * 1e-6, 200_000.0 * 1e-6))
        );
        assert_eq!(b.subdevices[0].range_volts(4), None);
        assert_eq!(b.with_board_name("pci-6221").board_name, "pci-6221");
    }
}
