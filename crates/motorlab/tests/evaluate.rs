//! `motorlab evaluate` as a user runs it: a small seeded evaluation of the default
//! configuration (its ramp GLR and CUSUM beside the band) with a CUSUM given
//! `arl0_h` added, its JSON read back as a tool would, its SVG figures, and its
//! reproducibility.

mod util;

use serde_json::Value;
use util::{fails, ok_json, repo};

/// The default configuration (a ramp GLR "ramp", a CUSUM "cusum") with a third
/// detector calibrated from `arl0_h`, as a file.
fn config(dir: &std::path::Path) -> std::path::PathBuf {
    let base = std::fs::read_to_string(repo("config/default.toml")).unwrap();
    let path = dir.join("detectors.toml");
    std::fs::write(
        &path,
        format!(
            "{base}\n[[detectors]]\nkind = \"cusum\"\nname = \"arl\"\nsigma_rad_s = 0.005\narl0_h = 100.0\n"
        ),
    )
    .unwrap();
    path
}

fn evaluate(cfg: &std::path::Path, plot: Option<&std::path::Path>) -> Value {
    let cfg = cfg.to_str().unwrap().to_string();
    let mut args = vec![
        "evaluate", "--config", &cfg, "--runs", "2", "--hours", "0.05", "--seed", "7", "--json",
    ];
    let plot_dir;
    if let Some(p) = plot {
        plot_dir = p.to_str().unwrap().to_string();
        args.extend(["--plot", &plot_dir]);
    }
    ok_json(&args)
}

#[test]
fn an_evaluation_reports_every_detector_on_every_scenario_with_figures() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let plots = dir.path().join("plots");
    let v = evaluate(&cfg, Some(&plots));
    let names = ["band", "ramp", "cusum", "arl"];

    // The false-alarm side: every detector, its rate from the hours measured; the
    // CUSUM's threshold calibrated from its arl0_h.
    assert!(
        (v["hours"].as_f64().unwrap() - 0.05).abs() < 1e-6,
        "{}",
        v["hours"]
    );
    for n in names {
        let d = &v["detectors"][n];
        let per_h = d["false_alarms_per_h"].as_f64().unwrap();
        assert_eq!(
            per_h,
            d["false_alarms"].as_f64().unwrap() / v["hours"].as_f64().unwrap()
        );
    }
    // The plain CUSUM's threshold is what arl0_h = 100 calibrates to.
    assert_eq!(v["detectors"]["arl"]["calibration"]["arl0_h"], 100.0);
    let h = v["detectors"]["arl"]["calibration"]["threshold_h"]
        .as_f64()
        .unwrap();
    assert!((h - 12.5).abs() < 0.05, "{h}");
    assert!(v["detectors"]["cusum"]["calibration"].is_null());

    // The trade-off ladders: step 1.0 is the configured detector, so it counts what
    // the detector itself counted on the same residual.
    for n in names {
        let steps = v["tradeoff"][n].as_array().unwrap();
        let one = steps.iter().find(|s| s["factor"] == 1.0).unwrap();
        assert_eq!(
            one["false_alarms"], v["detectors"][n]["false_alarms"],
            "{n}"
        );
        // A lower threshold never raises less often.
        let counts: Vec<u64> = steps
            .iter()
            .map(|s| s["false_alarms"].as_u64().unwrap())
            .collect();
        assert!(counts.windows(2).all(|w| w[0] >= w[1]), "{n}: {counts:?}");
    }

    // The grid: 20 scenarios, every detector in each, 2 runs each.
    let scenarios = v["scenarios"].as_array().unwrap();
    assert_eq!(scenarios.len(), 20);
    for s in scenarios {
        assert_eq!(s["runs"], 2);
        for n in names {
            let d = &s["detectors"][n];
            let p = d["p_detect"].as_f64().unwrap();
            assert!((0.0..=1.0).contains(&p), "{s}");
            assert_eq!(d["detected"].as_u64().unwrap(), (p * 2.0).round() as u64);
        }
    }
    // The paper's incipient fault: the GLR sees it sooner than the band, in every run.
    let paper = scenarios
        .iter()
        .find(|s| s["kind"] == "incipient" && s["target"] == "sensor" && s["size"] == 0.12)
        .unwrap();
    let median = |n: &str| paper["detectors"][n]["delay_median_s"].as_f64().unwrap();
    assert!(median("ramp") < median("band"), "{paper}");
    assert!(median("ramp") <= 0.25, "{paper}");

    // The diagnosis: the confusion counts add up to the alarms diagnosed, and on
    // this grid most kinds come out right.
    for n in names {
        let d = &v["diagnosis"][n];
        let kinds: u64 = d["kind_confusion"]["counts"]
            .as_array()
            .unwrap()
            .iter()
            .flat_map(|r| r.as_array().unwrap().iter().map(|c| c.as_u64().unwrap()))
            .sum();
        assert_eq!(kinds, d["alarms"].as_u64().unwrap(), "{n}");
        assert!(d["kind_right_pct"].as_f64().unwrap() >= 80.0, "{n}: {d}");
    }

    // The figures: SVG files with a line per detector.
    for f in ["tradeoff.svg", "delay_vs_size.svg", "confusion_ramp.svg"] {
        let svg = std::fs::read_to_string(plots.join(f)).unwrap();
        assert!(svg.starts_with("<svg") && svg.ends_with("</svg>\n"), "{f}");
        assert!(svg.contains("<polyline") || svg.contains("<rect"), "{f}");
    }
    let tradeoff = std::fs::read_to_string(plots.join("tradeoff.svg")).unwrap();
    assert_eq!(
        tradeoff.matches("<polyline").count(),
        4,
        "a line per detector"
    );
}

// The same seed gives the same evaluation, whatever the cores did in between.
#[test]
fn an_evaluation_is_reproducible_from_its_seed() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(dir.path());
    let strip = |mut v: Value| {
        v["elapsed_s"] = Value::Null;
        v
    };
    assert_eq!(strip(evaluate(&cfg, None)), strip(evaluate(&cfg, None)));
}

#[test]
fn bad_evaluation_arguments_get_one_clear_error() {
    let cfg = repo("config/default.toml");
    let cfg = cfg.to_str().unwrap();
    let err = fails(&["evaluate", "--config", cfg, "--runs", "0"]);
    assert!(err.contains("--runs 0"), "{err}");
    let err = fails(&["evaluate", "--config", cfg, "--hours=-1"]);
    assert!(err.contains("--hours -1"), "{err}");
    let hw = repo("config/pci6229.toml");
    let err = fails(&["evaluate", "--config", hw.to_str().unwrap()]);
    assert!(err.contains("simulated card"), "{err}");
}
