#!/usr/bin/env bash
# Lab-view viewers on the bus, on this machine, with the simulated card: a
# nats-server (JetStream, a WebSocket listener, loopback ports, in a temporary
# directory) and the daemon publishing to it (`[nats]` appended to
# config/default.toml, paced at 200 Hz, the shipped default) running the paper's
# intermittent scenario back to back through both phases (the same work in each:
# samples, status, alarms and experiment events on the bus), then
#   1. 0 viewers for S seconds (default 30): the daemon's and nats-server's CPU and
#      RSS (motorlab-wsload --clients 0 only samples them);
#   2. N viewers (default 500) for S seconds: each a NATS client over nats-server's
#      WebSocket, subscribed to motorlab.>, as a lab view's browser tab is; the same
#      figures, and what the viewers received;
#   then a summary: the daemon's CPU and RSS with 0 and with N viewers and their
#   ratio (the viewers are nats-server's clients, never the daemon's), nats-server's,
#   and the viewers' message counts.
# Usage: crates/motorlab/bench/bus_viewers.sh [VIEWERS] [SECONDS]
set -euo pipefail
cd "$(dirname "$0")/../../.."
viewers="${1:-500}"
secs="${2:-30}"
cargo build --release -q -p motorlab -p motorlab-wsload
nats_server="$(command -v nats-server || echo /usr/sbin/nats-server)"
[ -x "$nats_server" ] || { echo "nats-server not found: run cargo xtask setup" >&2; exit 1; }

# One socket per viewer, plus the tool's own.
need=$((viewers + 128))
if [ "$(ulimit -n)" != unlimited ] && [ "$(ulimit -n)" -lt "$need" ]; then
    ulimit -n "$need" 2>/dev/null || ulimit -n "$(ulimit -Hn)"
fi

tmp="$(mktemp -d)"
daemon_pid=""
nats_pid=""
# Each step whatever the one before did (an exit status of a stopped process is
# no reason to leave the others running or the directory behind).
cleanup() {
    set +e
    for pid in $daemon_pid $nats_pid; do
        kill -TERM "$pid" 2>/dev/null && wait "$pid" 2>/dev/null
    done
    rm -rf "$tmp"
}
trap cleanup EXIT

