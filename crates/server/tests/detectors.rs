//! Sequential detectors beside the band (issue 16), as a user of the daemon sees
//! them, on real sockets of 127.0.0.1: a `[[detectors]]` ramp GLR raises on the
//! paper's incipient fault before the band does, and its alarm says so everywhere
//! an alarm is told: the stream's frame, the webhook, the alarm log and the
//! experiment's score; each residual alarm is diagnosed. Every wait is for a
//! condition (a final state, a frame, a webhook).

use std::sync::{Arc, Mutex};

use futures_util::StreamExt;
use serde_json::{Value, json};
use tokio_tungstenite::tungstenite::Message;

mod common;
use common::{Receiver, WAIT, poll};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_ramp_glr_raises_before_the_band_and_every_alarm_names_its_detector() {
    let receiver = Receiver::start().await;
    // A second endpoint for the band's alarms only (`detectors = ["band"]`).
    let band_only = Receiver::start().await;
    let events = ["alarm.raised", "alarm.diagnosed"];
    // config/default.toml's detectors: a ramp GLR ("ramp") and a CUSUM ("cusum").
    let setup = common::setup(&format!(
        "{}{}detectors = [\"band\"]\n",
        receiver.config_for(&events),
        band_only.config_for(&events)
    ));
    let names: Vec<&str> = setup.detectors.iter().map(|x| x.name.as_str()).collect();
    assert_eq!(names, ["ramp", "cusum"], "config/default.toml's detectors");
    let d = common::daemon_with(setup).await;
    let api = d.api();
    let url = api.base.replacen("http://", "ws://", 1) + "/ws";
    let (mut ws, _) = tokio_tungstenite::connect_async(url).await.unwrap();
    // The raises, as they arrive (samples frames are skipped).
    let kept: Arc<Mutex<Vec<Value>>> = Arc::default();
    let into = Arc::clone(&kept);
    let reader = tokio::spawn(async move {
        while let Some(Ok(m)) = ws.next().await {
            if let Message::Text(t) = m {
                let v: Value = serde_json::from_str(&t).unwrap();
                if (v["type"] == "alarm" && v["state"] == "raised")
                    || v["type"] == "alarm_diagnosed"
                {
                    into.lock().unwrap().push(v);
                }
            }
        }
    });

    let done = d
        .run(json!({"duration_s": 5.0, "faults": [
            {"kind": "incipient", "target": "sensor", "start_s": 2.0, "slope_per_s": 0.12}
        ]}))
        .await;
    assert_eq!(done["state"], "finished", "{done}");

    // The stream: a raise of each detector, the GLR's first.
    let raises: Vec<Value> = poll("a raise from the band and the ramp GLR", WAIT, async || {
        let raises: Vec<Value> = kept
            .lock()
            .unwrap()
            .iter()
            .filter(|f| f["type"] == "alarm")
            .cloned()
            .collect();
        let names: Vec<&str> = raises
            .iter()
            .filter_map(|r| r["detector"].as_str())
            .collect();
        if names.contains(&"band") && names.contains(&"ramp") {
            Ok(raises)
        } else {
            Err(format!("{raises:?}"))
        }
    })
    .await;
    // Each residual alarm is diagnosed once the samples after its raise are in:
    // the GLR's says a sensor ramp (or cannot tell sensor from actuator), since
    // when, and how steep.
    let ramp_id = raises.iter().find(|r| r["detector"] == "ramp").unwrap()["alarm_id"].clone();
    let diagnosed = poll("the GLR's alarm diagnosed", WAIT, async || {
        kept.lock()
            .unwrap()
            .iter()
            .find(|f| f["type"] == "alarm_diagnosed" && f["alarm"]["id"] == ramp_id)
            .cloned()
            .ok_or_else(|| "not yet".to_string())
    })
    .await;
    reader.abort();
    let x = &diagnosed["alarm"]["diagnosis"];
    assert_eq!(x["kind"], "incipient", "{diagnosed}");
    assert!(x["target"] == "sensor" || x["target"] == "ambiguous", "{x}");
    let slope = x["slope_per_s"].as_f64().unwrap();
    if x["target"] == "sensor" {
        assert!((slope - 0.12).abs() < 0.03, "{x}");
    }
    let before = x["onset_before_raise_s"].as_f64().unwrap();
    assert!((0.0..0.5).contains(&before), "{x}");
    // On the experiment's clock: the ramp starts at 2 s.
    let onset_s = x["onset_s"].as_f64().unwrap();
    assert!((onset_s - 2.0).abs() < 0.1, "{x}");
    let tick_of = |name: &str| {
        raises
            .iter()
            .find(|r| r["detector"] == name)
            .and_then(|r| r["experiment_tick"].as_u64())
            .unwrap()
    };
    let (ramp, band) = (tick_of("ramp"), tick_of("band"));
    assert!(
        ramp >= 400,
        "no GLR alarm before the fault's onset at tick 400: {ramp}"
    );
    assert!(ramp < band, "the GLR at tick {ramp}, the band at {band}");

    // The score: the band's fields as before, each detector's under its name.
    let score = &done["score"];
    let delay = |v: &Value| v["faults"][0]["delay_s"].as_f64().unwrap();
    assert!(delay(&score["detectors"]["ramp"]) < delay(score), "{score}");
    assert!(
        score["detectors"]["cusum"]["faults"][0]["delay_s"].is_number(),
        "{score}"
    );

    // The alarm log and the webhooks name the detector too.
    let (status, page) = api.get("/api/alarms?limit=500").await;
    assert_eq!(status, 200);
    let logged: Vec<&str> = page["items"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|a| a["detector"].as_str())
        .collect();
    assert!(
        logged.contains(&"ramp") && logged.contains(&"band"),
        "{page}"
    );
    receiver
        .wait_body("the GLR's alarm.raised", |b| {
            b["type"] == "alarm.raised" && b["data"]["detector"] == "ramp"
        })
        .await;
    // The diagnosis, made after the raise's webhook left, follows as its own event.
    let hook = receiver
        .wait_body("the GLR's alarm.diagnosed", |b| {
            b["type"] == "alarm.diagnosed" && b["data"]["id"] == ramp_id
        })
        .await;
    assert_eq!(hook["diagnosis"], diagnosed["alarm"]["diagnosis"], "{hook}");
    assert_eq!(hook["detector"], "ramp", "{hook}");

    // The band-only endpoint: once every delivery is made, it has the band's
    // alarm events and no other detector's.
    d.wait_status("/api/webhooks/deliveries?limit=500", |_, log| {
        log["items"]
            .as_array()
            .is_some_and(|items| items.iter().all(|x| x["state"] == "delivered"))
    })
    .await;
    let detectors: std::collections::BTreeSet<String> = band_only
        .hooks()
        .iter()
        .map(|h| {
            h.json()["data"]["detector"]
                .as_str()
                .unwrap_or("?")
                .to_string()
        })
        .collect();
    assert_eq!(
        detectors,
        ["band".to_string()].into(),
        "the band-only endpoint's alarms"
    );
    assert!(
        !receiver.of_type("alarm.raised").is_empty()
            && receiver.hooks().len() > band_only.hooks().len(),
        "the other endpoint had every detector's"
    );
}

