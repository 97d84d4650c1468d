//! The device model, in safe Rust: what the kernel's `comedi_fops.c` (`parse_insn`,
//! the LOCK/UNLOCK/POLL handlers) and the `ni_pcimio` instruction handlers do with an
//! instruction once its payload is in kernel memory. `interpose` does the copying in
//! and out of the caller's memory; everything here works on Rust values and returns
//! `Err(errno)` where the kernel returns `-errno`.

use std::collections::HashMap;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use comedi_sys::{
    CR_AREF, CR_CHAN, CR_RANGE, INSN_BITS, INSN_GTOD, INSN_READ, INSN_WAIT, INSN_WRITE, SDF_BUSY,
};
use libc::c_int;

use crate::board::{Board, Kind, Subdevice};
use crate::{Counters, Plant};

/// `INSN_MASK_WRITE` (`comedi.h`): the instruction's data is copied in.
pub(crate) const INSN_MASK_WRITE: u32 = 0x0800_0000;
/// `INSN_MASK_READ`: the instruction's data is copied out.
pub(crate) const INSN_MASK_READ: u32 = 0x0400_0000;
/// `INSN_MASK_SPECIAL`: not a subdevice instruction.
pub(crate) const INSN_MASK_SPECIAL: u32 = 0x0200_0000;
/// `INSN_CONFIG`.
pub(crate) const INSN_CONFIG: u32 = 3 | INSN_MASK_READ | INSN_MASK_WRITE;
/// `INSN_INTTRIG`.
pub(crate) const INSN_INTTRIG: u32 = 6 | INSN_MASK_WRITE | INSN_MASK_SPECIAL;
/// `INSN_CONFIG_DIO_INPUT`.
pub(crate) const INSN_CONFIG_DIO_INPUT: u32 = 0;
/// `INSN_CONFIG_DIO_OUTPUT`.
pub(crate) const INSN_CONFIG_DIO_OUTPUT: u32 = 1;
/// `INSN_CONFIG_DIO_QUERY`.
pub(crate) const INSN_CONFIG_DIO_QUERY: u32 = 28;
/// `COMEDI_INPUT` / `COMEDI_OUTPUT` (`enum comedi_io_direction`).
pub(crate) const COMEDI_INPUT: u32 = 0;
/// `COMEDI_OUTPUT`.
pub(crate) const COMEDI_OUTPUT: u32 = 1;
/// `SDF_LOCKED` (`comedi.h`).
pub(crate) const SDF_LOCKED: u32 = 0x0004;
/// `SDF_LOCK_OWNER`.
pub(crate) const SDF_LOCK_OWNER: u32 = 0x0008;

/// The kernel's upper bound on samples per instruction (`MAX_SAMPLES`).
pub(crate) const MAX_SAMPLES: u32 = 65536;
/// The kernel's smallest scratch buffer (`MIN_SAMPLES`).
pub(crate) const MIN_SAMPLES: u32 = 16;

/// Result of a kernel-side operation: the non-negative return value, or an errno.
pub(crate) type KResult = Result<c_int, c_int>;

/// The fixed part of one instruction (everything of `comedi_insn` but the data).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Insn {
    pub(crate) insn: u32,
    pub(crate) n: u32,
    pub(crate) subdev: u32,
    pub(crate) chanspec: u32,
}

/// Per-subdevice run-time state.
#[derive(Debug, Default)]
struct SubdevState {
    /// The file (fd) holding the `COMEDI_LOCK`, if any.
    lock: Option<c_int>,
    /// Digital lines: the output latch.
    bits: u32,
    /// Digital lines: 1 = output.
    io_bits: u32,
    /// AO readback, counter registers, frequency divider: one word per channel.
    words: Vec<u32>,
}

/// Everything that changes in an emulated device, behind its mutex.
pub(crate) struct State {
    pub(crate) plant: Option<Box<dyn Plant>>,
    pub(crate) ai_volts: HashMap<u32, f64>,
    /// Last AO value per channel: (raw, range index).
    pub(crate) ao_last: Vec<Option<(u32, u32)>>,
    pub(crate) read_error: Option<c_int>,
    pub(crate) write_error: Option<c_int>,
    pub(crate) busy: bool,
    pub(crate) gone: bool,
    pub(crate) counters: Counters,
    subdevs: Vec<SubdevState>,
}

impl State {
    pub(crate) fn new(board: &Board) -> State {
        let subdevs = board
            .subdevices
            .iter()
            .map(|s| SubdevState {
                words: match s.kind {
                    Kind::Ao | Kind::Counter | Kind::FreqOut => vec![0; s.n_chan as usize],
                    _ => Vec::new(),
                },
                ..SubdevState::default()
            })
            .collect();
        let n_ao = board
            .find(Kind::Ao)
            .map_or(0, |i| board.subdevices[i].n_chan as usize);
        State {
            plant: None,
            ai_volts: HashMap::new(),
            ao_last: vec![None; n_ao],
            read_error: None,
            write_error: None,
            busy: false,
            gone: false,
            counters: Counters::default(),
            subdevs,
        }
    }

