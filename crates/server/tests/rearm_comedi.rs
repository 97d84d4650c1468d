//! The re-arm on a card that fails (issue 12): the emulated NI PCI-6229 under the
//! real libcomedi, the simulated motor behind it, the daemon on 127.0.0.1 at its
//! real pace. The card goes away mid-run: the loop stops (health 503); a re-arm
//! while it is still gone fails its self-check with one clear message and leaves the
//! loop stopped; once the card is back, a re-arm runs the loop again (health 200)
//! and an experiment finishes. A card read that stalls trips the deadman, which
//! stays latched until the re-arm too.

mod common;

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use comedi_emu::{Board, EmulatedDevice, Fault, Plant};
use motorlab_daq::{AnalogInput, AnalogOutput, Daq, SimCard};
use serde_json::json;

/// The simulated motor and a 1 V per rad/s tachogenerator, on AO0 and AI0; the
/// next read stalls for the milliseconds in `stall_ms` (a hung card transfer).
struct Motor(SimCard, Arc<AtomicU64>);

impl Plant for Motor {
    fn write(&mut self, channel: u32, volts: f64) {
        if channel == 0 {
            let _ = self.0.write_volts(AnalogOutput(0), volts);
        }
    }

    fn read(&mut self, channel: u32, _aref: u32) -> f64 {
        if channel != 0 {
            return 0.0;
        }
        let stall = self.1.swap(0, Ordering::SeqCst);
        if stall > 0 {
            std::thread::sleep(Duration::from_millis(stall));
        }
        // Saturation is an error of the simulated card; at the pins, beyond range.
        self.0.read_volts(AnalogInput(0)).unwrap_or(10.5)
    }
}

/// `config/pci6229.toml` on the emulated device: nominal conversion, no
/// `SCHED_FIFO` or `mlockall` (a test), the deadman after `deadman_misses` periods
/// (generous: a loaded machine must not trip it by itself).
fn setup(dev: &EmulatedDevice, deadman_misses: u64) -> motorlab_config::Setup {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/pci6229.toml");
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("\"/dev/comedi0\"", &format!("{:?}", dev.path()))
        .replace("calibration = \"default\"", "calibration = \"none\"")
        .replace("priority = 80", "")
        .replace("lock_memory = true", "lock_memory = false")
        .replace(
            "deadman_misses = 20",
            &format!("deadman_misses = {deadman_misses}"),
        );
    motorlab_config::parse(&text, &path).unwrap()
}

fn bench() -> (EmulatedDevice, Arc<AtomicU64>) {
    let default = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    let s = motorlab_config::load(&default).unwrap();
    let motorlab_daq::CardSetup::Sim(mut cfg) = s.card else {
        unreachable!("default.toml has a simulated card")
    };
    cfg.quantize = false;
    cfg.tach_v_per_rad_s = 1.0;
    let dev = EmulatedDevice::new(Board::pci6229());
    let stall = Arc::new(AtomicU64::new(0));
    dev.set_plant(Motor(SimCard::new(cfg).unwrap(), Arc::clone(&stall)));
    (dev, stall)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_card_that_failed_is_rearmed_once_its_self_check_passes() {
    let (dev, _) = bench();
    let lab = common::daemon_with(setup(&dev, 2000)).await;
    let (status, _) = lab.send("GET", "/api/health", None).await;
    assert_eq!(status, 200);

    // The card goes away mid-run: the loop stops.
    dev.inject(Fault::Gone);
    let h = lab.wait_status("/api/health", |s, _| s == 503).await;
    assert!(h["reason"].as_str().unwrap().contains("card error"), "{h}");

    // Still gone: the self-check fails, one clear message, the loop stays stopped.
    let (status, err) = lab.send("POST", "/api/loop/start", Some(json!({}))).await;
    assert_eq!(
        (status, err["error"].as_str()),
        (503, Some("card_failed")),
        "{err}"
    );
    let message = err["message"].as_str().unwrap();
    assert!(
        message.contains("self-check") && message.contains(dev.path()),
        "{message}"
    );
    let (status, _) = lab.send("GET", "/api/health", None).await;
    assert_eq!(status, 503);
    let (status, _) = lab
        .send("POST", "/api/experiments", Some(json!({"duration_s": 1})))
        .await;
    assert_eq!(status, 409);

    // Back: the re-arm runs the self-check again and the loop runs.
    dev.clear_faults();
    let (status, r) = lab.send("POST", "/api/loop/start", Some(json!({}))).await;
    assert_eq!(status, 200, "{r}");
    assert!(
        r["self_check"]
            .as_array()
            .unwrap()
            .iter()
            .any(|l| l.as_str().unwrap().contains("pci-6229")),
        "{r}"
    );
    let (status, _) = lab.send("GET", "/api/health", None).await;
    assert_eq!(status, 200);
    let e = lab.run(json!({"duration_s": 1})).await;
    assert_eq!(e["state"], "finished", "{e}");
    // Recorded (a loaded machine may miss a few periods: those have no sample).
    assert!(e["samples"].as_u64() > Some(0), "{e}");
    lab.server.shutdown().await.unwrap();
    // Shut down at 0 V on the card's output: raw 32768 of the ±10 V range.
    assert_eq!(dev.ao_raw(0), Some(32768));
}

// A card transfer that hangs for 1.5 s: the deadman (100 missed periods, 0.5 s)
// stops the loop at 0 V; the trip stays latched until the re-arm, after which an
// experiment runs.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deadman_trip_stays_latched_until_it_is_rearmed() {
    let (dev, stall) = bench();
    let lab = common::daemon_with(setup(&dev, 100)).await;
    lab.wait_status("/api/status", |_, st| {
        st["loop"]["ticks"].as_u64() > Some(10)
    })
    .await;
    stall.store(1500, Ordering::SeqCst);
    let h = lab.wait_status("/api/health", |s, _| s == 503).await;
    assert!(h["reason"].as_str().unwrap().contains("deadman"), "{h}");
    let (status, err) = lab
        .send("POST", "/api/experiments", Some(json!({"duration_s": 1})))
        .await;
    assert_eq!(
        (status, err["error"].as_str()),
        (409, Some("loop_stopped")),
        "{err}"
    );
    let (status, _) = lab.send("GET", "/api/health", None).await;
    assert_eq!(status, 503, "latched");
    let (status, r) = lab.send("POST", "/api/loop/start", Some(json!({}))).await;
    assert_eq!(status, 200, "{r}");
    assert!(
        r["was_stopped"].as_str().unwrap().contains("deadman"),
        "{r}"
    );
    let e = lab.run(json!({"duration_s": 1})).await;
    assert_eq!(e["state"], "finished", "{e}");
    lab.server.shutdown().await.unwrap();
    assert_eq!(dev.ao_raw(0), Some(32768));
}
