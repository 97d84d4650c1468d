#!/usr/bin/env bash
# The daemon under WebSocket load, on this machine, with the simulated card:
#   1. idle RSS after start-up;
#   2. N clients (default 200) on the 200 Hz stream for S seconds (default 30):
#      sample-to-client latency, lost samples, daemon CPU and RSS (motorlab-wsload),
#      then the loop's overruns and drops from /api/status.
# Usage: crates/motorlab/bench/ws_load.sh [CLIENTS] [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/../../.."
clients="${1:-200}"
secs="${2:-30}"
cargo build --release -q -p motorlab -p motorlab-wsload
data="$(mktemp -d)"
out="$(mktemp)"
target/release/motorlab run --config config/default.toml --listen 127.0.0.1:0 \
    --storage "$data" > "$out" 2>/dev/null &
pid=$!
trap 'kill -TERM $pid 2>/dev/null; wait $pid 2>/dev/null; rm -rf "$data" "$out"' EXIT
for _ in $(seq 100); do grep -q listening "$out" && break; sleep 0.1; done
base="$(sed -n 's/^motorlab: listening on //p' "$out")"
sleep 2
echo "== idle: daemon RSS $(awk '/VmRSS/ {printf "%.1f MiB", $2/1024}' /proc/$pid/status)"
echo "== ${clients} clients for ${secs} s"
target/release/motorlab-wsload --url "${base/http/ws}/ws" --clients "$clients" \
    --seconds "$secs" --pid "$pid"
echo "== loop after the run"
curl -s "$base/api/status" | python3 -c '
import json, sys
l = json.load(sys.stdin)["loop"]
print("overruns {overruns}, missed periods {missed_periods}, sample drops {sample_drops}, "
      "wake-up latency p99 {latency_p99_us} us, max {latency_max_us} us".format(**l))'
