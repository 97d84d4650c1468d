#!/usr/bin/env python3
"""Follow a motorlab daemon's alarms live, over its WebSocket stream.

    python3 -m pip install -r requirements.txt      # once: the websockets package
    python3 follow_alarms.py ws://127.0.0.1:8080/ws [--detector NAME] [--count N] [--timeout S]

Prints one line when connected (the loop period, the alarm band, the mode), then
one line per alarm (raised or cleared, with the detector that raised it: the band,
or a [[detectors]] entry's name), per alarm diagnosis (1.5 s after a residual
alarm's raise) and per experiment state change:

    connected to ws://127.0.0.1:8080/ws: period 0.005 s, band [-0.05, +0.05], mode monitoring
    experiment 1: running
    alarm raised: residual by ramp, upper side, residual +0.50047, experiment 1 at t = 3.000 s
    alarm raised: residual by cusum, upper side, residual +0.50047, experiment 1 at t = 3.000 s
    alarm raised: residual by band, upper side, residual +0.48639, experiment 1 at t = 3.005 s
    alarm 3 by band diagnosed: abrupt on the sensor, +0.500 rad/s, 0.005 s before the raise (confidence 1.00)
    experiment 1: finished
    alarm cleared: residual by band, residual -0.01257, monitoring at t = 0.200 s (raised in experiment 1)

--detector NAME  only that detector's alarms and diagnoses (band, validity, or a
            [[detectors]] name; the default: every detector's).
--count N   exit 0 after N alarm lines, diagnoses included (a script can wait for
            "the next alarm").
--timeout S give up after S seconds: with --count, not seeing N alarms in time is
            a failure (exit 1); without it, S is simply how long to watch (exit 0).
A connection that fails or drops exits 1 with a message naming the URL.
"""

import argparse
import asyncio
import json
import sys

# websockets' asyncio client. It sends no Origin header (origin=None), which the
# daemon accepts: its Origin check only stops *browser pages* from other sites.
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus, WebSocketException


def fail(message: str) -> int:
    print(f"follow_alarms: {message}", file=sys.stderr)
    return 1


def describe_alarm(f: dict) -> str:
    """One line for an `alarm` frame (fields as the README's /ws paragraph lists)."""
    # The detector: "band" (the paper's), "validity", or a [[detectors]] name; a
    # daemon before detectors sent none.
    parts = [f"{f['kind']} by {f['detector']}" if f.get("detector") else f["kind"]]
    if f.get("side"):  # only a raised alarm has a side
        parts.append(f"{f['side']} side")
    if f.get("residual") is not None:  # null when the measurement was invalid (NaN)
        parts.append(f"residual {f['residual']:+.5f}")
    # t_s counts from the experiment's start inside one, from the start of
    # monitoring outside: say which.
    where = f"experiment {f['experiment_id']}" if f.get("experiment_id") else "monitoring"
    line = f"alarm {f['state']}: {', '.join(parts)}, {where} at t = {f['t_s']:.3f} s"
    # An alarm raised in an experiment can clear after the experiment ended.
    if f["state"] == "cleared" and f.get("raised_experiment_id") and not f.get("experiment_id"):
        line += f" (raised in experiment {f['raised_experiment_id']})"
    return line


def describe_diagnosis(record: dict) -> str:
    """One line for an `alarm_diagnosed` frame's record (its `diagnosis` set)."""
    d = record["diagnosis"]
    line = f"alarm {record['id']} by {record['detector']} diagnosed: "
    if d["kind"] == "unknown":
        return line + "unknown (nothing explains it much better than noise)"
    target = {"sensor": "the sensor", "actuator": "the actuator"}.get(d["target"], "sensor or actuator (ambiguous)")
    unit = "V" if d["target"] == "actuator" else "rad/s"
    line += f"{d['kind']} on {target}"
    if d.get("magnitude") is not None:
        line += f", {d['magnitude']:+.3f} {unit}"
    elif d.get("slope_per_s") is not None:
        line += f", {d['slope_per_s']:+.3f} {unit} per s"
    if d.get("onset_before_raise_s") is not None:
        line += f", {d['onset_before_raise_s']:.3f} s before the raise"
    return line + f" (confidence {d['confidence']:.2f})"


async def follow(url: str, count: int | None, detector: str | None) -> int:
    """Prints the stream's hello, alarms and experiment changes; returns the exit code."""
    try:
        ws = await connect(url, open_timeout=10)
    except InvalidStatus as e:  # the daemon answered, but not with an upgrade
        body = e.response.body.decode(errors="replace").strip()
        return fail(f"{url} refused the stream: HTTP {e.response.status_code} {body}")
    except (OSError, WebSocketException) as e:  # refused, unreachable, bad URL, ...
        return fail(f"cannot connect to {url}: {e}")

    alarms = 0
    async with ws:
        try:
            async for message in ws:
                f = json.loads(message)
                kind = f.get("type")
                if kind == "hello":
                    band = f["band"]
                    print(
                        f"connected to {url}: period {f['period_s']} s, "
                        f"band [{band['lower']:+g}, {band['upper']:+g}], mode {f['mode']}"
                    )
                elif kind in ("alarm", "alarm_diagnosed"):
                    alarm = f if kind == "alarm" else f["alarm"]
                    if detector is not None and alarm.get("detector") != detector:
                        continue
                    print(describe_alarm(f) if kind == "alarm" else describe_diagnosis(alarm))
                    alarms += 1
                    if count is not None and alarms >= count:
                        return 0
                elif kind == "experiment":
                    print(f"experiment {f['id']}: {f['state']}")
                elif kind == "gap":
                    # This client fell behind and lost frames (alarms among them, maybe).
                    print(f"note: this client fell behind and missed {f['missed']} ticks")
                elif kind == "stopped":
                    print(f"the real-time loop stopped: {f['reason']}")
                # "samples" frames (about 30 a second) carry the signals: not needed here.
        except ConnectionClosed as e:
            return fail(f"{url} closed the stream: {e}")
    return fail(f"{url} closed the stream")


async def main(url: str, count: int | None, timeout: float | None, detector: str | None) -> int:
    deadline = asyncio.timeout(timeout)  # None: no limit
    try:
        async with deadline:
            return await follow(url, count, detector)
    except TimeoutError:
        if not deadline.expired():
            raise
        if count is None:
            return 0  # watched for as long as asked
        return fail(f"timed out after {timeout:g} s waiting for {count} alarm(s) from {url}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description="Follow a motorlab daemon's alarms live.")
    parser.add_argument("url", help="the daemon's stream, e.g. ws://127.0.0.1:8080/ws")
    parser.add_argument("--detector", help="only this detector's alarms (band, validity, a [[detectors]] name)")
    parser.add_argument("--count", type=int, help="exit 0 after this many alarm lines (diagnoses included)")
    parser.add_argument("--timeout", type=float, help="give up after this many seconds")
    args = parser.parse_args()
    # Each line shows at once, also when the output goes to a pipe or a file.
    sys.stdout.reconfigure(line_buffering=True)
    try:
        sys.exit(asyncio.run(main(args.url, args.count, args.timeout, args.detector)))
    except KeyboardInterrupt:
        sys.exit(130)
