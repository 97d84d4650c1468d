//! Checking a parsed file: every value against what the bench can do, every
//! error naming the key and the value, and the design (model, discretisation,
//! observer) derived once here.
//!
//! Key decision: everything a run needs is checked at load, the observer design
//! included, so a file that passes `motorlab check-config` cannot fail later for a
//! reason the file could have shown.

use std::path::PathBuf;

pub use motorlab_daq::CardSetup;
use motorlab_daq::{CalibrationChoice, ComediConfig, SimConfig};
use motorlab_fdd::{AlarmConfig, Band, DesignError, MotorDesign, PoleSpec};

use crate::sections::*;
use crate::{redact, secret};

fn design_error(section: &str, e: DesignError) -> String {
    match e {
        DesignError::Parameter { .. } => format!("{section}.{e}"),
        DesignError::Period(_) => format!("loop.{e}"),
        // A model this far out of scale comes from a [motor] value, not from the
        // observer's poles (the message said "observer:" for resistance_ohm = 1e308).
        DesignError::Discretization(_) => format!(
            "{section}: {e}: the model's time constants are out of any physical scale; check the [{section}] values"
        ),
        other => format!("observer: {other}"),
    }
}

fn validate_daemon(c: &Config) -> Result<(), String> {
    let listen = &c.server.listen;
    let addr: std::net::SocketAddr = listen.parse().map_err(|_| {
        format!("server.listen = {listen:?}: not an address and port like \"127.0.0.1:8080\"")
    })?;
    // `server.token` is the file's or MOTORLAB_TOKEN's (crate::environment); the
    // daemon checks again on the address it really listens on (`--listen`).
    if !addr.ip().is_loopback() && c.server.token.is_none() {
        return Err(format!(
            "server.listen = {listen:?}: listening beyond this machine needs server.token (or MOTORLAB_TOKEN)"
        ));
    }
    if let Some(t) = &c.server.token
        && t.chars().count() < MIN_TOKEN_CHARS
    {
        return Err(format!(
            "server.token: must be at least {MIN_TOKEN_CHARS} characters"
        ));
    }
    if c.server.max_connections == 0 || c.server.max_connections > 65_536 {
        return Err(format!(
            "server.max_connections = {}: must be 1..=65536",
            c.server.max_connections
        ));
    }
    for (i, h) in c.server.allowed_hosts.iter().enumerate() {
        if h.is_empty() || h.contains(['/', ' ', '@']) || h.contains("://") {
            return Err(format!(
                "server.allowed_hosts[{i}] = {h:?}: a host name, optionally with :port (e.g. \"bench.lab.example\" or \"bench.lab.example:443\")"
            ));
        }
    }
    if c.storage.dir.as_os_str().is_empty() {
        return Err("storage.dir = \"\": name a directory".to_string());
    }
    if let Some(n) = c.storage.max_bytes
        && n < MIN_STORAGE_BYTES
    {
        return Err(format!(
            "storage.max_bytes = {n}: must be at least {MIN_STORAGE_BYTES} (64 KiB)"
        ));
    }
    let (h, ctx) = (c.storage.retain_monitoring_h, c.storage.alarm_context_s);
    if !(h.is_finite() && h > 0.0 && h <= MAX_RETAIN_MONITORING_H) {
        return Err(format!(
            "storage.retain_monitoring_h = {h}: must be a number of hours above 0 and at most {MAX_RETAIN_MONITORING_H} (ten years)"
        ));
    }
    if !(ctx.is_finite() && (0.0..=MAX_ALARM_CONTEXT_S).contains(&ctx)) {
        return Err(format!(
            "storage.alarm_context_s = {ctx}: must be a number of seconds from 0 to {MAX_ALARM_CONTEXT_S} (a day)"
        ));
    }
    for (i, w) in c.webhooks.iter().enumerate() {
        let key = format!("webhooks[{i}]");
        if !(w.url.starts_with("http://") || w.url.starts_with("https://")) {
            return Err(format!(
                "{key}.url = {:?}: must start with http:// or https://",
                redact::url(&w.url)
            ));
        }
        if let Err(e) = secret::webhook_key(&w.secret) {
            return Err(format!("{key}.secret: {e}"));
        }
        if c.webhooks[..i].iter().any(|o| o.url == w.url) {
            return Err(format!(
                "{key}.url = {:?}: this endpoint is configured twice",
                redact::url(&w.url)
            ));
        }
        for e in &w.events {
            if !WEBHOOK_EVENTS.contains(&e.as_str()) {
                return Err(format!(
                    "{key}.events: {e:?} is not one of {}",
                    WEBHOOK_EVENTS.join(", ")
                ));
            }
        }
        if let Some(names) = &w.detectors {
            // The band's and the validity check's, then each entry's: what an
            // alarm's `detector` can be.
            let known: Vec<&str> = [crate::BAND, crate::VALIDITY]
                .into_iter()
                .chain(c.detectors.iter().map(|d| d.name()))
                .collect();
            if names.is_empty() {
                return Err(format!(
                    "{key}.detectors = []: would send no alarm; leave it out for every detector's, or name some of {}",
                    known.join(", ")
                ));
            }
            if let Some(n) = names.iter().find(|n| !known.contains(&n.as_str())) {
                return Err(format!(
                    "{key}.detectors: {n:?} is not a detector of this configuration ({})",
                    known.join(", ")
                ));
            }
        }
        if !(w.timeout_s.is_finite() && w.timeout_s > 0.0 && w.timeout_s <= 60.0) {
            return Err(format!(
                "{key}.timeout_s = {}: must be in (0, 60] seconds",
                w.timeout_s
            ));
        }
    }
    if let Some(n) = &c.nats {
        crate::nats::validate(n, c.server.token.is_some())?;
    }
    Ok(())
}

