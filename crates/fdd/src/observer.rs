//! The Luenberger observer: design by pole placement, and its per-tick step.
//!
//! Discrete observer on the ZOH model (PAPER.md, "Discrete time"; the paper's Eq. (2)
//! and the corrected Eq. (5)):
//!
//! ```text
//! r[k]   = y[k] - C·x̂[k]
//! x̂[k+1] = Ad·x̂[k] + Bd·u[k] + L·r[k]
//! ```
//!
//! `L` places the eigenvalues of `Ad - L·C`, the error dynamics. For one output the gain
//! is unique and comes from Ackermann's formula. For several outputs the design picks
//! one output combination `wᵀ·C` that keeps the pair observable, places the poles on it
//! and spreads the gain as `L = l·wᵀ` (the classical cyclic design), so the same API
//! serves both.

use nalgebra::{Complex, DMatrix, SMatrix, SVector};
use serde::{Deserialize, Serialize};

use crate::{DesignError, DiscreteModel};

/// Below this ratio of smallest to largest singular value of the observability matrix
/// the pair is treated as unobservable: a gain would have to be astronomically large.
const OBSERVABILITY_TOLERANCE: f64 = 1e-10;

/// One pole: a real number, or `[re, im]` for a member of a complex-conjugate pair.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum Pole {
    /// A real pole.
    Real(f64),
    /// A complex pole `[re, im]`; its conjugate must also be given.
    Complex([f64; 2]),
}

impl Pole {
    /// The pole as a complex number.
    pub fn value(self) -> Complex<f64> {
        match self {
            Pole::Real(re) => Complex::new(re, 0.0),
            Pole::Complex([re, im]) => Complex::new(re, im),
        }
    }
}

/// Where the observer poles are given.
#[derive(Debug, Clone, PartialEq)]
pub enum PoleSpec {
    /// Continuous-time poles in s⁻¹, mapped with `z = exp(s·Ts)`.
    S(Vec<Pole>),
    /// Discrete-time poles, each with `|z| < 1`.
    Z(Vec<Pole>),
}

/// A finished observer design: the discrete model, the gain and what it implies.
#[derive(Debug, Clone, PartialEq)]
pub struct ObserverDesign<const N: usize, const M: usize> {
    /// The model the observer runs on.
    pub model: DiscreteModel<N, M>,
    /// The gain `L` (N×M).
    pub gain: SMatrix<f64, N, M>,
    /// The placed eigenvalues of `Ad - L·C`, in the order they were given.
    pub poles_z: [Complex<f64>; N],
    /// Sensor-bias-to-residual gain `g = I - C·(I - Ad + L·C)⁻¹·L` (M×M): a constant
    /// sensor bias `f` settles in the residual as `g·f`. Close to 1 keeps faults
    /// visible; close to 0 means the observer tracks (hides) them.
    pub sensor_bias_gain: SMatrix<f64, M, M>,
}

/// Checks observability of `(Ad, C)` by the rank of `[C; C·Ad; …; C·Ad^(N-1)]`.
/// Returns the smallest over largest singular value on success.
#[allow(non_snake_case)]
pub fn check_observable<const N: usize, const M: usize>(
    Ad: &SMatrix<f64, N, N>,
    C: &SMatrix<f64, M, N>,
) -> Result<f64, DesignError> {
    let ratio = observability_ratio(Ad, &DMatrix::from_fn(M, N, |i, j| C[(i, j)]));
    if ratio.is_finite() && ratio > OBSERVABILITY_TOLERANCE {
        Ok(ratio)
    } else {
        Err(DesignError::Unobservable { ratio })
    }
}

#[allow(non_snake_case)]
fn observability_ratio<const N: usize>(Ad: &SMatrix<f64, N, N>, C: &DMatrix<f64>) -> f64 {
    let m = C.nrows();
    let ad = DMatrix::from_fn(N, N, |i, j| Ad[(i, j)]);
    let mut o = DMatrix::<f64>::zeros(N * m, N);
    let mut block = C.clone();
    for i in 0..N {
        o.view_mut((i * m, 0), (m, N)).copy_from(&block);
        block = &block * &ad;
    }
    let sv = o.singular_values();
    let max = sv.max();
    if max > 0.0 { sv.min() / max } else { 0.0 }
}

