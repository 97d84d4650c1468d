#!/usr/bin/env bash
# A walk through motorlab's REST API with curl, one step at a time:
#
#   bash rest_walkthrough.sh http://127.0.0.1:8080
#   MOTORLAB_TOKEN=... bash rest_walkthrough.sh http://bench-pc:8080   # daemon with a token
#
# health, status, the paper's scenarios, the alarm band (read, and written back
# unchanged), the abrupt scenario queued and polled until it ends, its score (the
# detection delay), its samples as CSV (saved as experiment-ID.csv in the current
# directory), the history. Needs bash, curl and python3 (for the JSON). Any answer
# that is not 2xx stops the walk with curl's message and the daemon's error body.
# MOTORLAB_WAIT_S (default 120) bounds the wait for the experiment to end.
set -euo pipefail

base=${1:?usage: rest_walkthrough.sh BASE_URL (for example http://127.0.0.1:8080)}
base=${base%/}
wait_s=${MOTORLAB_WAIT_S:-120}

# Requests that change something need the daemon's token when it has one.
auth=()
if [[ -n ${MOTORLAB_TOKEN:-} ]]; then
    auth=(-H "Authorization: Bearer $MOTORLAB_TOKEN")
fi

step() { printf '\n== %s\n' "$*"; }

# curl that fails on a non-2xx answer and then shows what the daemon said.
api() {
    local body
    if ! body=$(curl --silent --show-error --fail-with-body "${auth[@]}" "$@"); then
        echo "rest_walkthrough: FAILED: curl $*" >&2
        if [[ -n $body ]]; then
            echo "the daemon answered: $body" >&2
        fi
        exit 1
    fi
    printf '%s' "$body"
}

# Reads JSON on stdin and prints the Python expression $1 of it (the JSON is `j`).
jq_py() { python3 -c "import json, sys; j = json.load(sys.stdin); print($1)"; }

step "GET /api/health: is the loop running?"
api "$base/api/health"
echo

step "GET /api/status: the card, the loop, the mode"
status=$(api "$base/api/status")
jq_py '"mode %s, card %s (%s), period %s s, realtime %s, alarms raised %s" % (
    j["mode"], j["card"]["kind"], j["card"]["board"], j["loop"]["period_s"],
    j["loop"]["realtime"], j["alarms_raised"])' <<<"$status"

step "GET /api/scenarios: the paper's runs, as schedules"
scenarios=$(api "$base/api/scenarios")
jq_py '"\n".join("%-14s %s" % (s["name"], json.dumps(s["schedule"])) for s in j)' <<<"$scenarios"

step "GET /api/residual: the alarm band"
band=$(api "$base/api/residual")
echo "$band"

step "PUT /api/residual: set the band (here: the same band back, so nothing changes)"
put_body=$(jq_py 'json.dumps({"lower": j["lower"], "upper": j["upper"]})' <<<"$band")
echo "body: $put_body"
api -X PUT -H 'Content-Type: application/json' --data "$put_body" "$base/api/residual"
echo

step "POST /api/experiments: queue the abrupt scenario"
schedule=$(jq_py 'json.dumps(next(s["schedule"] for s in j if s["name"] == "abrupt"))' <<<"$scenarios")
queued=$(api -X POST -H 'Content-Type: application/json' --data "$schedule" "$base/api/experiments")
id=$(jq_py 'j["id"]' <<<"$queued")
echo "queued experiment $id at position $(jq_py 'j["position"]' <<<"$queued")"

step "GET /api/experiments/$id: poll until it ends (at most $wait_s s)"
deadline=$((SECONDS + wait_s))
while :; do
    experiment=$(api "$base/api/experiments/$id")
    state=$(jq_py 'j["state"]' <<<"$experiment")
    case $state in
        queued | running) ;;
        *) break ;;
    esac
    if ((SECONDS >= deadline)); then
        echo "rest_walkthrough: FAILED: experiment $id still $state after $wait_s s" >&2
        exit 1
    fi
    sleep 0.5
done
echo "experiment $id: $state"
if [[ $state != finished ]]; then
    echo "rest_walkthrough: FAILED: experiment $id ended $state: $(jq_py 'j["message"]' <<<"$experiment")" >&2
    exit 1
fi

step "its score: how fast each fault was detected"
jq_py '"\n".join(
    "%s fault on the %s at t = %s s: detection delay: %s" % (f["kind"], f["target"], f["start_s"],
        "missed" if f["delay_s"] is None else "%g s" % f["delay_s"])
    for f in j["score"]["faults"]) + "\nfalse alarms: %d" % j["score"]["false_alarms"]' <<<"$experiment"

step "GET /api/experiments/$id/samples?format=csv: its samples"
csv="experiment-$id.csv"
api -o "$csv" "$base/api/experiments/$id/samples?format=csv"
rows=$(($(wc -l <"$csv") - 1)) # less the header line
samples=$(jq_py 'j["samples"]' <<<"$experiment")
echo "saved $csv: $(head -n 1 "$csv")"
echo "CSV: $rows rows (the experiment records $samples samples)"
if ((rows != samples)); then
    echo "rest_walkthrough: FAILED: $csv has $rows rows, experiment $id says $samples samples" >&2
    exit 1
fi

step "GET /api/experiments?limit=5: the history, newest first"
history=$(api "$base/api/experiments?limit=5")
jq_py '"\n".join(
    "#%s %-9s %s" % (e["id"], e["state"], e["name"] or ", ".join(f["kind"] for f in e["schedule"]["faults"]) or "fault-free")
    for e in j["items"]) + "\n(%d in all)" % j["total"]' <<<"$history"
