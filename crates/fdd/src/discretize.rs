//! Exact zero-order-hold discretization (PAPER.md, "Discrete time").
//!
//! The card holds its output between samples, so the exact discrete plant over one
//! period is `Ad = e^{A·Ts}`, `Bd = ∫₀^Ts e^{A·τ} dτ · B`, both read off the matrix
//! exponential of the augmented matrix `[[A, B], [0, 0]]·Ts` (Van Loan). Forward Euler
//! (`I + A·Ts`) would be wrong by about 10 % per step for the 8 ms electrical pole.

use nalgebra::{DMatrix, SMatrix, SVector};

use crate::DesignError;

/// A discrete-time model `x[k+1] = Ad·x[k] + Bd·u[k]`, `y[k] = C·x[k]` with `N` states,
/// one input and `M` outputs, at a fixed period.
#[allow(non_snake_case)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DiscreteModel<const N: usize, const M: usize> {
    /// The sample period `Ts` in seconds.
    pub period_s: f64,
    /// State transition over one period (N×N).
    pub Ad: SMatrix<f64, N, N>,
    /// Input vector over one period (N×1).
    pub Bd: SVector<f64, N>,
    /// Output matrix (M×N).
    pub C: SMatrix<f64, M, N>,
}

/// The largest 1-norm of `[A·Ts, B·Ts]` discretized: a hundred million times the
/// paper's (0.6), far below where the matrix exponential breaks down.
const MAX_SCALED_NORM: f64 = 1e10;

/// Discretizes `ẋ = A·x + B·u`, `y = C·x` with a zero-order hold at `period_s`.
#[allow(non_snake_case)]
pub fn zoh<const N: usize, const M: usize>(
    A: &SMatrix<f64, N, N>,
    B: &SVector<f64, N>,
    C: &SMatrix<f64, M, N>,
    period_s: f64,
) -> Result<DiscreteModel<N, M>, DesignError> {
    if !(period_s.is_finite() && period_s > 0.0) {
        return Err(DesignError::Period(period_s));
    }
    // The augmented matrix has N+1 rows, which fixed-size types cannot spell on stable
    // Rust; this runs once per design, so a heap matrix costs nothing that matters.
    let mut aug = DMatrix::<f64>::zeros(N + 1, N + 1);
    aug.view_mut((0, 0), (N, N)).copy_from(&(A * period_s));
    aug.view_mut((0, N), (N, 1)).copy_from(&(B * period_s));
    // nalgebra's `exp` never returns for a matrix of 1-norm beyond about 1e11: its
    // count of squarings overflows to u64::MAX (the config fuzzing found
    // `resistance_ohm = 1e50` hanging `check-config`). Nothing that large is a motor
    // at any period, so refuse it here.
    let norm_bound = aug.amax() * (N + 1) as f64;
    if !(norm_bound.is_finite() && norm_bound <= MAX_SCALED_NORM) {
        return Err(DesignError::Discretization(period_s));
    }
    let e = aug.exp();
    if e.iter().any(|v| !v.is_finite()) {
        return Err(DesignError::Discretization(period_s));
    }
    let mut Ad = SMatrix::<f64, N, N>::zeros();
    Ad.copy_from(&e.view((0, 0), (N, N)));
    let mut Bd = SVector::<f64, N>::zeros();
    Bd.copy_from(&e.view((0, N), (N, 1)));
    Ok(DiscreteModel {
        period_s,
        Ad,
        Bd,
        C: *C,
    })
}