/// What validation derives from a file.
pub(crate) struct Validated {
    pub(crate) design: MotorDesign,
    pub(crate) alarm: AlarmConfig,
    pub(crate) detectors: Vec<crate::DetectorSetup>,
    pub(crate) card: CardSetup,
}

/// The most characters in a detector's name.
const MAX_DETECTOR_NAME: usize = 32;

/// Checks `[[detectors]]` and resolves their thresholds (an `arl0_h` is
/// calibrated on the design).
fn validate_detectors(
    c: &Config,
    design: &MotorDesign,
) -> Result<Vec<crate::DetectorSetup>, String> {
    use motorlab_fdd::{CusumConfig, GlrRampConfig, SequentialConfig};
    if c.detectors.len() > motorlab_fdd::MAX_SEQUENTIAL {
        return Err(format!(
            "detectors: {} are listed; at most {} may run beside the band",
            c.detectors.len(),
            motorlab_fdd::MAX_SEQUENTIAL
        ));
    }
    let mut out: Vec<crate::DetectorSetup> = Vec::new();
    for (i, d) in c.detectors.iter().enumerate() {
        let name = d.name();
        let at = format!("detectors[{i}] ({name:?})");
        let ok_name = crate::nats::is_name(name) && name.chars().count() <= MAX_DETECTOR_NAME;
        if !ok_name {
            return Err(format!(
                "detectors[{i}].name = {name:?}: must be 1 to {MAX_DETECTOR_NAME} letters, digits, '-' or '_'"
            ));
        }
        if name == crate::BAND || name == crate::VALIDITY {
            return Err(format!(
                "detectors[{i}].name = {name:?}: reserved for the band's own alarms; choose another"
            ));
        }
        if out.iter().any(|o| o.name == name) {
            return Err(format!(
                "detectors[{i}].name = {name:?}: another detector has this name"
            ));
        }
        let (config, calibration) = match *d {
            DetectorSection::Cusum {
                sigma_rad_s,
                mean_rad_s,
                drift_k,
                threshold_h,
                arl0_h,
                ..
            } => {
                let mut config = CusumConfig {
                    sigma_rad_s,
                    mean_rad_s,
                    drift_k,
                    threshold_h: 1.0,
                };
                // The other settings first: a calibration runs on a valid drift.
                config.validate().map_err(|e| format!("{at}.{e}"))?;
                let calibration = match (threshold_h, arl0_h) {
                    (Some(h), None) => {
                        config.threshold_h = h;
                        None
                    }
                    (None, Some(target)) => {
                        let cal = motorlab_fdd::cusum_threshold_for_arl0(
                            &design.observer,
                            drift_k,
                            target,
                        )
                        .map_err(|e| format!("{at}.{e}"))?;
                        config.threshold_h = cal.threshold_h;
                        Some((target, cal))
                    }
                    (Some(_), Some(_)) => {
                        return Err(format!(
                            "{at}: both threshold_h and arl0_h are given; give exactly one"
                        ));
                    }
                    (None, None) => {
                        return Err(format!(
                            "{at}: neither threshold_h nor arl0_h is given; give exactly one"
                        ));
                    }
                };
                config.validate().map_err(|e| format!("{at}.{e}"))?;
                (SequentialConfig::Cusum(config), calibration)
            }
            DetectorSection::GlrRamp {
                sigma_rad_s,
                mean_rad_s,
                window,
                threshold,
                clear_after,
                ..
            } => {
                let config = GlrRampConfig {
                    sigma_rad_s,
                    mean_rad_s,
                    window,
                    threshold,
                    clear_after: clear_after.unwrap_or(c.residual.clear_after),
                };
                config.validate().map_err(|e| format!("{at}.{e}"))?;
                (SequentialConfig::GlrRamp(config), None)
            }
        };
        out.push(crate::DetectorSetup {
            name: name.to_string(),
            config,
            calibration,
        });
    }
    Ok(out)
}

