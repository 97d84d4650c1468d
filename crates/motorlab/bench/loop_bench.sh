#!/usr/bin/env bash
# The real-time loop's timing on this machine, with the simulated card:
#   1. 5 ms (the paper's 200 Hz) for 60 s, normal scheduler (config/default.toml);
#   2. the same with SCHED_FIFO 80 and mlockall, the peer in the same run;
#   3. 100 µs (10 kHz) for 60 s, normal scheduler: the overrun rate (the deadman is
#      lifted: at 10 kHz its default 20 periods is a 2 ms stall, which this shared
#      machine has).
# Usage: crates/motorlab/bench/loop_bench.sh [SECONDS]   (default 60). Prints each run's report.
set -euo pipefail
cd "$(dirname "$0")/../../.."
secs="${1:-60}"
cargo build --release -q -p motorlab
bin=target/release/motorlab
rt_config="$(mktemp --suffix=.toml)"
trap 'rm -f "$rt_config"' EXIT
sed 's/^\[loop\]$/[loop]\npriority = 80\nlock_memory = true/' config/default.toml > "$rt_config"

echo "== 5 ms, ${secs} s, normal scheduler"
"$bin" loop-bench --config config/default.toml --seconds "$secs"
echo
echo "== 5 ms, ${secs} s, SCHED_FIFO 80 + mlockall (refused without CAP_SYS_NICE: reported)"
"$bin" loop-bench --config "$rt_config" --seconds "$secs"
echo
echo "== 100 µs (10 kHz), ${secs} s, normal scheduler"
"$bin" loop-bench --config config/default.toml --seconds "$secs" --period-s 0.0001 \
    --deadman-misses 1000000000
