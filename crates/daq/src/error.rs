//! A card's error: its kind, and what failed as fields, never as text built at a tick.
//!
//! The key decision: **an error a card returns at a tick allocates nothing.** The
//! real-time loop meets these errors on its own thread (a saturated input at every
//! tick it lasts, a failed transfer once), where nothing may allocate, and it mostly
//! discards them (a saturated reading is a NaN) or moves them into its stop reason.
//! So a [`DaqError`] carries a [`Detail`] of numbers, channels, ranges and a
//! reference-counted device path, and only its `Display` turns them into words, off
//! the real-time thread. Start-up errors (opening and checking a card, whose words
//! are many and vary) and the loop's panic report may allocate: they are
//! [`Detail::Text`].

use std::fmt;

/// What kind of failure a card reported, for code that must decide what to do next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ErrorKind {
    /// No such channel on this card.
    InvalidChannel,
    /// An output command outside the channel's range, or NaN: nothing was written.
    OutOfRange,
    /// An input sat at the end of its range: the reading is not a measurement.
    Saturated,
    /// The device is absent or went away.
    NotFound,
    /// The device is in use by someone else.
    Busy,
    /// A transfer failed.
    Io,
    /// Anything else.
    Other,
}

/// A card failure: its kind and what failed. Displays as the words a user reads, e.g.
/// `simulated card: analog input 0 saturated at 10.002 V (range ±10 V)`.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{detail}")]
pub struct DaqError {
    /// What kind of failure.
    pub kind: ErrorKind,
    /// What failed.
    pub detail: Detail,
}

/// What failed, as data; `Display` gives the words.
#[derive(Debug, Clone, PartialEq)]
#[non_exhaustive]
pub enum Detail {
    /// Words built where allocating is fine: opening or checking a card, a panic.
    Text(String),
    /// Fixed words.
    Static(&'static str),
    /// The simulated card at a tick.
    Sim(crate::sim::SimFailure),
    /// The Comedi card at a tick.
    #[cfg(feature = "comedi")]
    Comedi(crate::comedi::ComediFailure),
}

impl fmt::Display for Detail {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Detail::Text(text) => f.write_str(text),
            Detail::Static(text) => f.write_str(text),
            Detail::Sim(failure) => failure.fmt(f),
            #[cfg(feature = "comedi")]
            Detail::Comedi(failure) => failure.fmt(f),
        }
    }
}

impl DaqError {
    /// An error of `kind` with `message` (allocates: not for a tick's error path).
    pub fn new(kind: ErrorKind, message: impl Into<String>) -> Self {
        Self {
            kind,
            detail: Detail::Text(message.into()),
        }
    }

    /// An error of `kind` with fixed words (allocates nothing).
    pub fn fixed(kind: ErrorKind, message: &'static str) -> Self {
        Self {
            kind,
            detail: Detail::Static(message),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn displays_its_words() {
        let e = DaqError::fixed(ErrorKind::Io, "comedi_data_read: Input/output error");
        assert_eq!(e.to_string(), "comedi_data_read: Input/output error");
        let e = DaqError::new(ErrorKind::Other, format!("board {}", 6229));
        assert_eq!(e.to_string(), "board 6229");
    }
}