pub(crate) fn validate(c: &Config) -> Result<Validated, String> {
    validate_daemon(c)?;
    let period_s = c.loop_.period_s;
    if !(period_s.is_finite() && period_s > 0.0 && period_s <= 1.0) {
        return Err(format!(
            "loop.period_s = {period_s}: must be a number of seconds in (0, 1]"
        ));
    }
    let v = c.loop_.voltage_v;
    if !OUTPUT_RANGE.contains(v) {
        return Err(format!(
            "loop.voltage_v = {v}: must be a number of volts inside the card's output range {OUTPUT_RANGE}"
        ));
    }
    validate_loop(&c.loop_, c.card.kind)?;
    let poles = match (&c.observer.poles_s, &c.observer.poles_z) {
        (Some(p), None) => PoleSpec::S(p.clone()),
        (None, Some(p)) => PoleSpec::Z(p.clone()),
        (Some(_), Some(_)) => {
            return Err("observer: both poles_s and poles_z are given; give exactly one".into());
        }
        (None, None) => {
            return Err("observer: neither poles_s nor poles_z is given; give exactly one".into());
        }
    };
    let design =
        MotorDesign::new(c.motor, period_s, &poles).map_err(|e| design_error("motor", e))?;
    let r = &c.residual;
    let alarm = AlarmConfig {
        band: Band {
            lower: r.lower,
            upper: r.upper,
        },
        raise_after: r.raise_after,
        clear_after: r.clear_after,
        arm_after_s: r.arm_after_s,
    };
    alarm.validate().map_err(|e| format!("residual.{e}"))?;
    let settle = c.scoring.settle_s;
    if !(settle.is_finite() && settle >= 0.0) {
        return Err(format!(
            "scoring.settle_s = {settle}: must be a finite number of seconds of at least 0"
        ));
    }
    let card = match c.card.kind {
        CardKind::Sim => {
            let s = c.card.sim.as_ref().ok_or_else(|| {
                "card.kind = \"sim\" needs a [card.sim] table (at least tach_v_per_rad_s)"
                    .to_string()
            })?;
            let tach = s.tach_v_per_rad_s;
            if !(tach.is_finite() && tach > 0.0) {
                return Err(format!(
                    "card.sim.tach_v_per_rad_s = {tach}: must be a finite number greater than 0"
                ));
            }
            let noise = s.noise_std_rad_s;
            if !(noise.is_finite() && noise >= 0.0) {
                return Err(format!(
                    "card.sim.noise_std_rad_s = {noise}: must be a finite number of at least 0"
                ));
            }
            let plant = s.plant.apply(&c.motor);
            plant
                .validate()
                .map_err(|e| design_error("card.sim.plant", e))?;
            CardSetup::Sim(SimConfig {
                plant,
                period_s,
                tach_v_per_rad_s: tach,
                noise_std_rad_s: noise,
                seed: s.seed,
                quantize: s.quantize,
            })
        }
        CardKind::Comedi => CardSetup::Comedi(comedi_setup(c.card.comedi.as_ref())?),
    };
    let detectors = validate_detectors(c, &design)?;
    Ok(Validated {
        design,
        alarm,
        detectors,
        card,
    })
}

