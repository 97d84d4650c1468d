#!/usr/bin/env python3
"""Follow the alarms of every bench of a lab, over its NATS server (the lab bus).

    python3 -m pip install -r requirements.txt      # once: nats-py
    python3 lab_alarms.py nats://127.0.0.1:4222 [--prefix motorlab] [--history N]
                          [--count N] [--timeout S] [--user U --password P | --token T]

Prints one line when connected (the stream, and each bench's last status from the
bucket), the last N alarm events of the stream (--history, default 20: what happened
before you looked), then one line per alarm event as it happens, every bench's:

    connected to nats://127.0.0.1:4222: stream motorlab_events (14 events); benches: bench-1 monitoring, bench-2 experiment 1
    history: bench-2 alarm 3 raised by band, upper side, residual +0.48639
    bench-2 alarm 3 diagnosed by band: abrupt on the sensor, +0.500 rad/s
    bench-2 alarm 3 cleared by band

Each event is printed once, by its Nats-Msg-Id (the history and the live
subscription overlap when an alarm fires while the history is read).
--count N   exit 0 after N live event lines (the history is not counted).
--timeout S give up after S seconds: with --count, not seeing N events in time is a
            failure (exit 1); without it, S is how long to watch (exit 0).
A server that cannot be reached, or refuses the credentials, exits 1 naming it.
"""

import argparse
import asyncio
import json
import sys

import nats
import nats.errors
import nats.js.api as api
import nats.js.errors


# How long the first connection may take.
CONNECT_S = 10


def fail(message: str) -> int:
    print(f"lab_alarms: {message}", file=sys.stderr)
    return 1


def describe(bench: str, body: dict) -> str:
    """One line for an alarm event (a webhook body: type, timestamp, data)."""
    kind = body.get("type", "?").removeprefix("alarm.")
    d = body.get("data") or {}
    # raised/cleared carry the alarm frame (alarm_id); acknowledged/diagnosed the
    # episode's record (id).
    line = f"{bench} alarm {d.get('alarm_id', d.get('id', '?'))} {kind}"
    if d.get("detector"):
        line += f" by {d['detector']}"
    if kind == "raised":
        if d.get("side"):
            line += f", {d['side']} side"
        if d.get("residual") is not None:
            line += f", residual {d['residual']:+.5f}"
    elif kind == "diagnosed" and d.get("diagnosis"):
        g = d["diagnosis"]
        line += f": {g.get('kind')} on the {g.get('target')}"
        if g.get("magnitude") is not None:
            line += f", {g['magnitude']:+.3f} rad/s"
    elif kind == "acknowledged" and d.get("acknowledged_by"):
        line += f" by {d['acknowledged_by']}"
    return line


async def follow(args) -> int:
    auth = {}
    if args.user:
        auth = {"user": args.user, "password": args.password or ""}
    elif args.token:
        auth = {"token": args.token}
    errors = []

    async def on_error(e):
        errors.append(str(e))

    try:
        # Bounded: nats-py keeps trying a server that is not there.
        nc = await asyncio.wait_for(
            nats.connect(args.url, connect_timeout=5, allow_reconnect=False,
                         max_reconnect_attempts=0, error_cb=on_error, **auth),
            CONNECT_S)
    except asyncio.TimeoutError:
        why = "; ".join(dict.fromkeys(errors)) or f"no answer within {CONNECT_S} s"
        return fail(f"cannot connect to {args.url}: {why}")
    except Exception as e:  # nats-py raises a few kinds; each says why
        why = "; ".join(dict.fromkeys(errors)) or str(e) or type(e).__name__
        return fail(f"cannot connect to {args.url}: {why}")
    try:
        return await watch(nc, args)
    finally:
        await nc.close()


async def watch(nc, args) -> int:
    prefix = args.prefix
    stream = f"{prefix}_events"
    seen = set()
    live = asyncio.Queue()

    async def on_alarm(m):
        await live.put(m)

    # Live first, then the history: nothing falls between the two.
    await nc.subscribe(f"{prefix}.*.alarm", cb=on_alarm)
    await nc.flush()
    js = nc.jetstream()

    benches = []
    try:
        kv = await js.key_value(f"{prefix}_benches")
        for key in sorted(await kv.keys()):
            s = json.loads((await kv.get(key)).value)
            doing = f"experiment {s['experiment']['id']}" if s.get("experiment") else s.get("mode")
            benches.append(f"{key} {doing}")
    except (nats.js.errors.NotFoundError, nats.js.errors.NoKeysError, nats.js.errors.BucketNotFoundError):
        pass
    try:
        info = await js.stream_info(stream)
        total = info.state.messages
    except nats.js.errors.NotFoundError:
        info, total = None, 0
    print(f"connected to {args.url}: stream {stream} ({total} events); "
          f"benches: {', '.join(benches) or 'none yet'}", flush=True)

    def emit(m, history: bool) -> bool:
        msg_id = (m.headers or {}).get("Nats-Msg-Id")
        if msg_id in seen:
            return False
        if msg_id:
            seen.add(msg_id)
        try:
            body = json.loads(m.data)
        except ValueError:
            return False
        bench = m.subject.split(".")[1]
        print(("history: " if history else "") + describe(bench, body), flush=True)
        return True

    if info is not None and args.history > 0 and info.state.last_seq > 0:
        # The stream's last messages (alarm and experiment events of every bench);
        # the alarm ones among them are printed.
        start = max(info.state.first_seq, info.state.last_seq - args.history + 1)
        ci = await js.add_consumer(stream, api.ConsumerConfig(
            filter_subject=f"{prefix}.*.alarm", ack_policy=api.AckPolicy.NONE,
            deliver_policy=api.DeliverPolicy.BY_START_SEQUENCE, opt_start_seq=start,
            inactive_threshold=30.0, mem_storage=True))
        sub = await js.pull_subscribe_bind(consumer=ci.name, stream=stream)
        while True:
            try:
                batch = await sub.fetch(256, timeout=2)
            except nats.errors.TimeoutError:
                break
            for m in batch:
                emit(m, history=True)
            if batch and batch[-1].metadata.num_pending == 0:
                break

    printed = 0
    loop = asyncio.get_running_loop()
    deadline = None if args.timeout is None else loop.time() + args.timeout
    while args.count is None or printed < args.count:
        left = None if deadline is None else deadline - loop.time()
        if left is not None and left <= 0:
            break
        try:
            m = await asyncio.wait_for(live.get(), left)
        except asyncio.TimeoutError:
            break
        if emit(m, history=False):
            printed += 1
    if args.count is not None and printed < args.count:
        return fail(f"timed out after {args.timeout:g} s waiting for {args.count} alarm event(s) from {args.url}")
    return 0


def main() -> int:
    p = argparse.ArgumentParser(description="Follow every bench's alarms over the lab's NATS server.")
    p.add_argument("url", help="the lab's NATS server, nats://HOST:PORT")
    p.add_argument("--prefix", default="motorlab", help="the benches' [nats] subject_prefix")
    p.add_argument("--history", type=int, default=20, help="stream messages read back at start")
    p.add_argument("--count", type=int, help="exit after this many live events")
    p.add_argument("--timeout", type=float, help="seconds to watch")
    p.add_argument("--user")
    p.add_argument("--password")
    p.add_argument("--token")
    args = p.parse_args()
    try:
        return asyncio.run(follow(args))
    except KeyboardInterrupt:
        return 0


if __name__ == "__main__":
    sys.exit(main())
