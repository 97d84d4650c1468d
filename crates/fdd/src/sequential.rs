//! The sequential detectors beside the band: the `[[detectors]]` of a
//! configuration, run on the same residual at every tick.
//!
//! The band stays the paper's detector, unchanged ([`crate::residual`]). The
//! detectors here each keep alarm episodes of their own: a CUSUM has two (its upper
//! and its lower sum; both can be raised at once), a ramp GLR one at a time on the
//! side of its best ramp. An alarm is therefore named by its detector's place in
//! the list and its side: an [`AlarmSource`].
//!
//! Key decision: **a tick's alarms are three bit sets** ([`SequentialAlarms`]: raised
//! after the tick, raised at it, cleared at it), one bit per detector and side, so
//! the tick's output stays a small `Copy` value that crosses the real-time ring as
//! it is, and the bank's state (a GLR's window) is allocated once, when the bank is
//! built before the loop starts. That caps the list at [`MAX_SEQUENTIAL`].

use serde::{Deserialize, Serialize};
use thiserror::Error;

use crate::cusum::{Cusum, CusumConfig, CusumError, Edge};
use crate::glr::{GlrError, GlrRamp, GlrRampConfig};
use crate::residual::{Side, Transition};

/// The most sequential detectors a configuration may list.
pub const MAX_SEQUENTIAL: usize = 4;

/// One sequential detector's settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum SequentialConfig {
    /// A two-sided CUSUM.
    Cusum(CusumConfig),
    /// A ramp GLR.
    GlrRamp(GlrRampConfig),
}

/// A sequential detector's setting it cannot run with.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum SequentialError {
    /// A CUSUM setting.
    #[error(transparent)]
    Cusum(#[from] CusumError),
    /// A GLR setting.
    #[error(transparent)]
    Glr(#[from] GlrError),
    /// More detectors than [`MAX_SEQUENTIAL`].
    #[error("{0} detectors: at most {MAX_SEQUENTIAL} may run beside the band")]
    TooMany(usize),
}

impl SequentialError {
    /// The setting at fault.
    pub fn field(&self) -> &'static str {
        match self {
            Self::Cusum(e) => e.field(),
            Self::Glr(e) => e.field(),
            Self::TooMany(_) => "detectors",
        }
    }
}

impl SequentialConfig {
    /// `"cusum"` or `"glr-ramp"`, as the configuration spells it.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::Cusum(_) => "cusum",
            Self::GlrRamp(_) => "glr-ramp",
        }
    }

    /// Checks every setting.
    pub fn validate(&self) -> Result<(), SequentialError> {
        match self {
            Self::Cusum(c) => c.validate()?,
            Self::GlrRamp(c) => c.validate()?,
        }
        Ok(())
    }
}

/// Which alarm: the band's, the measurement-invalid alarm, or one side of the
/// `index`-th sequential detector.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum AlarmSource {
    /// The band on the residual (the paper's detector).
    Band,
    /// The measurement was NaN or infinite.
    Validity,
    /// A sequential detector's alarm on one side.
    Sequential {
        /// Its place in the list (`[[detectors]]` order).
        index: u8,
        /// Its side.
        side: Side,
    },
}

impl AlarmSource {
    /// The alarm's kind: every source but [`AlarmSource::Validity`] watches the
    /// residual.
    pub fn kind(self) -> crate::AlarmKind {
        match self {
            Self::Validity => crate::AlarmKind::MeasurementInvalid,
            _ => crate::AlarmKind::Residual,
        }
    }
}

/// One sequential alarm changing at a tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SequentialEvent {
    /// The detector's place in the list.
    pub index: u8,
    /// The alarm's side.
    pub side: Side,
    /// Raised or cleared.
    pub edge: Edge,
}

impl SequentialEvent {
    /// The alarm it concerns.
    pub fn source(&self) -> AlarmSource {
        AlarmSource::Sequential {
            index: self.index,
            side: self.side,
        }
    }

    /// As the band's transitions are told: raised on its side, or cleared.
    pub fn transition(&self) -> Transition {
        match self.edge {
            Edge::Raised => Transition::Raised(Some(self.side)),
            Edge::Cleared => Transition::Cleared,
        }
    }
}

/// The sequential alarms of one tick: bit `2·index` is a detector's upper alarm,
/// bit `2·index + 1` its lower.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SequentialAlarms {
    /// Raised after the tick.
    pub raised: u8,
    /// Raised at the tick.
    pub rose: u8,
    /// Cleared at the tick.
    pub fell: u8,
}

fn bit(index: usize, side: Side) -> u8 {
    1 << (2 * index + usize::from(side == Side::Lower))
}

impl SequentialAlarms {
    /// Whether any sequential alarm is raised after the tick.
    pub fn any(&self) -> bool {
        self.raised != 0
    }

    /// Whether the `index`-th detector's alarm on `side` is raised.
    pub fn is_raised(&self, index: usize, side: Side) -> bool {
        index < MAX_SEQUENTIAL && self.raised & bit(index, side) != 0
    }