fn validate_loop(l: &LoopSection, kind: CardKind) -> Result<(), String> {
    if let Some(p) = l.priority
        && !(1..=99).contains(&p)
    {
        return Err(format!(
            "loop.priority = {p}: a SCHED_FIFO priority is 1..=99"
        ));
    }
    if l.deadman_misses == 0 {
        return Err("loop.deadman_misses = 0: must be at least 1".to_string());
    }
    if let Some(v) = l.max_speed_rad_s
        && !(v.is_finite() && v > 0.0)
    {
        return Err(format!(
            "loop.max_speed_rad_s = {v}: must be a finite number greater than 0"
        ));
    }
    if let Some(m) = l.max_voltage_v {
        if !(m.is_finite() && m > 0.0 && m <= OUTPUT_RANGE.max_v) {
            return Err(format!(
                "loop.max_voltage_v = {m}: must be in (0, {}] volts",
                OUTPUT_RANGE.max_v
            ));
        }
        if l.voltage_v.abs() > m {
            return Err(format!(
                "loop.voltage_v = {}: above loop.max_voltage_v = {m}",
                l.voltage_v
            ));
        }
    }
    if l.pace == PaceSetting::Free && kind != CardKind::Sim {
        return Err(
            "loop.pace = \"free\": only the simulated card can run unpaced (real hardware runs in real time)"
                .to_string(),
        );
    }
    Ok(())
}

fn comedi_setup(s: Option<&ComediSection>) -> Result<ComediConfig, String> {
    let s = s.ok_or_else(|| {
        "card.kind = \"comedi\" needs a [card.comedi] table (device, ai_channel, ai_range, ai_aref, ao_channel, tach_v_per_rad_s)".to_string()
    })?;
    let tach = s.tach_v_per_rad_s;
    if !(tach.is_finite() && tach > 0.0) {
        return Err(format!(
            "card.comedi.tach_v_per_rad_s = {tach}: must be a finite number greater than 0"
        ));
    }
    if s.device.as_os_str().is_empty() {
        return Err(
            "card.comedi.device = \"\": name the device node, e.g. \"/dev/comedi0\"".to_string(),
        );
    }
    let calibration = match s.calibration.as_deref() {
        None | Some("default") => CalibrationChoice::Default,
        Some("none") => CalibrationChoice::Nominal,
        Some("") => {
            return Err(
                "card.comedi.calibration = \"\": give \"default\", \"none\" or a file's path"
                    .to_string(),
            );
        }
        Some(path) => CalibrationChoice::File(PathBuf::from(path)),
    };
    Ok(ComediConfig {
        device: s.device.clone(),
        board: s.board.clone(),
        ai_subdevice: s.ai_subdevice,
        ai_channel: s.ai_channel,
        ai_range: s.ai_range,
        ai_aref: s.ai_aref,
        ao_subdevice: s.ao_subdevice,
        ao_channel: s.ao_channel,
        ao_range: s.ao_range,
        calibration,
        tach_v_per_rad_s: tach,
    })
}
