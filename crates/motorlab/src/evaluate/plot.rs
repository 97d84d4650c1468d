//! `--plot DIR`: the evaluation as SVG figures a person would rather look at than
//! read — delay against fault size per detector, delay against false alarms per
//! hour (the trade-off), and each detector's confusion matrices.
//!
//! Key decision: **plain SVG written here**, from the report's JSON and nothing
//! else: a few polylines, rectangles and labels. A plotting crate (plotters) would
//! bring a font stack to measure its text (font-kit and the system's fontconfig,
//! or a bundled font), which a lab PC and CI need not have for charts that only
//! place text at fixed points; the browser that opens the file renders the text.

use std::fmt::Write as _;
use std::path::Path;

use anyhow::{Context, Result};
use serde_json::Value;

const W: f64 = 640.0;
const H: f64 = 420.0;
const COLOURS: [&str; 6] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b",
];

/// An SVG document under construction.
struct Svg(String);

impl Svg {
    fn new(w: f64, h: f64) -> Svg {
        let mut s = String::new();
        let _ = write!(
            s,
            r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}" font-family="sans-serif" font-size="12"><rect width="{w}" height="{h}" fill="white"/>"#
        );
        Svg(s)
    }
    fn text(&mut self, x: f64, y: f64, anchor: &str, s: &str) {
        let _ = write!(
            self.0,
            r#"<text x="{x:.1}" y="{y:.1}" text-anchor="{anchor}">{}</text>"#,
            escape(s)
        );
    }
    fn line(&mut self, x1: f64, y1: f64, x2: f64, y2: f64, stroke: &str) {
        let _ = write!(
            self.0,
            r#"<line x1="{x1:.1}" y1="{y1:.1}" x2="{x2:.1}" y2="{y2:.1}" stroke="{stroke}"/>"#
        );
    }
    fn polyline(&mut self, points: &[(f64, f64)], colour: &str) {
        let p: Vec<String> = points
            .iter()
            .map(|(x, y)| format!("{x:.1},{y:.1}"))
            .collect();
        let _ = write!(
            self.0,
            r#"<polyline points="{}" fill="none" stroke="{colour}" stroke-width="2"/>"#,
            p.join(" ")
        );
        for (x, y) in points {
            let _ = write!(
                self.0,
                r#"<circle cx="{x:.1}" cy="{y:.1}" r="3" fill="{colour}"/>"#
            );
        }
    }
    fn rect(&mut self, x: f64, y: f64, w: f64, h: f64, fill: &str) {
        let _ = write!(
            self.0,
            r#"<rect x="{x:.1}" y="{y:.1}" width="{w:.1}" height="{h:.1}" fill="{fill}" stroke="gray"/>"#
        );
    }
    fn finish(mut self) -> String {
        self.0.push_str("</svg>\n");
        self.0
    }
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
}

/// A chart area: data ranges mapped into a rectangle, with axes and a legend.
struct Axes {
    x0: f64,
    y0: f64,
    w: f64,
    h: f64,
    xr: (f64, f64),
    yr: (f64, f64),
    log_x: bool,
}

impl Axes {
    fn px(&self, x: f64) -> f64 {
        let (a, b, v) = if self.log_x {
            (self.xr.0.log10(), self.xr.1.log10(), x.log10())
        } else {
            (self.xr.0, self.xr.1, x)
        };
        self.x0 + (v - a) / (b - a).max(1e-12) * self.w
    }
    fn py(&self, y: f64) -> f64 {
        self.y0 + self.h - (y - self.yr.0) / (self.yr.1 - self.yr.0).max(1e-12) * self.h
    }
    fn draw(&self, svg: &mut Svg, title: &str, x_label: &str, y_label: &str) {
        svg.text(self.x0 + self.w / 2.0, self.y0 - 8.0, "middle", title);
        svg.line(
            self.x0,
            self.y0 + self.h,
            self.x0 + self.w,
            self.y0 + self.h,
            "#333",
        );
        svg.line(self.x0, self.y0, self.x0, self.y0 + self.h, "#333");
        for i in 0..=4 {
            let f = i as f64 / 4.0;
            let y = self.yr.0 + f * (self.yr.1 - self.yr.0);
            let py = self.py(y);
            svg.line(self.x0 - 4.0, py, self.x0, py, "#333");
            svg.text(self.x0 - 6.0, py + 4.0, "end", &format!("{y:.3}"));
            let x = if self.log_x {
                10f64.powf(self.xr.0.log10() + f * (self.xr.1.log10() - self.xr.0.log10()))
            } else {
                self.xr.0 + f * (self.xr.1 - self.xr.0)
            };
            let px = self.px(x);
            svg.line(px, self.y0 + self.h, px, self.y0 + self.h + 4.0, "#333");
            svg.text(px, self.y0 + self.h + 16.0, "middle", &format!("{x:.3}"));
        }
        svg.text(
            self.x0 + self.w / 2.0,
            self.y0 + self.h + 32.0,
            "middle",
            x_label,
        );
        let _ = write!(
            svg.0,
            r#"<text transform="translate({:.1},{:.1}) rotate(-90)" text-anchor="middle">{}</text>"#,
            self.x0 - 44.0,
            self.y0 + self.h / 2.0,
            escape(y_label)
        );
    }
}