    /// The alarms that changed at the tick, by detector, upper before lower.
    pub fn events(&self) -> impl Iterator<Item = SequentialEvent> + '_ {
        let (rose, fell) = (self.rose, self.fell);
        (0..2 * MAX_SEQUENTIAL).filter_map(move |b| {
            let side = if b % 2 == 0 { Side::Upper } else { Side::Lower };
            let mask = 1_u8 << b;
            let edge = if rose & mask != 0 {
                Edge::Raised
            } else if fell & mask != 0 {
                Edge::Cleared
            } else {
                return None;
            };
            Some(SequentialEvent {
                index: (b / 2) as u8,
                side,
                edge,
            })
        })
    }
}

#[derive(Debug, Clone)]
enum Unit {
    Cusum(Cusum),
    Glr(GlrRamp),
}

/// The sequential detectors of one loop, in list order.
#[derive(Debug, Clone, Default)]
pub struct Sequential {
    units: Vec<Unit>,
    raised: u8,
}

impl Sequential {
    /// No detectors: only the band runs.
    pub fn none() -> Self {
        Self::default()
    }

    /// The detectors of `configs`, each checked, armed from `arm_tick`. Their state
    /// is allocated here, once.
    pub fn new(configs: &[SequentialConfig], arm_tick: u64) -> Result<Self, SequentialError> {
        if configs.len() > MAX_SEQUENTIAL {
            return Err(SequentialError::TooMany(configs.len()));
        }
        let units = configs
            .iter()
            .map(|c| {
                c.validate()?;
                Ok(match *c {
                    SequentialConfig::Cusum(c) => Unit::Cusum(Cusum::new(c, arm_tick)),
                    SequentialConfig::GlrRamp(c) => Unit::Glr(GlrRamp::new(c, arm_tick)),
                })
            })
            .collect::<Result<_, SequentialError>>()?;
        Ok(Self { units, raised: 0 })
    }

    /// How many detectors.
    pub fn len(&self) -> usize {
        self.units.len()
    }

    /// Whether there are none.
    pub fn is_empty(&self) -> bool {
        self.units.is_empty()
    }

    /// Every detector back to rest, armed from `arm_tick`: an experiment's start.
    /// Allocates nothing.
    pub fn reset(&mut self, arm_tick: u64) {
        for u in &mut self.units {
            match u {
                Unit::Cusum(c) => c.reset(arm_tick),
                Unit::Glr(g) => g.reset(arm_tick),
            }
        }
        self.raised = 0;
    }

    /// Moves every detector's arming tick (the arming delay changed live).
    pub fn set_arm_tick(&mut self, arm_tick: u64) {
        for u in &mut self.units {
            match u {
                Unit::Cusum(c) => c.set_arm_tick(arm_tick),
                Unit::Glr(g) => g.set_arm_tick(arm_tick),
            }
        }
    }

    /// Evaluates the residual `r` (rad/s; NaN for an invalid measurement) of
    /// `tick` with every detector.
    #[inline]
    pub fn update(&mut self, tick: u64, r: f64) -> SequentialAlarms {
        let (mut rose, mut fell) = (0_u8, 0_u8);
        for (i, u) in self.units.iter_mut().enumerate() {
            match u {
                Unit::Cusum(c) => {
                    for (edge, side) in c
                        .update(tick, r)
                        .into_iter()
                        .zip([Side::Upper, Side::Lower])
                    {
                        match edge {
                            Some(Edge::Raised) => rose |= bit(i, side),
                            Some(Edge::Cleared) => fell |= bit(i, side),
                            None => {}
                        }
                    }
                }
                Unit::Glr(g) => {
                    let before = g.raised();
                    match g.update(tick, r) {
                        Some(Transition::Raised(Some(side))) => rose |= bit(i, side),
                        Some(Transition::Cleared) => {
                            if let Some(side) = before {
                                fell |= bit(i, side);
                            }
                        }
                        _ => {}
                    }
                }
            }
        }
        self.raised = (self.raised | rose) & !fell;
        SequentialAlarms {
            raised: self.raised,
            rose,
            fell,
        }
    }

    /// The `index`-th detector's estimate of when its alarm on `side` began: a
    /// GLR's best onset, a CUSUM's last zero of that side's sum (the tick after).
    pub fn onset_tick(&self, index: usize, side: Side) -> Option<u64> {
        match self.units.get(index)? {
            Unit::Cusum(c) => Some(c.onset_ticks()[usize::from(side == Side::Lower)]),
            Unit::Glr(g) => g.estimate().map(|e| e.onset_tick),
        }
    }

    /// The `index`-th detector's ramp slope estimate (rad/s per tick), for a GLR.
    pub fn slope_rad_s_per_tick(&self, index: usize) -> Option<f64> {
        match self.units.get(index)? {
            Unit::Cusum(_) => None,
            Unit::Glr(g) => g.estimate().map(|e| e.slope_rad_s_per_tick),
        }
    }
}