// A broken `[[detectors]]` entry is refused at load with one message naming the
// entry and the key.
#[test]
fn a_broken_detector_entry_is_named() {
    let hook = |detectors: &str| {
        format!(
            "[[webhooks]]\nurl = \"http://127.0.0.1:9/\"\nsecret = \"{}\"\ndetectors = {detectors}\n",
            common::WEBHOOK_SECRET
        )
    };
    let hooks = [hook("[\"band\", \"rampp\"]"), hook("[]")];
    let cases = [
        (
            "[[detectors]]\nkind = \"glr-ramp\"\nname = \"r\"\nsigma_rad_s = 0.005\nwindow = 0\nthreshold = 20.0\n",
            "detectors[2] (\"r\").window = 0",
        ),
        (
            "[[detectors]]\nkind = \"cusum\"\nname = \"c\"\nsigma_rad_s = 0.005\n",
            "detectors[2] (\"c\"): neither threshold_h nor arl0_h",
        ),
        (
            "[[detectors]]\nkind = \"cusum\"\nname = \"band\"\nsigma_rad_s = 0.005\nthreshold_h = 5.0\n",
            "detectors[2].name = \"band\": reserved",
        ),
        (
            "[[detectors]]\nkind = \"cusum\"\nname = \"c\"\nsigma_rad_s = -1.0\nthreshold_h = 5.0\n",
            "detectors[2] (\"c\").sigma_rad_s = -1",
        ),
        (
            "[[detectors]]\nkind = \"cusum\"\nname = \"c\"\nsigma_rad_s = 0.005\narl0_h = 0.0\n",
            "detectors[2] (\"c\").arl0_h = 0",
        ),
        (
            "[[detectors]]\nkind = \"cusum\"\nname = \"c\"\nsigma_rad_s = 0.005\nthreshold_h = 5.0\n[[detectors]]\nkind = \"cusum\"\nname = \"c\"\nsigma_rad_s = 0.005\nthreshold_h = 6.0\n",
            "detectors[3].name = \"c\": another detector has this name",
        ),
        (
            "[[detectors]]\nkind = \"wavelet\"\nname = \"w\"\n",
            "unknown variant `wavelet`",
        ),
        // The other kind's key, named with its entry.
        (
            "[[detectors]]\nkind = \"cusum\"\nname = \"c\"\nsigma_rad_s = 0.005\nthreshold_h = 5.0\nwindow = 3\n",
            "unknown field `window` in the [[detectors]] entry \"c\" (kind = \"cusum\")",
        ),
        (
            "[[detectors]]\nkind = \"glr-ramp\"\nname = \"r\"\nsigma_rad_s = 0.005\nthreshold = 20.0\n",
            "missing field `window` in the [[detectors]] entry \"r\"",
        ),
        // A webhook's detectors must be this configuration's.
        (
            hooks[0].as_str(),
            "webhooks[0].detectors: \"rampp\" is not a detector of this configuration (band, validity, ramp, cusum)",
        ),
        (
            hooks[1].as_str(),
            "webhooks[0].detectors = []: would send no alarm",
        ),
        // A wrong type, shown at its own line.
        (
            "[[detectors]]\nkind = \"cusum\"\nname = 5\nsigma_rad_s = 0.005\nthreshold_h = 5.0\n",
            "| name = 5",
        ),
    ];
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../config/default.toml");
    // After the default's two entries: the new one is detectors[2].
    let base = std::fs::read_to_string(&path).unwrap();
    for (extra, want) in cases {
        let err = motorlab_config::parse(&format!("{base}\n{extra}"), &path).unwrap_err();
        assert!(
            err.message.contains(want),
            "{want:?} not in {:?}",
            err.message
        );
    }
}