/// Maps the requested poles to the z-plane and validates them: count, finiteness,
/// conjugate pairs, `|z| < 1`.
pub fn poles_to_z<const N: usize>(
    spec: &PoleSpec,
    period_s: f64,
) -> Result<[Complex<f64>; N], DesignError> {
    let (given, in_s) = match spec {
        PoleSpec::S(p) => (p, true),
        PoleSpec::Z(p) => (p, false),
    };
    if given.len() != N {
        return Err(DesignError::PoleCount {
            expected: N,
            got: given.len(),
        });
    }
    let values: Vec<Complex<f64>> = given.iter().map(|p| p.value()).collect();
    for p in &values {
        if !(p.re.is_finite() && p.im.is_finite()) {
            return Err(DesignError::PoleNotFinite(*p));
        }
    }
    check_conjugate_pairs(&values)?;
    let mut out = [Complex::new(0.0, 0.0); N];
    for (slot, p) in out.iter_mut().zip(&values) {
        let z = if in_s { (p * period_s).exp() } else { *p };
        let magnitude = z.norm();
        if magnitude >= 1.0 {
            return Err(DesignError::UnstablePole {
                z,
                magnitude,
                from_s: if in_s {
                    format!(", from s = {p}")
                } else {
                    String::new()
                },
            });
        }
        *slot = z;
    }
    Ok(out)
}

fn check_conjugate_pairs(poles: &[Complex<f64>]) -> Result<(), DesignError> {
    let tol = |p: &Complex<f64>| 1e-9 * p.norm().max(1.0);
    let mut used = vec![false; poles.len()];
    for i in 0..poles.len() {
        let p = poles[i];
        if used[i] || p.im.abs() <= tol(&p) {
            continue;
        }
        let partner = (0..poles.len())
            .find(|&j| j != i && !used[j] && (poles[j] - p.conj()).norm() <= tol(&p));
        match partner {
            Some(j) => {
                used[i] = true;
                used[j] = true;
            }
            None => return Err(DesignError::MissingConjugate(p)),
        }
    }
    Ok(())
}

/// Real coefficients `[1, a1, …, aN]` of `∏(z - pᵢ)`; the poles are conjugate-closed.
fn characteristic_polynomial(poles: &[Complex<f64>]) -> Vec<f64> {
    let mut c = vec![Complex::new(1.0, 0.0)];
    for p in poles {
        let mut next = vec![Complex::new(0.0, 0.0); c.len() + 1];
        for (i, ci) in c.iter().enumerate() {
            next[i] += ci;
            next[i + 1] -= ci * p;
        }
        c = next;
    }
    c.into_iter().map(|v| v.re).collect()
}

/// Ackermann's formula for the observer of a single-output pair `(Ad, c)`:
/// `l = φ(Ad)·O⁻¹·e_N` with `O = [c; c·Ad; …]` and `φ` the desired characteristic
/// polynomial.
#[allow(non_snake_case)]
fn ackermann<const N: usize>(
    Ad: &SMatrix<f64, N, N>,
    c: &SMatrix<f64, 1, N>,
    poles_z: &[Complex<f64>; N],
) -> Result<SVector<f64, N>, DesignError> {
    let mut o = SMatrix::<f64, N, N>::zeros();
    let mut row = *c;
    for i in 0..N {
        o.set_row(i, &row);
        row *= Ad;
    }
    let o_inv = o
        .try_inverse()
        .ok_or(DesignError::Unobservable { ratio: 0.0 })?;
    let coeffs = characteristic_polynomial(poles_z);
    // Horner: φ(Ad) = ((Ad + a1·I)·Ad + a2·I)·Ad + …
    let mut phi = SMatrix::<f64, N, N>::identity();
    for a in &coeffs[1..] {
        phi = phi * Ad + SMatrix::<f64, N, N>::identity() * *a;
    }
    let mut e_n = SVector::<f64, N>::zeros();
    e_n[N - 1] = 1.0;
    Ok(phi * o_inv * e_n)
}

/// Designs the observer gain that places the eigenvalues of `Ad - L·C` at `poles`.
#[allow(non_snake_case)]
pub fn design_observer<const N: usize, const M: usize>(
    model: &DiscreteModel<N, M>,
    poles: &PoleSpec,
) -> Result<ObserverDesign<N, M>, DesignError> {
    let poles_z = poles_to_z::<N>(poles, model.period_s)?;
    let (Ad, C) = (&model.Ad, &model.C);
    check_observable(Ad, C)?;

    // One output: w = [1]. Several: the first combination that is observable on its own.
    let candidates: Vec<SVector<f64, M>> = (0..M)
        .map(|i| {
            let mut w = SVector::<f64, M>::zeros();
            w[i] = 1.0;
            w
        })
        .chain(std::iter::once(SVector::<f64, M>::repeat(1.0)))
        .collect();
    let w = candidates
        .into_iter()
        .find(|w| check_observable(Ad, &(w.transpose() * C)).is_ok())
        .ok_or(DesignError::NoObservableOutputCombination)?;
    let l = ackermann(Ad, &(w.transpose() * C), &poles_z)?;
    let gain: SMatrix<f64, N, M> = l * w.transpose();

    verify_placement(&(Ad - gain * C), &poles_z)?;
    let eye_n = SMatrix::<f64, N, N>::identity();
    let inv = (eye_n - Ad + gain * C)
        .try_inverse()
        .ok_or(DesignError::SingularBiasGain)?;
    let sensor_bias_gain = SMatrix::<f64, M, M>::identity() - C * inv * gain;
    Ok(ObserverDesign {
        model: *model,
        gain,
        poles_z,
        sensor_bias_gain,
    })
}