    /// Whether `Fault::Busy` makes this subdevice busy (held by another process).
    fn is_busy(&self, s: &Subdevice) -> bool {
        self.busy && matches!(s.kind, Kind::Ai | Kind::Ao)
    }

    /// The `subd_flags` the kernel reports to `fd` for subdevice `i` (`do_subdinfo_ioctl`).
    pub(crate) fn subd_flags(&self, board: &Board, i: usize, fd: c_int) -> u32 {
        let s = &board.subdevices[i];
        let mut flags = s.flags;
        if self.is_busy(s) {
            flags |= SDF_BUSY;
        }
        if let Some(owner) = self.subdevs[i].lock {
            flags |= SDF_LOCKED;
            if owner == fd {
                flags |= SDF_LOCK_OWNER;
            }
        }
        flags
    }

    /// `COMEDI_LOCK` (`do_lock_ioctl`).
    pub(crate) fn lock(&mut self, board: &Board, subdev: usize, fd: c_int) -> KResult {
        let s = board.subdevices.get(subdev).ok_or(libc::EINVAL)?;
        if self.is_busy(s) || self.subdevs[subdev].lock.is_some() {
            return Err(libc::EBUSY);
        }
        self.subdevs[subdev].lock = Some(fd);
        Ok(0)
    }

    /// `COMEDI_UNLOCK` (`do_unlock_ioctl`).
    pub(crate) fn unlock(&mut self, board: &Board, subdev: usize, fd: c_int) -> KResult {
        let s = board.subdevices.get(subdev).ok_or(libc::EINVAL)?;
        if self.is_busy(s) {
            return Err(libc::EBUSY);
        }
        match self.subdevs[subdev].lock {
            Some(owner) if owner != fd => Err(libc::EACCES),
            Some(_) => {
                self.subdevs[subdev].lock = None;
                Ok(0)
            }
            None => Ok(0),
        }
    }

    /// `COMEDI_CANCEL` (`do_cancel_ioctl`): no subdevice has an async part (no IRQ).
    pub(crate) fn cancel(&self, board: &Board, subdev: usize) -> KResult {
        board.subdevices.get(subdev).ok_or(libc::EINVAL)?;
        Err(libc::EINVAL)
    }

    /// `COMEDI_POLL` (`do_poll_ioctl`): 0 unless another process holds the subdevice.
    pub(crate) fn poll(&self, board: &Board, subdev: usize) -> KResult {
        let s = board.subdevices.get(subdev).ok_or(libc::EINVAL)?;
        if self.is_busy(s) {
            return Err(libc::EBUSY);
        }
        Ok(0)
    }

    /// What the kernel's release does for a closing file: drop its locks.
    pub(crate) fn release(&mut self, fd: c_int) {
        for s in &mut self.subdevs {
            if s.lock == Some(fd) {
                s.lock = None;
            }
        }
    }

    /// One instruction (`parse_insn`). `data` holds at least `max(n, MIN_SAMPLES)`
    /// words, the written data already copied in.
    pub(crate) fn parse_insn(
        &mut self,
        board: &Board,
        fd: c_int,
        insn: &Insn,
        data: &mut [u32],
    ) -> KResult {
        if insn.insn & INSN_MASK_SPECIAL != 0 {
            return special_insn(board, insn, data);
        }
        let idx = insn.subdev as usize;
        let s = board.subdevices.get(idx).ok_or(libc::EINVAL)?;
        if s.kind == Kind::Unused {
            return Err(libc::EIO);
        }
        if matches!(self.subdevs[idx].lock, Some(owner) if owner != fd) {
            return Err(libc::EACCES);
        }
        // comedi_check_chanlist
        let chan = CR_CHAN(insn.chanspec);
        if chan >= s.n_chan || CR_RANGE(insn.chanspec) as usize >= s.ranges.len() {
            return Err(libc::EINVAL);
        }
        if self.is_busy(s) {
            return Err(libc::EBUSY);
        }
        let n = insn.n as usize;
        match insn.insn {
            INSN_READ => self.read(board, idx, insn, &mut data[..n]),
            INSN_WRITE => {
                if data[..n].iter().any(|&d| d > s.maxdata) {
                    return Err(libc::EINVAL);
                }
                self.write(board, idx, insn, &data[..n])
            }
            INSN_BITS => {
                if insn.n != 2 {
                    return Err(libc::EINVAL);
                }
                // The kernel shifts mask and bits by the base channel for subdevices
                // of at most 32 channels, because most drivers ignore it.
                let shift = if s.n_chan <= 32 { chan } else { 0 };
                let (mask, bits) = (data[0], data[1]);
                let ret = self.bits(idx, s, mask << shift, bits << shift, &mut data[1])?;
                data[0] = mask;
                data[1] >>= shift;
                Ok(ret)
            }
            INSN_CONFIG => {
                // check_insn_config_length, for the ids the emulator knows
                if insn.n < 1 {
                    return Err(libc::EINVAL);
                }
                self.config(idx, s, insn, &mut data[..n])
            }
            _ => Err(libc::EINVAL),
        }
    }