fn legend(svg: &mut Svg, x: f64, y: f64, names: &[String]) {
    for (i, n) in names.iter().enumerate() {
        let yy = y + 16.0 * i as f64;
        svg.line(x, yy - 4.0, x + 18.0, yy - 4.0, COLOURS[i % COLOURS.len()]);
        svg.text(x + 22.0, yy, "start", n);
    }
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if lo.is_finite() && hi > lo {
        (lo, hi)
    } else if lo.is_finite() {
        (lo - 0.5, lo + 0.5)
    } else {
        (0.0, 1.0)
    }
}

/// Delay against false alarms per hour, one line per detector (its threshold
/// ladder); a rate of 0 is drawn at half a false alarm in the measured hours.
pub fn tradeoff(report: &Value) -> String {
    let hours = report["hours"].as_f64().unwrap_or(1.0).max(1e-9);
    let floor = 0.5 / hours;
    let mut lines: Vec<(String, Vec<(f64, f64)>)> = Vec::new();
    if let Some(t) = report["tradeoff"].as_object() {
        for (name, steps) in t {
            let pts: Vec<(f64, f64)> = steps
                .as_array()
                .into_iter()
                .flatten()
                .filter_map(|s| {
                    let far = s["false_alarms_per_h"].as_f64()?.max(floor);
                    Some((far, s["delay_median_s"].as_f64()?))
                })
                .collect();
            lines.push((name.clone(), pts));
        }
    }
    let all = || lines.iter().flat_map(|(_, p)| p.iter().copied());
    let (x_lo, x_hi) = range(all().map(|p| p.0));
    let (_, y_hi) = range(all().map(|p| p.1));
    let axes = Axes {
        x0: 70.0,
        y0: 40.0,
        w: W - 200.0,
        h: H - 110.0,
        xr: (x_lo.min(floor), x_hi.max(floor * 10.0)),
        yr: (0.0, y_hi * 1.1),
        log_x: true,
    };
    let mut svg = Svg::new(W, H);
    axes.draw(
        &mut svg,
        "Delay on the paper's incipient fault against false alarms",
        &format!("false alarms per hour (log; 0 drawn at {floor:.3})"),
        "median delay (s)",
    );
    for (i, (_, pts)) in lines.iter().enumerate() {
        let p: Vec<(f64, f64)> = pts.iter().map(|&(x, y)| (axes.px(x), axes.py(y))).collect();
        svg.polyline(&p, COLOURS[i % COLOURS.len()]);
    }
    let names: Vec<String> = lines.iter().map(|(n, _)| n.clone()).collect();
    legend(&mut svg, W - 120.0, 60.0, &names);
    svg.finish()
}

