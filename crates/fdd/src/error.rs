//! Errors of the design step. Numerical failure is an `Err`, never a panic.

use nalgebra::Complex;

/// Why a model or observer design was rejected. Each message names the value at fault.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DesignError {
    /// A motor parameter is not physical.
    #[error("{name} = {value}: {reason}")]
    Parameter {
        /// The parameter's name (with its unit).
        name: &'static str,
        /// The rejected value.
        value: f64,
        /// What a valid value looks like.
        reason: &'static str,
    },
    /// The loop period is not a positive, finite number of seconds.
    #[error("period_s = {0}: must be a finite number of seconds greater than 0")]
    Period(f64),
    /// The matrix exponential produced non-finite numbers.
    #[error("the zero-order-hold discretization at period_s = {0} is not finite")]
    Discretization(f64),
    /// The number of observer poles differs from the number of states.
    #[error(
        "{got} observer poles given; the model has {expected} states, so exactly {expected} are needed"
    )]
    PoleCount {
        /// Number of states.
        expected: usize,
        /// Number of poles given.
        got: usize,
    },
    /// A pole is NaN or infinite.
    #[error("observer pole {0} is not a finite number")]
    PoleNotFinite(Complex<f64>),
    /// A complex pole was given without its conjugate, so no real gain can place it.
    #[error(
        "observer pole {0} is complex but its conjugate is missing; complex poles come in conjugate pairs"
    )]
    MissingConjugate(Complex<f64>),
    /// A pole lies on or outside the unit circle: the observer error would not decay.
    #[error(
        "observer pole z = {z} (|z| = {magnitude:.6}{from_s}) is not inside the unit circle: the estimate would not converge"
    )]
    UnstablePole {
        /// The pole in the z-plane.
        z: Complex<f64>,
        /// `|z|`.
        magnitude: f64,
        /// `", from s = …"` when the pole was given in the s-plane, else empty.
        from_s: String,
    },
    /// `(Ad, C)` is not observable: no gain can place every pole.
    #[error(
        "the pair (Ad, C) is not observable (smallest/largest singular value of the observability matrix = {ratio:.3e}): the measured output does not reveal every state, so the observer poles cannot be placed"
    )]
    Unobservable {
        /// Smallest over largest singular value of the observability matrix.
        ratio: f64,
    },
    /// No single combination of outputs makes the pair observable, which the
    /// multi-output placement needs.
    #[error(
        "no single output combination of this multi-output model is observable; place the poles with one output instead"
    )]
    NoObservableOutputCombination,
    /// Placement gave eigenvalues far from the requested ones (ill-conditioned).
    #[error("pole placement is numerically ill-conditioned: asked for z = {wanted}, got {got}")]
    IllConditioned {
        /// The requested pole.
        wanted: Complex<f64>,
        /// The nearest eigenvalue achieved.
        got: Complex<f64>,
    },
    /// `I - Ad + L·C` is singular, so the sensor-bias gain is undefined.
    #[error("I - Ad + L·C is singular: an observer pole sits at z = 1")]
    SingularBiasGain,
}