    fn read(&mut self, board: &Board, idx: usize, insn: &Insn, out: &mut [u32]) -> KResult {
        let s = &board.subdevices[idx];
        let chan = CR_CHAN(insn.chanspec);
        match s.kind {
            Kind::Ai => {
                if !out.is_empty() {
                    if let Some(e) = self.read_error.take() {
                        return Err(e);
                    }
                }
                let (min, max) = s.range_volts(CR_RANGE(insn.chanspec)).ok_or(libc::EINVAL)?;
                let aref = CR_AREF(insn.chanspec);
                for d in out.iter_mut() {
                    let volts = match self.plant.as_mut() {
                        Some(p) => p.read(chan, aref),
                        None => self.ai_volts.get(&chan).copied().unwrap_or(0.0),
                    };
                    *d = volts_to_raw(volts, min, max, s.maxdata);
                    self.counters.reads += 1;
                }
            }
            Kind::Ao | Kind::Counter | Kind::FreqOut => {
                let word = self.subdevs[idx].words[chan as usize];
                out.fill(word);
            }
            Kind::Dio => {
                let level = self.pins(idx);
                out.fill((level >> chan) & 1);
            }
            Kind::Eeprom => out.fill(0xff),
            Kind::Calib | Kind::Serial | Kind::Unused => return Err(libc::EINVAL),
        }
        Ok(out.len() as c_int)
    }

    fn write(&mut self, board: &Board, idx: usize, insn: &Insn, samples: &[u32]) -> KResult {
        let s = &board.subdevices[idx];
        let chan = CR_CHAN(insn.chanspec);
        match s.kind {
            Kind::Ao => {
                if !samples.is_empty() {
                    if let Some(e) = self.write_error.take() {
                        return Err(e);
                    }
                }
                let range = CR_RANGE(insn.chanspec);
                let (min, max) = s.range_volts(range).ok_or(libc::EINVAL)?;
                for &raw in samples {
                    self.subdevs[idx].words[chan as usize] = raw;
                    if let Some(last) = self.ao_last.get_mut(chan as usize) {
                        *last = Some((raw, range));
                    }
                    if let Some(p) = self.plant.as_mut() {
                        p.write(chan, raw_to_volts(raw, min, max, s.maxdata));
                    }
                    self.counters.writes += 1;
                }
            }
            Kind::Counter | Kind::FreqOut => {
                if let Some(&last) = samples.last() {
                    self.subdevs[idx].words[chan as usize] = last;
                }
            }
            Kind::Dio => {
                let st = &mut self.subdevs[idx];
                for &d in samples {
                    if d != 0 {
                        st.bits |= 1 << chan;
                    } else {
                        st.bits &= !(1 << chan);
                    }
                }
            }
            Kind::Eeprom | Kind::Calib | Kind::Serial | Kind::Ai | Kind::Unused => {
                return Err(libc::EINVAL);
            }
        }
        Ok(samples.len() as c_int)
    }

    /// The levels the lines read back: outputs show the latch, inputs read low (nothing
    /// is wired to them).
    fn pins(&self, idx: usize) -> u32 {
        let st = &self.subdevs[idx];
        st.bits & st.io_bits
    }

    fn bits(&mut self, idx: usize, s: &Subdevice, mask: u32, bits: u32, out: &mut u32) -> KResult {
        if !s.has_insn_bits {
            return Err(libc::EINVAL);
        }
        // comedi_dio_update_state
        let st = &mut self.subdevs[idx];
        st.bits = (st.bits & !mask) | (bits & mask);
        *out = self.pins(idx);
        Ok(2)
    }

