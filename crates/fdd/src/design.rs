//! The whole design for one motor: continuous model, ZOH model, observer gain.

use nalgebra::Complex;

use crate::{
    ContinuousModel, DesignError, DiscreteModel, MotorParams, ObserverDesign, PoleSpec,
    design_observer, zoh,
};

/// Everything `motorlab model` reports, computed once at start-up.
#[derive(Debug, Clone, PartialEq)]
pub struct MotorDesign {
    /// The parameters the model was built from.
    pub params: MotorParams,
    /// `A`, `B`, `C`.
    pub continuous: ContinuousModel,
    /// `Ad`, `Bd`, `C`, `L`, observer poles and `g`.
    pub observer: ObserverDesign<2, 1>,
}

impl MotorDesign {
    /// Builds the model, discretizes it at `period_s` and places the observer poles.
    pub fn new(params: MotorParams, period_s: f64, poles: &PoleSpec) -> Result<Self, DesignError> {
        let continuous = params.state_space()?;
        let model = zoh(&continuous.A, &continuous.B, &continuous.C, period_s)?;
        let observer = design_observer(&model, poles)?;
        Ok(Self {
            params,
            continuous,
            observer,
        })
    }

    /// The discrete model.
    pub fn discrete(&self) -> &DiscreteModel<2, 1> {
        &self.observer.model
    }

    /// Loop period in seconds.
    pub fn period_s(&self) -> f64 {
        self.observer.model.period_s
    }

    /// Eigenvalues of `A` (s⁻¹).
    pub fn plant_poles_s(&self) -> [Complex<f64>; 2] {
        self.continuous.poles_s()
    }

    /// The observer poles mapped back to the s-plane, `s = ln(z) / Ts` (s⁻¹).
    pub fn observer_poles_s(&self) -> [Complex<f64>; 2] {
        self.observer.poles_z.map(|z| z.ln() / self.period_s())
    }

    /// The scalar sensor-bias-to-residual gain `g`.
    pub fn sensor_bias_gain(&self) -> f64 {
        self.observer.sensor_bias_gain[(0, 0)]
    }
}
