#!/usr/bin/env python3
"""Offline replay (Rust) side by side with scipy.signal.lfilter on one record.

Usage, from the repository root:

    python3 crates/motorlab/bench/replay_vs_lfilter.py [--config config/paper.toml]
                                       [--samples 1000000] [--repeat 20]

What it does, in one run:

1. builds the release binaries: `motorlab` and the example
   `motorlab-fdd/examples/replay_timing`;
2. simulates one run of `--samples` ticks (duration = samples * period_s, 5000 s
   for 1e6 ticks at 5 ms) with `motorlab simulate --schedule ... --csv ...`, with one
   abrupt sensor fault of 0.5 rad/s for 10 s half-way, so the alarm path is exercised;
   the CSV's `y` (the measurement the observer saw) and `u_v` (the voltage, equal to
   the commanded one: there is no actuator fault) form the record;
3. `motorlab model --json` gives the design (Ad, Bd, C, L);
4. the Rust side: `Detector::replay` over the whole record (the full tick: fault
   injection, observer, residual, alarm), best of `--repeat`;
5. the scipy side: the same observer residual as linear filters. With
   F = Ad - L C the estimate is x[k+1] = F x[k] + [L Bd] [y[k]; u[k]], so
   r = y - C (zI - F)^-1 (L y + Bd u) = y - H_y(z) y - H_u(z) u, with H_y, H_u from
   scipy.signal.ss2tf; timed best of `--repeat` with time.perf_counter as
   (a) a single lfilter call on y and (b) the whole residual (two lfilters, two
   subtractions). The scipy side has no alarm logic, which only favours it;
6. checks that both sides computed the same residual (max |r_rust - r_scipy|;
   exits 1 if it exceeds 1e-6), reports whether the replay reproduced the residual
   `simulate` wrote bit for bit (informational), and prints the table and ratios.

Target (the issue): replay at least 2x faster than a single lfilter call. This is a
benchmark, not a test: it prints whether the target was met and exits 0 either way
(only a numeric mismatch, or a failing build or command, exits non-zero).

Notes: OPENBLAS_* / OMP_* / MKL_* environment variables do not matter here:
lfilter is a plain single-threaded C loop, no BLAS. The script runs on whatever
machine it is started on; on a shared machine the figures move from run to run
(best-of-N is reported to damp that), so compare ratios from one run, not absolute
nanoseconds across runs.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import scipy
import scipy.signal

ROOT = Path(__file__).resolve().parents[3]
TOLERANCE = 1e-6
TARGET_RATIO = 2.0


def run(cmd: list[str], **kw) -> subprocess.CompletedProcess:
    """Runs a command from the repository root; exits with its output on failure."""
    print("+ " + " ".join(str(c) for c in cmd), file=sys.stderr, flush=True)
    p = subprocess.run(cmd, cwd=ROOT, text=True, capture_output=True, **kw)
    if p.returncode != 0:
        sys.stderr.write(p.stdout)
        sys.stderr.write(p.stderr)
        sys.exit(f"command failed with exit code {p.returncode}: {' '.join(map(str, cmd))}")
    return p


def target_dir() -> Path:
    meta = json.loads(run(["cargo", "metadata", "--format-version", "1", "--no-deps"]).stdout)
    return Path(meta["target_directory"])


def best_of(repeat: int, fn) -> tuple[float, float, object]:
    """(best, median) wall time in seconds of `fn()` over `repeat` calls, and its last result."""
    times = []
    result = None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), float(np.median(times)), result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--config", default="config/paper.toml")
    ap.add_argument("--samples", type=int, default=1_000_000)
    ap.add_argument("--repeat", type=int, default=20)
    args = ap.parse_args()
    if args.samples < 1 or args.repeat < 1:
        sys.exit("--samples and --repeat must be at least 1")
    config = str(Path(args.config).resolve())

    run(["cargo", "build", "--release", "-p", "motorlab"])
    run(["cargo", "build", "--release", "-p", "motorlab-fdd", "--example", "replay_timing"])
    tdir = target_dir()
    motorlab = tdir / "release" / "motorlab"
    replay_timing = tdir / "release" / "examples" / "replay_timing"

    with tempfile.TemporaryDirectory(prefix="replay_vs_lfilter.") as tmp:
        tmp = Path(tmp)
        design_path = tmp / "design.json"
        design_path.write_text(run([str(motorlab), "model", "--config", config, "--json"]).stdout)
        design = json.loads(design_path.read_text())
        period_s = design["period_s"]

        duration_s = args.samples * period_s
        schedule = {
            "duration_s": duration_s,
            "faults": [
                {
                    "kind": "abrupt",
                    "target": "sensor",
                    "start_s": duration_s / 2,
                    "end_s": duration_s / 2 + 10.0,
                    "magnitude": 0.5,
                }
            ],
        }
        schedule_path = tmp / "schedule.json"
        schedule_path.write_text(json.dumps(schedule))
        csv_path = tmp / "rec.csv"
        t0 = time.perf_counter()
        sim = json.loads(
            run(
                [str(motorlab), "simulate", "--config", config, "--schedule", str(schedule_path),
                 "--csv", str(csv_path), "--json"]
            ).stdout
        )
        sim_s = time.perf_counter() - t0
        print(f"simulated {sim['ticks']} ticks in {sim_s:.1f} s", file=sys.stderr)

        # Columns t_s,u_v,y,y_hat,r,alarm. Rust prints f64 with `{}` (shortest
        # round-trip), so the values read back are bit-exact.
        rec = np.loadtxt(csv_path, delimiter=",", skiprows=1, usecols=(1, 2, 4), dtype=np.float64)
        if rec.ndim == 1:
            rec = rec.reshape(1, -1)
        if rec.shape[0] != args.samples:
            sys.exit(f"record has {rec.shape[0]} rows, expected {args.samples}")
        u = np.ascontiguousarray(rec[:, 0])
        y = np.ascontiguousarray(rec[:, 1])
        r_sim = rec[:, 2]
        record_path = tmp / "record.bin"
        with open(record_path, "wb") as f:
            f.write(y.astype("<f8").tobytes())
            f.write(u.astype("<f8").tobytes())

        # --- Rust: Detector::replay ---
        residual_path = tmp / "residual.bin"
        rust = json.loads(
            run(
                [str(replay_timing), "--design", str(design_path), "--record", str(record_path),
                 "--out", str(residual_path), "--repeat", str(args.repeat)]
            ).stdout
        )
        r_rust = np.fromfile(residual_path, dtype="<f8")
        if rust["samples"] != args.samples or r_rust.shape[0] != args.samples:
            sys.exit(f"replay_timing saw {rust['samples']} samples, wrote {r_rust.shape[0]}")

    # --- scipy: the same residual as linear filters ---
    Ad = np.array(design["Ad"], dtype=float)
    Bd = np.array(design["Bd"], dtype=float)
    C = np.array(design["C"], dtype=float)
    L = np.array(design["L"], dtype=float)
    F = Ad - L @ C
    B_in = np.hstack([L, Bd])  # inputs [y, u]
    D = np.zeros((1, 2))
    b_y, a = scipy.signal.ss2tf(F, B_in, C, D, input=0)
    b_u, a_u = scipy.signal.ss2tf(F, B_in, C, D, input=1)
    b_y, b_u = b_y[0], b_u[0]
    assert np.allclose(a, a_u)

    def lfilter_single():
        return scipy.signal.lfilter(b_y, a, y)

    def full_residual():
        return y - scipy.signal.lfilter(b_y, a, y) - scipy.signal.lfilter(b_u, a, u)

    full_residual()  # warm-up (imports, page faults)
    single_best, single_med, _ = best_of(args.repeat, lfilter_single)
    full_best, full_med, r_scipy = best_of(args.repeat, full_residual)

    diff = float(np.max(np.abs(r_scipy - r_rust)))
    scale = float(np.max(np.abs(r_rust)))
    sim_diff = float(np.max(np.abs(r_sim - r_rust)))
    sim_differing = int(np.count_nonzero(r_sim != r_rust))

    n = args.samples
    ns = lambda s: s / n * 1e9  # noqa: E731
    rust_ns = rust["ns_per_sample"]
    rust_med_ns = ns(rust["median_s"])
    ratio_single = ns(single_best) / rust_ns
    ratio_full = ns(full_best) / rust_ns

    rustc = subprocess.run(["rustc", "-V"], capture_output=True, text=True).stdout.strip()
    print()
    print(f"replay vs scipy.signal.lfilter: {n:,} samples, best of {args.repeat} "
          f"({Path(args.config)}, one abrupt sensor fault half-way)")
    w = 50
    print(f"{'':{w}}{'best ns/sample':>16}{'median ns/sample':>18}")
    print(f"{'Rust Detector::replay (observer+residual+alarm)':{w}}"
          f"{rust_ns:>16.2f}{rust_med_ns:>18.2f}")
    print(f"{'scipy lfilter, single call on y':{w}}{ns(single_best):>16.2f}{ns(single_med):>18.2f}")
    print(f"{'scipy full residual (2 lfilter + 2 subtractions)':{w}}"
          f"{ns(full_best):>16.2f}{ns(full_med):>18.2f}")
    print(f"lfilter / replay       = {ratio_single:.2f}×")
    print(f"full residual / replay = {ratio_full:.2f}×")
    print(f"max |r_rust - r_scipy| = {diff:.3e}  (max |r| = {scale:.3f}; tolerance {TOLERANCE:g})")
    print(f"replay vs simulate's own r column: {sim_differing} ticks differ "
          f"(max {sim_diff:.3e}; 0 = bit for bit)")
    print(f"alarmed ticks (Rust, band [-0.15, -0.06]): {rust['alarms']}")
    met = ratio_single >= TARGET_RATIO
    print(f"target (replay ≥ {TARGET_RATIO:g}× faster than one lfilter call): "
          f"{'MET' if met else 'NOT met'} ({ratio_single:.2f}×)")
    print(f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
          f"{rustc}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} CPUs, {platform.system()} "
          f"{platform.release()} — shared machine: figures vary between runs; "
          f"compare the ratios within one run")

    if not diff <= TOLERANCE:
        print(f"MISMATCH: the Rust and scipy residuals differ by {diff:.3e} > {TOLERANCE:g}; "
              "they are not computing the same thing", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
