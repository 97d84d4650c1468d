//! What one real-time tick costs on the CPU, card I/O excluded: the loop's full
//! iteration (clock reads, command poll, detector step, sample push, statistics) on a
//! card whose read and write do nothing, against its peer in the same run, the bare
//! detector step of `motorlab-fdd`. The simulated card's iteration is measured too.
//! Each iteration also pops its sample, as the daemon's consumer would.
//!
//! `cargo bench -p motorlab-rt --bench tick`

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use motorlab_daq::{
    AnalogInput, AnalogOutput, CardInfo, CardSetup, Channels, Daq, DaqError, SimCard, VoltRange,
};
use motorlab_fdd::Detector;
use motorlab_rt::{Engine, LoopConfig, MonotonicClock, Pace, RtLoop};

/// A card with no I/O: a fixed tachogenerator voltage in, writes discarded.
struct NullCard([AnalogOutput; 1]);

impl Daq for NullCard {
    fn info(&self) -> CardInfo {
        CardInfo {
            kind: "null",
            board: "none".to_string(),
            calibration: "none".to_string(),
        }
    }
    fn input_range(&self, _: AnalogInput) -> Result<VoltRange, DaqError> {
        Ok(VoltRange::BIPOLAR_10V)
    }
    fn output_range(&self, _: AnalogOutput) -> Result<VoltRange, DaqError> {
        Ok(VoltRange::BIPOLAR_10V)
    }
    fn output_channels(&self) -> &[AnalogOutput] {
        &self.0
    }
    #[inline]
    fn read_volts(&mut self, _: AnalogInput) -> Result<f64, DaqError> {
        Ok(black_box(4.97))
    }
    #[inline]
    fn write_volts(&mut self, _: AnalogOutput, v: f64) -> Result<(), DaqError> {
        black_box(v);
        Ok(())
    }
}

fn bench(c: &mut Criterion) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/paper.toml");
    let setup = motorlab_config::load(&path).unwrap();
    let detector = || Detector::new(&setup.design.observer, setup.alarm);
    let config = LoopConfig {
        pace: Pace::FreeRunning,
        voltage_v: 6.0,
        ..LoopConfig::default()
    };
    let mut g = c.benchmark_group("tick");

    let mut d = detector();
    g.bench_function("detector_step", |b| {
        b.iter(|| black_box(d.step(black_box(4.97), 6.0)))
    });

    let engine = Engine::new(
        NullCard([AnalogOutput(0)]),
        detector(),
        Channels::default(),
        1.0,
    );
    let (mut lp, mut control) = RtLoop::new(engine, config.clone(), MonotonicClock).unwrap();
    g.bench_function("loop_iteration_no_card_io", |b| {
        b.iter(|| {
            lp.run_one_iteration();
            black_box(control.samples.pop().ok())
        })
    });

    let CardSetup::Sim(sim) = &setup.card else {
        unreachable!("paper.toml uses the simulated card")
    };
    let engine = Engine::new(
        SimCard::new(sim.clone()).unwrap(),
        detector(),
        Channels::default(),
        1.0,
    );
    let (mut lp, mut control) = RtLoop::new(engine, config, MonotonicClock).unwrap();
    g.bench_function("loop_iteration_sim_card", |b| {
        b.iter(|| {
            lp.run_one_iteration();
            black_box(control.samples.pop().ok())
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