    fn config(&mut self, idx: usize, s: &Subdevice, insn: &Insn, data: &mut [u32]) -> KResult {
        if s.kind != Kind::Dio {
            // Not modelled (AI/AO timing, counters, PWM, serial): the emulator says so.
            return Err(libc::EINVAL);
        }
        let chan = CR_CHAN(insn.chanspec);
        let st = &mut self.subdevs[idx];
        match (data[0], insn.n) {
            (INSN_CONFIG_DIO_INPUT, 1) => st.io_bits &= !(1 << chan),
            (INSN_CONFIG_DIO_OUTPUT, 1) => st.io_bits |= 1 << chan,
            (INSN_CONFIG_DIO_QUERY, 2) => {
                data[1] = if st.io_bits & (1 << chan) != 0 {
                    COMEDI_OUTPUT
                } else {
                    COMEDI_INPUT
                };
            }
            _ => return Err(libc::EINVAL),
        }
        Ok(insn.n as c_int)
    }
}

/// Non-subdevice instructions (`INSN_MASK_SPECIAL`).
fn special_insn(board: &Board, insn: &Insn, data: &mut [u32]) -> KResult {
    match insn.insn {
        INSN_GTOD => {
            if insn.n != 2 {
                return Err(libc::EINVAL);
            }
            let now = SystemTime::now()
                .duration_since(UNIX_EPOCH)
                .unwrap_or_default();
            // unsigned seconds, as the kernel (safe until 2106)
            data[0] = now.as_secs() as u32;
            data[1] = now.subsec_micros();
            Ok(2)
        }
        INSN_WAIT => {
            if insn.n != 1 || data[0] >= 100_000 {
                return Err(libc::EINVAL);
            }
            // The kernel busy-waits udelay(ns / 1000) with the device mutex held; so
            // does the emulator (whole microseconds, at most 99).
            let until = Instant::now() + Duration::from_micros(u64::from(data[0] / 1000));
            while Instant::now() < until {
                std::hint::spin_loop();
            }
            Ok(1)
        }
        INSN_INTTRIG => {
            if insn.n != 1 {
                return Err(libc::EINVAL);
            }
            board
                .subdevices
                .get(insn.subdev as usize)
                .ok_or(libc::EINVAL)?;
            // no subdevice has an async part
            Err(libc::EINVAL)
        }
        _ => Err(libc::EINVAL),
    }
}

/// An input voltage as the ADC codes it: offset binary over `[min, max]`, rounded,
/// saturating at 0 and `maxdata` like the real converter. NaN reads 0.
pub(crate) fn volts_to_raw(volts: f64, min: f64, max: f64, maxdata: u32) -> u32 {
    let x = ((volts - min) / (max - min) * f64::from(maxdata)).round();
    if x.is_nan() {
        0
    } else {
        // in range after the clamp, so the cast is exact
        x.clamp(0.0, f64::from(maxdata)) as u32
    }
}

/// A raw output value as nominal volts: `min + raw·(max−min)/maxdata`.
pub(crate) fn raw_to_volts(raw: u32, min: f64, max: f64, maxdata: u32) -> f64 {
    min + f64::from(raw) * (max - min) / f64::from(maxdata)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn conversions_are_offset_binary() {
        assert_eq!(volts_to_raw(6.0, -10.0, 10.0, 65535), 52428);
        assert_eq!(volts_to_raw(3.0, -10.0, 10.0, 65535), 42598);
        assert_eq!(volts_to_raw(12.0, -10.0, 10.0, 65535), 65535);
        assert_eq!(volts_to_raw(-12.0, -10.0, 10.0, 65535), 0);
        assert_eq!(volts_to_raw(f64::NAN, -10.0, 10.0, 65535), 0);
        assert!((raw_to_volts(52428, -10.0, 10.0, 65535) - 6.0).abs() < 1e-9);
        assert_eq!(raw_to_volts(0, -10.0, 10.0, 65535), -10.0);
    }

    #[test]
    fn unused_subdevices_answer_eio_and_bad_chanspecs_einval() {
        let board = Board::pci6229();
        let mut st = State::new(&board);
        let mut data = [0u32; 16];
        let read = |subdev, chanspec| Insn {
            insn: INSN_READ,
            n: 1,
            subdev,
            chanspec,
        };
        assert_eq!(
            st.parse_insn(&board, 3, &read(3, 0), &mut data),
            Err(libc::EIO)
        );
        assert_eq!(
            st.parse_insn(&board, 3, &read(14, 0), &mut data),
            Err(libc::EINVAL)
        );
        assert_eq!(
            st.parse_insn(&board, 3, &read(0, 32), &mut data),
            Err(libc::EINVAL)
        );
        let range4 = comedi_sys::CR_PACK(0, 4, 0);
        assert_eq!(
            st.parse_insn(&board, 3, &read(0, range4), &mut data),
            Err(libc::EINVAL)
        );
        assert_eq!(st.parse_insn(&board, 3, &read(0, 0), &mut data), Ok(1));
        assert_eq!(data[0], 32768);
    }
}