// A calibration for a false-alarm rate: the band for 60 alarms an hour, measured
// on the runs and applied on request; a CUSUM's threshold_h for the same rate,
// which is the configuration's to hold (apply says so); and one clear error for
// each way of asking wrongly.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_calibration_for_a_false_alarm_rate_proposes_the_band_and_a_cusum_threshold() {
    // config/default.toml's detectors, its CUSUM named "cusum".
    let d = common::daemon("").await;
    let finished = async |body: Value| {
        let (status, cal) = d.send("POST", "/api/calibrations", Some(body)).await;
        assert_eq!(status, 201, "{cal}");
        let id = cal["id"].as_u64().unwrap();
        d.wait_status(&format!("/api/calibrations/{id}"), |_, c| {
            c["state"] != "running"
        })
        .await
    };

    // One long run: the simulated card restarts its noise with every experiment, so
    // more runs would repeat the same samples.
    let band = finished(json!({"runs": 1, "duration_s": 600, "far_per_h": 60.0})).await;
    assert_eq!(band["state"], "finished", "{band}");
    assert_eq!(
        (&band["method"], &band["detector"]),
        (&json!("far_per_h"), &json!("band"))
    );
    let p = &band["proposal"];
    let (lo, hi) = (p["lower"].as_f64().unwrap(), p["upper"].as_f64().unwrap());
    let (mean, sigma) = (
        p["mean_rad_s"].as_f64().unwrap(),
        p["sigma_rad_s"].as_f64().unwrap(),
    );
    assert!((sigma - 0.005).abs() < 0.0005, "the simulated noise: {p}");
    assert!(
        ((lo + hi) / 2.0 - mean).abs() < 1e-12,
        "about the mean: {p}"
    );
    // 60 an hour (one per 12,000 ticks) is a band of about 2.5 σ on this noise with
    // two samples outside to raise: each sample is out with probability ~1.3 %.
    assert!(
        (2.0 * sigma..3.5 * sigma).contains(&((hi - lo) / 2.0)),
        "{p}"
    );
    assert!(!p["measured"].as_array().unwrap().is_empty(), "{p}");
    let id = band["id"].as_u64().unwrap();
    let (status, applied) = d
        .send("POST", &format!("/api/calibrations/{id}/apply"), None)
        .await;
    assert_eq!(status, 200, "{applied}");
    let (_, residual) = d.send("GET", "/api/residual", None).await;
    assert_eq!(
        (residual["lower"].as_f64(), residual["upper"].as_f64()),
        (Some(lo), Some(hi))
    );

    let cusum =
        finished(json!({"runs": 1, "duration_s": 600, "far_per_h": 60.0, "detector": "cusum"}))
            .await;
    assert_eq!(cusum["state"], "finished", "{cusum}");
    let h = cusum["proposal"]["threshold_h"].as_f64().unwrap();
    assert!((3.0..12.0).contains(&h), "{cusum}");
    let id = cusum["id"].as_u64().unwrap();
    let (status, err) = d
        .send("POST", &format!("/api/calibrations/{id}/apply"), None)
        .await;
    assert_eq!(
        (status, err["error"].as_str()),
        (409, Some("not_live")),
        "{err}"
    );
    assert!(
        err["message"].as_str().unwrap().contains("threshold_h"),
        "{err}"
    );

    for (body, field) in [
        (json!({"far_per_h": 1.0, "margin": 0.2}), "far_per_h"),
        (json!({"far_per_h": 0.0}), "far_per_h"),
        (json!({"far_per_h": 1.0, "detector": "ramp"}), "detector"),
        (json!({"far_per_h": 1.0, "detector": "nosuch"}), "detector"),
        (json!({"detector": "band"}), "detector"),
    ] {
        let (status, err) = d
            .send("POST", "/api/calibrations", Some(body.clone()))
            .await;
        assert_eq!(
            (status, err["field"].as_str()),
            (422, Some(field)),
            "{body}: {err}"
        );
    }
    d.server.shutdown().await.unwrap();
}
