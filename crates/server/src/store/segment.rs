//! A segment: one run of the loop (a daemon start or a re-arm), the frame every
//! recorded tick of it is read in: when its tick 0 was, its period, and the
//! observer design its chunks are replayed with.
//!
//! Key decision: the design is stored as the numbers the loop ran with, each
//! written in the shortest form that parses back to the same `f64`, so a replay
//! years later builds the very observer of the day; a segment also keeps its
//! provenance (configuration, card, version), which is what explains any range of
//! monitoring afterwards.

use motorlab_fdd::{Complex, DiscreteModel, ObserverDesign};
use nalgebra::{Matrix1x2, Matrix2, SMatrix, Vector2};
use serde_json::{Value, json};

/// A segment as the daemon begins it.
#[derive(Debug, Clone)]
pub struct NewSegment {
    /// The instant of loop tick 0 (ms since the Unix epoch): a re-armed loop's ticks
    /// go on from the last one's, so this is its start less the ticks before it.
    pub origin_unix_ms: f64,
    /// The first loop tick it records.
    pub first_tick: u64,
    /// The observer design the loop runs.
    pub design: ObserverDesign<2, 1>,
    /// The configuration, card and version, as an experiment's provenance has them.
    pub provenance: Value,
}

/// The design as stored.
pub fn design_json(d: &ObserverDesign<2, 1>) -> Value {
    let m = &d.model;
    json!({
        "period_s": m.period_s,
        "Ad": [m.Ad[(0, 0)], m.Ad[(0, 1)], m.Ad[(1, 0)], m.Ad[(1, 1)]],
        "Bd": [m.Bd[0], m.Bd[1]],
        "C": [m.C[(0, 0)], m.C[(0, 1)]],
        "L": [d.gain[(0, 0)], d.gain[(1, 0)]],
        "poles_z": d.poles_z.iter().map(|p| [p.re, p.im]).collect::<Vec<_>>(),
        "g": d.sensor_bias_gain[(0, 0)],
    })
}

/// The design [`design_json`] stored; None if it is not one.
pub fn design_from_json(v: &Value) -> Option<ObserverDesign<2, 1>> {
    let nums = |key: &str, n: usize| -> Option<Vec<f64>> {
        let a = v.get(key)?.as_array()?;
        (a.len() == n)
            .then(|| a.iter().map(Value::as_f64).collect::<Option<Vec<_>>>())
            .flatten()
    };
    let ad = nums("Ad", 4)?;
    let bd = nums("Bd", 2)?;
    let c = nums("C", 2)?;
    let l = nums("L", 2)?;
    let poles = v.get("poles_z")?.as_array()?;
    let pole = |i: usize| -> Option<Complex<f64>> {
        let p = poles.get(i)?.as_array()?;
        Some(Complex::new(p.first()?.as_f64()?, p.get(1)?.as_f64()?))
    };
    Some(ObserverDesign {
        model: DiscreteModel {
            period_s: v.get("period_s")?.as_f64()?,
            Ad: Matrix2::new(ad[0], ad[1], ad[2], ad[3]),
            Bd: Vector2::new(bd[0], bd[1]),
            C: Matrix1x2::new(c[0], c[1]),
        },
        gain: SMatrix::<f64, 2, 1>::new(l[0], l[1]),
        poles_z: [pole(0)?, pole(1)?],
        sensor_bias_gain: SMatrix::<f64, 1, 1>::new(v.get("g")?.as_f64()?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use motorlab_fdd::{MotorDesign, MotorParams, Pole, PoleSpec};

    #[test]
    fn a_design_survives_its_json_bit_for_bit() {
        let d = MotorDesign::new(
            MotorParams::PAPER,
            0.005,
            &PoleSpec::S(vec![Pole::Real(-15.0), Pole::Real(-115.0)]),
        )
        .unwrap()
        .observer;
        let text = design_json(&d).to_string();
        let back = design_from_json(&serde_json::from_str(&text).unwrap()).unwrap();
        let bits = |d: &ObserverDesign<2, 1>| -> Vec<u64> {
            let m = &d.model;
            m.Ad.iter()
                .chain(m.Bd.iter())
                .chain(m.C.iter())
                .chain(d.gain.iter())
                .chain(d.sensor_bias_gain.iter())
                .chain([m.period_s].iter())
                .map(|x| x.to_bits())
                .collect()
        };
        assert_eq!(bits(&back), bits(&d));
        assert_eq!(back.poles_z, d.poles_z);
        assert!(design_from_json(&json!({"period_s": 0.005})).is_none());
    }
}
