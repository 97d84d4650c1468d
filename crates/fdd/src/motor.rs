//! The permanent-magnet DC motor of the paper (Section 2.1) as a continuous state space.
//!
//! States `x = [Ia, ω]` (armature current in A, shaft speed in rad/s), input `u`
//! (armature voltage in V), output `y = ω`:
//!
//! ```text
//! L·dIa/dt = -R·Ia - Kb·ω + u
//! J·dω/dt  =  Kt·Ia - B·ω
//! ```
//!
//! Two errata of the paper are handled here:
//! 1. the paper prints `A22 = +Bm/Jm`; damping opposes motion, so the entry is `-B/J`;
//! 2. the paper's table gives `Lm = 0.0197991 mH`; the only reading consistent with a
//!    5 ms sample time is henries (an 8.2 ms electrical time constant), so the field is
//!    `inductance_h` and the unit is never implied.

use nalgebra::{Complex, Matrix1x2, Matrix2, Vector2};
use serde::{Deserialize, Serialize};

use crate::DesignError;

/// Motor parameters, each name carrying its unit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MotorParams {
    /// Armature resistance `R` (Ω).
    pub resistance_ohm: f64,
    /// Armature inductance `L` (H; the paper's "mH" is erratum 2).
    pub inductance_h: f64,
    /// Back-EMF constant `Kb` (V·s/rad).
    pub back_emf_v_s_per_rad: f64,
    /// Torque constant `Kt` (N·m/A).
    pub torque_constant_nm_per_a: f64,
    /// Rotor inertia `J` (kg·m²).
    pub inertia_kg_m2: f64,
    /// Viscous damping `B` (N·m·s/rad).
    pub damping_nm_s_per_rad: f64,
}

/// The continuous state space `ẋ = A·x + B·u`, `y = C·x` of the motor.
#[allow(non_snake_case)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuousModel {
    /// State matrix (2×2), rows/columns `[Ia, ω]`.
    pub A: Matrix2<f64>,
    /// Input vector (2×1): the voltage enters the electrical equation only.
    pub B: Vector2<f64>,
    /// Output row (1×2): the tachogenerator measures speed.
    pub C: Matrix1x2<f64>,
}

impl MotorParams {
    /// The parameters of the paper's table (Alkaya & Eker), with `L` read as henries.
    pub const PAPER: MotorParams = MotorParams {
        resistance_ohm: 2.4021,
        inductance_h: 0.019_799_1,
        back_emf_v_s_per_rad: 1.0452,
        torque_constant_nm_per_a: 1.04,
        inertia_kg_m2: 0.076058,
        damping_nm_s_per_rad: 0.069858,
    };

    /// Checks that every parameter is a finite, physical value; the error names the
    /// parameter and the value.
    pub fn validate(&self) -> Result<(), DesignError> {
        let positive = [
            ("resistance_ohm", self.resistance_ohm),
            ("inductance_h", self.inductance_h),
            ("back_emf_v_s_per_rad", self.back_emf_v_s_per_rad),
            ("torque_constant_nm_per_a", self.torque_constant_nm_per_a),
            ("inertia_kg_m2", self.inertia_kg_m2),
        ];
        for (name, value) in positive {
            if !(value.is_finite() && value > 0.0) {
                return Err(DesignError::Parameter {
                    name,
                    value,
                    reason: "must be a finite number greater than 0",
                });
            }
        }
        let damping = self.damping_nm_s_per_rad;
        if !(damping.is_finite() && damping >= 0.0) {
            return Err(DesignError::Parameter {
                name: "damping_nm_s_per_rad",
                value: damping,
                reason: "must be a finite number of at least 0",
            });
        }
        Ok(())
    }

    /// The continuous state space (PAPER.md, Eq. (10) with erratum 1).
    pub fn state_space(&self) -> Result<ContinuousModel, DesignError> {
        self.validate()?;
        let (r, l) = (self.resistance_ohm, self.inductance_h);
        let (kb, kt) = (self.back_emf_v_s_per_rad, self.torque_constant_nm_per_a);
        let (j, b) = (self.inertia_kg_m2, self.damping_nm_s_per_rad);
        Ok(ContinuousModel {
            // Erratum 1: -b/j, not the printed +b/j.
            A: Matrix2::new(-r / l, -kb / l, kt / j, -b / j),
            B: Vector2::new(1.0 / l, 0.0),
            C: Matrix1x2::new(0.0, 1.0),
        })
    }
}

impl ContinuousModel {
    /// Eigenvalues of `A` in s⁻¹ (closed form for 2×2), slowest last when real.
    pub fn poles_s(&self) -> [Complex<f64>; 2] {
        let a = &self.A;
        let trace = a[(0, 0)] + a[(1, 1)];
        let det = a[(0, 0)] * a[(1, 1)] - a[(0, 1)] * a[(1, 0)];
        let disc = trace * trace / 4.0 - det;
        if disc >= 0.0 {
            let s = disc.sqrt();
            [
                Complex::new(trace / 2.0 - s, 0.0),
                Complex::new(trace / 2.0 + s, 0.0),
            ]
        } else {
            let s = (-disc).sqrt();
            [Complex::new(trace / 2.0, s), Complex::new(trace / 2.0, -s)]
        }
    }

    /// Steady state `x_ss = -A⁻¹·B·u` at a constant voltage, or `None` when `A` is
    /// singular (no finite steady state).
    pub fn steady_state(&self, voltage_v: f64) -> Option<Vector2<f64>> {
        self.A.try_inverse().map(|inv| -(inv * self.B) * voltage_v)
    }
}