# Three loopback ports the kernel just gave out free (a race with another process
# taking one meanwhile is possible: nats-server then fails to start, said below).
read -r client_port http_port ws_port < <(python3 -c '
import socket
s = [socket.socket() for _ in range(3)]
for x in s: x.bind(("127.0.0.1", 0))
print(*(x.getsockname()[1] for x in s))')
cat > "$tmp/nats-server.conf" <<EOF
host: 127.0.0.1
port: $client_port
http: "127.0.0.1:$http_port"
jetstream {
  store_dir: "$tmp/js"
}
websocket {
  host: 127.0.0.1
  port: $ws_port
  no_tls: true
}
EOF
"$nats_server" -c "$tmp/nats-server.conf" > "$tmp/nats-server.log" 2>&1 &
nats_pid=$!
# Ready when the monitoring port says so (at most 20 s).
for _ in $(seq 200); do
    curl -sf "http://127.0.0.1:$http_port/healthz" > /dev/null && break
    kill -0 "$nats_pid" 2>/dev/null || { cat "$tmp/nats-server.log" >&2; exit 1; }
    sleep 0.1
done
curl -sf "http://127.0.0.1:$http_port/healthz" > /dev/null \
    || { echo "nats-server not ready:" >&2; cat "$tmp/nats-server.log" >&2; exit 1; }

{ cat config/default.toml; printf '\n[nats]\nurl = "nats://127.0.0.1:%s"\nbench = "bench-1"\n' "$client_port"; } \
    > "$tmp/motorlab.toml"
mkdir "$tmp/data"
target/release/motorlab run --config "$tmp/motorlab.toml" --listen 127.0.0.1:0 \
    --storage "$tmp/data" > "$tmp/motorlab.out" 2> "$tmp/motorlab.err" &
daemon_pid=$!
for _ in $(seq 100); do grep -q listening "$tmp/motorlab.out" && break; sleep 0.1; done
base="$(sed -n 's/^motorlab: listening on //p' "$tmp/motorlab.out")"
[ -n "$base" ] || { echo "the daemon did not start:" >&2; cat "$tmp/motorlab.err" >&2; exit 1; }
# Measured once the bus is connected and the stream ready (at most 20 s).
bus_state() {
    curl -s "$base/api/status" | python3 -c '
import json, sys
b = json.load(sys.stdin).get("bus") or {}
print("ready" if b.get("state") == "connected" and b.get("stream_ready") else b.get("state"))'
}
for _ in $(seq 200); do [ "$(bus_state)" = ready ] && break; sleep 0.1; done
[ "$(bus_state)" = ready ] || { echo "the bus did not connect:" >&2; tail "$tmp/motorlab.err" >&2; exit 1; }

# Intermittent runs (10 s each) to cover both phases, queued now: the daemon
# starts each as the one before ends.
python3 - "$base" "$secs" <<'PY'
import json, math, sys, urllib.request
base, secs = sys.argv[1], float(sys.argv[2])
scenarios = json.load(urllib.request.urlopen(base + "/api/scenarios", timeout=10))
schedule = next(s["schedule"] for s in scenarios if s["name"] == "intermittent")
body = json.dumps({"duration_s": schedule["duration_s"], "faults": schedule["faults"]}).encode()
for _ in range(math.ceil(2 * secs / schedule["duration_s"]) + 1):
    request = urllib.request.Request(base + "/api/experiments", data=body,
                                     headers={"content-type": "application/json"})
    urllib.request.urlopen(request, timeout=10).read()
PY

ws_url="ws://127.0.0.1:$ws_port"
load() {
    target/release/motorlab-wsload --nats-ws "$ws_url" --subject 'motorlab.>' \
        --clients "$1" --seconds "$secs" --pid "$daemon_pid" --also-pid "$nats_pid" "${@:2}"
}
echo "== 0 viewers for ${secs} s (daemon pid $daemon_pid, nats-server pid $nats_pid)"
load 0 --json > "$tmp/zero.json"
echo "== ${viewers} viewers for ${secs} s on $ws_url"
load "$viewers" --json > "$tmp/many.json"
python3 - "$tmp/zero.json" "$tmp/many.json" "$daemon_pid" "$nats_pid" <<'EOF'
import json, sys
zero, many = (json.load(open(p)) for p in sys.argv[1:3])
daemon, nats = (int(p) for p in sys.argv[3:5])

def proc(report, pid):
    return next(p for p in report["processes"] if p["pid"] == pid)

def line(name, pid):
    a, b = proc(zero, pid), proc(many, pid)
    cpu0, cpu1 = a["cpu_percent_avg"], b["cpu_percent_avg"]
    rss0, rss1 = a["rss_peak_mib"], b["rss_peak_mib"]
    ratio = lambda x, y: "%.2fx" % (y / x) if x else "-"
    print("%-11s CPU %5.1f %% -> %5.1f %% of one core (%s); RSS peak %6.1f -> %6.1f MiB (%s)"
          % (name, cpu0, cpu1, ratio(cpu0, cpu1), rss0, rss1, ratio(rss0, rss1)))

n = many["clients"]
print("== summary: 0 -> %d viewers, %s s each" % (n, many["seconds"]))
line("daemon", daemon)
line("nats-server", nats)
c, m = many["connect"], many["messages"]
k = m["by_kind"]
print("viewers     %d connected, %d subscribed, %d failed, %d disconnected, %d got -ERR"
      % (c["connected"], many["subscribed"], c["failed"], many["disconnects"]["disconnected"],
         many["server_errors"]["clients"]))
print("messages    per viewer min %s / mean %.1f / max %s (%.2f msg/s); %d in all: %d samples, "
      "%d status, %d alarm, %d experiment; %.1f MB on the wire"
      % (m["per_client_min"], m["per_client_mean"] or 0, m["per_client_max"], m["rate_hz_mean"] or 0,
         m["total"], k["samples"], k["status"], k["alarm"], k["experiment"],
         many["bytes"]["wire_total"] / 1e6))
lat = many["samples_latency_ms"]
if lat:
    print("latency     samples messages at the viewers: p50 %.2f ms, p99 %.2f ms, max %.2f ms"
          % (lat["p50"], lat["p99"], lat["max"]))
EOF
echo "== the daemon after the run"
curl -s "$base/api/status" | python3 -c '
import json, sys
s = json.load(sys.stdin)
print("bus: {state}, samples sent {samples_sent}, dropped {samples_dropped}, status sent {status_sent}, "
      "events acked {events_acked}, pending {pending_events}".format(**s["bus"]))
print("loop: overruns {overruns}, missed periods {missed_periods}, sample drops {sample_drops}, "
      "wake-up latency p99 {latency_p99_us} us".format(**s["loop"]))'