/// Each requested pole must be an eigenvalue of the error dynamics.
fn verify_placement<const N: usize>(
    f: &SMatrix<f64, N, N>,
    wanted: &[Complex<f64>; N],
) -> Result<(), DesignError> {
    let eig = DMatrix::from_fn(N, N, |i, j| f[(i, j)]).complex_eigenvalues();
    for w in wanted {
        let got = eig
            .iter()
            .copied()
            .min_by(|a, b| (a - w).norm().total_cmp(&(b - w).norm()))
            .unwrap_or(Complex::new(f64::NAN, f64::NAN));
        // A double pole is only determined to about sqrt(machine epsilon). The distance
        // is NaN when no eigenvalue came back; that must fail too.
        let distance = (got - w).norm();
        if distance.is_nan() || distance > 1e-6 * w.norm().max(1.0) {
            return Err(DesignError::IllConditioned { wanted: *w, got });
        }
    }
    Ok(())
}

/// The running observer: the design's matrices and the estimate `x̂[k]`.
///
/// The update is evaluated as `x̂[k+1] = F·x̂[k] + Bd·u[k] + L·y[k]` with
/// `F = Ad - L·C` formed once: algebraically the paper's
/// `Ad·x̂ + Bd·u + L·(y - C·x̂)`, but the estimate's dependency chain from one tick to
/// the next is one multiply-add shorter, which is what bounds the tick rate.
#[allow(non_snake_case)]
#[derive(Debug, Clone)]
pub struct Observer<const N: usize, const M: usize> {
    Ad: SMatrix<f64, N, N>,
    F: SMatrix<f64, N, N>,
    Bd: SVector<f64, N>,
    C: SMatrix<f64, M, N>,
    L: SMatrix<f64, N, M>,
    x_hat: SVector<f64, N>,
}

impl<const N: usize, const M: usize> Observer<N, M> {
    /// An observer at rest (`x̂[0] = 0`, PAPER.md: experiments start from rest).
    pub fn new(design: &ObserverDesign<N, M>) -> Self {
        Self {
            Ad: design.model.Ad,
            F: design.model.Ad - design.gain * design.model.C,
            Bd: design.model.Bd,
            C: design.model.C,
            L: design.gain,
            x_hat: SVector::zeros(),
        }
    }

    /// The estimated output `ŷ[k] = C·x̂[k]`.
    #[inline]
    pub fn estimate(&self) -> SVector<f64, M> {
        self.C * self.x_hat
    }

    /// The estimated state `x̂[k]`.
    pub fn state(&self) -> &SVector<f64, N> {
        &self.x_hat
    }

    /// One observer tick: returns `r[k] = y[k] - C·x̂[k]` and advances
    /// `x̂[k+1] = Ad·x̂[k] + Bd·u[k] + L·r[k]`.
    #[inline]
    pub fn step(&mut self, y: &SVector<f64, M>, u: f64) -> SVector<f64, M> {
        self.update(y, u).1
    }

    /// One observer tick: returns the estimate it compared with, `ŷ[k] = C·x̂[k]`, and
    /// the residual `r[k] = y[k] - ŷ[k]`, and advances to `x̂[k+1]`.
    #[inline]
    pub fn update(&mut self, y: &SVector<f64, M>, u: f64) -> (SVector<f64, M>, SVector<f64, M>) {
        let y_hat = self.C * self.x_hat;
        self.x_hat = self.F * self.x_hat + (self.Bd * u + self.L * y);
        (y_hat, y - y_hat)
    }

    /// Advances without a measurement (open loop): used when `y[k]` is invalid, so a
    /// NaN never enters the state.
    #[inline]
    pub fn predict(&mut self, u: f64) {
        self.x_hat = self.Ad * self.x_hat + self.Bd * u;
    }

    /// Puts the estimate at `x̂` (a checkpoint's).
    pub fn set_state(&mut self, x_hat: SVector<f64, N>) {
        self.x_hat = x_hat;
    }

    /// Back to rest, `x̂ = 0`.
    pub fn reset(&mut self) {
        self.x_hat = SVector::zeros();
    }
}
