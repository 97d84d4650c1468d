//! Conversion polynomials (`comedi_polynomial_t`), evaluated in Rust.
//!
//! libcomedi's `comedi_to_physical` computes `Σ cᵢ·(x − x₀)ⁱ` for `i ≤ order`
//! (comedilib `lib/calib.c`, `apply_polynomial`); [`Polynomial::eval`] computes the same
//! value by Horner's rule, without a call into C, so it can run on the real-time thread.
//! The two agree to rounding (tests/calibration.rs compares them on many values).

use comedi_sys as sys;

/// Which way a conversion polynomial goes (`enum comedi_conversion_direction`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Direction {
    /// `COMEDI_TO_PHYSICAL`: raw sample → physical value (inputs).
    ToPhysical,
    /// `COMEDI_FROM_PHYSICAL`: physical value → raw sample (outputs).
    FromPhysical,
}

impl Direction {
    /// The `COMEDI_*_PHYSICAL` value.
    pub fn raw(self) -> u32 {
        match self {
            Direction::ToPhysical => sys::COMEDI_TO_PHYSICAL,
            Direction::FromPhysical => sys::COMEDI_FROM_PHYSICAL,
        }
    }
}

/// A conversion polynomial (`comedi_polynomial_t`):
/// `Σ coefficients[i] · (x − expansion_origin)^i` for `i ≤ order`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Polynomial {
    /// Coefficients, lowest power first; those above `order` are ignored.
    pub coefficients: [f64; 4],
    /// The point the polynomial is expanded around.
    pub expansion_origin: f64,
    /// The highest power used (at most 3; larger values are treated as 3).
    pub order: u32,
}

impl Polynomial {
    /// The polynomial's value at `x` (Horner's rule around `expansion_origin`): the
    /// value `comedi_to_physical` returns, with no call into libcomedi and no
    /// allocation.
    #[inline]
    pub fn eval(&self, x: f64) -> f64 {
        let order = (self.order as usize).min(self.coefficients.len() - 1);
        let dx = x - self.expansion_origin;
        self.coefficients[..order]
            .iter()
            .rev()
            .fold(self.coefficients[order], |acc, &c| acc * dx + c)
    }

    /// Whether every coefficient in use and the origin are finite numbers.
    pub(crate) fn is_finite(&self) -> bool {
        let order = (self.order as usize).min(self.coefficients.len() - 1);
        self.expansion_origin.is_finite()
            && self.coefficients[..=order].iter().all(|c| c.is_finite())
    }
}

impl From<sys::comedi_polynomial_t> for Polynomial {
    fn from(p: sys::comedi_polynomial_t) -> Polynomial {
        Polynomial {
            coefficients: p.coefficients,
            expansion_origin: p.expansion_origin,
            order: p.order,
        }
    }
}

impl From<Polynomial> for sys::comedi_polynomial_t {
    fn from(p: Polynomial) -> sys::comedi_polynomial_t {
        sys::comedi_polynomial_t {
            coefficients: p.coefficients,
            expansion_origin: p.expansion_origin,
            order: p.order,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn horner_matches_the_power_sum() {
        let p = Polynomial {
            coefficients: [0.5, 2.0, -0.25, 0.125],
            expansion_origin: 1.0,
            order: 3,
        };
        for x in [-3.0, 0.0, 1.0, 2.5, 10.0] {
            let d: f64 = x - 1.0;
            let expected = 0.5 + 2.0 * d - 0.25 * d * d + 0.125 * d * d * d;
            assert!((p.eval(x) - expected).abs() < 1e-12, "x = {x}");
        }
    }

    #[test]
    fn order_limits_the_terms() {
        let p = Polynomial {
            coefficients: [1.0, 2.0, 100.0, 100.0],
            expansion_origin: 0.0,
            order: 1,
        };
        assert_eq!(p.eval(3.0), 7.0);
        let p0 = Polynomial { order: 0, ..p };
        assert_eq!(p0.eval(3.0), 1.0);
        let big = Polynomial { order: 9, ..p };
        assert_eq!(big.eval(1.0), 203.0);
    }
}