/// Delay against fault size, a panel per fault kind and target, one line per
/// detector.
pub fn delay_vs_size(report: &Value) -> String {
    let scenarios = report["scenarios"].as_array().cloned().unwrap_or_default();
    let mut panels: Vec<(String, Vec<&Value>)> = Vec::new();
    for s in &scenarios {
        if s["kind"] == "disconnect" {
            continue;
        }
        let key = format!(
            "{} {}",
            s["kind"].as_str().unwrap_or(""),
            s["target"].as_str().unwrap_or("")
        );
        match panels.iter_mut().find(|(k, _)| *k == key) {
            Some((_, v)) => v.push(s),
            None => panels.push((key, vec![s])),
        }
    }
    let names: Vec<String> = scenarios
        .first()
        .and_then(|s| s["detectors"].as_object())
        .map(|d| d.keys().cloned().collect())
        .unwrap_or_default();
    let (cols, pw, ph) = (3, 300.0, 240.0);
    let rows = panels.len().div_ceil(cols).max(1);
    let mut svg = Svg::new(cols as f64 * pw + 140.0, rows as f64 * ph + 20.0);
    for (i, (title, cells)) in panels.iter().enumerate() {
        let (c, r) = ((i % cols) as f64, (i / cols) as f64);
        let mut cells = cells.clone();
        cells.sort_by(|a, b| {
            a["size"]
                .as_f64()
                .unwrap_or(0.0)
                .abs()
                .total_cmp(&b["size"].as_f64().unwrap_or(0.0).abs())
        });
        let unit = if title.contains("sensor") {
            "rad/s"
        } else {
            "V"
        };
        let per_s = if title.starts_with("incipient") {
            " per s"
        } else {
            ""
        };
        let point = |s: &Value, n: &str| {
            Some((
                s["size"].as_f64()?.abs(),
                s["detectors"][n]["delay_median_s"].as_f64()?,
            ))
        };
        let (x_lo, x_hi) = range(
            cells
                .iter()
                .filter_map(|s| s["size"].as_f64())
                .map(f64::abs),
        );
        let (_, y_hi) = range(
            cells
                .iter()
                .flat_map(|s| names.iter().filter_map(|n| point(s, n)))
                .map(|p| p.1),
        );
        let axes = Axes {
            x0: c * pw + 60.0,
            y0: r * ph + 30.0,
            w: pw - 80.0,
            h: ph - 80.0,
            xr: (x_lo, x_hi),
            yr: (0.0, (y_hi * 1.1).max(0.01)),
            log_x: false,
        };
        axes.draw(
            &mut svg,
            title,
            &format!("|size| ({unit}{per_s})"),
            "median delay (s)",
        );
        for (k, n) in names.iter().enumerate() {
            let p: Vec<(f64, f64)> = cells
                .iter()
                .filter_map(|s| point(s, n))
                .map(|(x, y)| (axes.px(x), axes.py(y)))
                .collect();
            svg.polyline(&p, COLOURS[k % COLOURS.len()]);
        }
    }
    legend(&mut svg, cols as f64 * pw + 10.0, 40.0, &names);
    svg.finish()
}

/// One detector's confusion matrices: true kind against diagnosed kind, true
/// target against diagnosed target, counts in each cell.
pub fn confusion(name: &str, d: &Value) -> String {
    let mut svg = Svg::new(W, 590.0);
    svg.text(
        W / 2.0,
        24.0,
        "middle",
        &format!("Diagnosis of {name}'s alarms over the grid"),
    );
    let mut draw = |m: &Value, x0: f64, y0: f64, cell: f64| {
        let trues: Vec<&str> = m["true"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
            .collect();
        let diags: Vec<&str> = m["diagnosed"]
            .as_array()
            .into_iter()
            .flatten()
            .filter_map(Value::as_str)
            .collect();
        let counts = m["counts"].as_array().cloned().unwrap_or_default();
        for (i, t) in trues.iter().enumerate() {
            let row: Vec<u64> = counts
                .get(i)
                .and_then(Value::as_array)
                .into_iter()
                .flatten()
                .filter_map(Value::as_u64)
                .collect();
            let total: u64 = row.iter().sum::<u64>().max(1);
            svg.text(x0 - 6.0, y0 + cell * (i as f64 + 0.6), "end", t);
            for (j, n) in row.iter().enumerate() {
                let share = *n as f64 / total as f64;
                let shade = (255.0 - 200.0 * share) as u8;
                let fill = format!("rgb({shade},{shade},255)");
                let (x, y) = (x0 + cell * j as f64, y0 + cell * i as f64);
                svg.rect(x, y, cell, cell, &fill);
                svg.text(x + cell / 2.0, y + cell * 0.6, "middle", &n.to_string());
            }
        }
        for (j, dname) in diags.iter().enumerate() {
            svg.text(x0 + cell * (j as f64 + 0.5), y0 - 6.0, "middle", dname);
        }
    };
    draw(&d["kind_confusion"], 130.0, 70.0, 76.0);
    draw(&d["target_confusion"], 130.0, 430.0, 70.0);
    svg.text(
        10.0,
        40.0,
        "start",
        "true kind \u{2193}, diagnosed \u{2192}",
    );
    svg.text(
        10.0,
        400.0,
        "start",
        "true target \u{2193}, diagnosed \u{2192}",
    );
    svg.finish()
}

/// Writes every figure into `dir` (created if missing).
pub fn write_all(report: &Value, dir: &Path) -> Result<()> {
    std::fs::create_dir_all(dir)
        .with_context(|| format!("{}: cannot create the plot directory", dir.display()))?;
    let mut files = vec![
        ("tradeoff.svg".to_string(), tradeoff(report)),
        ("delay_vs_size.svg".to_string(), delay_vs_size(report)),
    ];
    if let Some(ds) = report["diagnosis"].as_object() {
        for (name, d) in ds {
            files.push((format!("confusion_{name}.svg"), confusion(name, d)));
        }
    }
    for (file, svg) in files {
        let path = dir.join(file);
        std::fs::write(&path, svg).with_context(|| format!("{}: cannot write", path.display()))?;
    }
    Ok(())
}
