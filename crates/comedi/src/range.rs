//! The physical range of a channel, borrowed from the device.

use std::fmt;

use comedi_sys as sys;

/// The physical unit of a range (`UNIT_*`, bits 7:0 of `comedi_range.unit`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Unit {
    /// `UNIT_volt`.
    Volt,
    /// `UNIT_mA`.
    MilliAmpere,
    /// `UNIT_none`: raw, unitless.
    None,
    /// A unit this wrapper does not name.
    Other(u32),
}

impl Unit {
    /// The `UNIT_*` value.
    pub fn raw(self) -> u32 {
        match self {
            Unit::Volt => sys::UNIT_volt,
            Unit::MilliAmpere => sys::UNIT_mA,
            Unit::None => sys::UNIT_none,
            Unit::Other(raw) => raw,
        }
    }

    /// The unit of a `comedi_range.unit` field (flags above bit 7 are ignored).
    pub fn from_raw(raw: u32) -> Unit {
        match raw & 0xff {
            sys::UNIT_volt => Unit::Volt,
            sys::UNIT_mA => Unit::MilliAmpere,
            sys::UNIT_none => Unit::None,
            other => Unit::Other(other),
        }
    }
}

impl fmt::Display for Unit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Unit::Volt => f.write_str("V"),
            Unit::MilliAmpere => f.write_str("mA"),
            Unit::None => f.write_str("(no unit)"),
            Unit::Other(raw) => write!(f, "(unit {raw})"),
        }
    }
}

/// A range of a channel in physical units (`comedi_range`).
///
/// Always borrowed from a [`Device`](crate::Device) (`&Range` lives no longer than the
/// device): libcomedi owns the memory and frees it in `comedi_close`.
#[repr(transparent)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Range(sys::comedi_range);

impl Range {
    /// Borrows a range libcomedi handed out.
    ///
    /// # Safety
    /// `ptr` must be non-null, point to a `comedi_range` that stays valid and unchanged
    /// for `'a`.
    pub(crate) unsafe fn from_ptr<'a>(ptr: *const sys::comedi_range) -> &'a Range {
        // SAFETY: Range is repr(transparent) over comedi_range, so the cast keeps
        // layout and alignment; validity for 'a is the caller's promise.
        unsafe { &*ptr.cast::<Range>() }
    }

    /// Lowest value, in [`unit`](Range::unit)s.
    pub fn min(&self) -> f64 {
        self.0.min
    }

    /// Highest value, in [`unit`](Range::unit)s.
    pub fn max(&self) -> f64 {
        self.0.max
    }

    /// The physical unit.
    pub fn unit(&self) -> Unit {
        Unit::from_raw(self.0.unit)
    }

    /// The raw `comedi_range`.
    pub fn as_raw(&self) -> &sys::comedi_range {
        &self.0
    }
}

impl fmt::Display for Range {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "[{}, {}] {}", self.min(), self.max(), self.unit())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn units_ignore_flag_bits() {
        assert_eq!(Unit::from_raw(0x100), Unit::Volt);
        assert_eq!(Unit::from_raw(1), Unit::MilliAmpere);
        assert_eq!(Unit::from_raw(2), Unit::None);
        assert_eq!(Unit::from_raw(7), Unit::Other(7));
        assert_eq!(Unit::Other(7).raw(), 7);
    }

    #[test]
    fn borrowed_range_reads_the_c_struct() {
        let raw = sys::comedi_range {
            min: -10.0,
            max: 10.0,
            unit: sys::UNIT_volt,
        };
        // SAFETY: `raw` outlives the borrow.
        let r = unsafe { Range::from_ptr(&raw) };
        assert_eq!((r.min(), r.max(), r.unit()), (-10.0, 10.0, Unit::Volt));
        assert_eq!(r.to_string(), "[-10, 10] V");
    }
}
