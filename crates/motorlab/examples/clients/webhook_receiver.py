#!/usr/bin/env python3
"""Receive motorlab's alarm webhooks and check that they really come from the daemon.

    python3 webhook_receiver.py --port 8090 --secret whsec_... [--count N] [--timeout S]

with, in the daemon's configuration, the same secret:

    [[webhooks]]
    url = "http://127.0.0.1:8090/"
    secret = "whsec_..."
    events = ["alarm.raised", "alarm.cleared"]

Python's standard library only. Every POST is verified as the Standard Webhooks
specification says: HMAC-SHA256, keyed with the base64-decoded part of the secret
after "whsec_", over "{webhook-id}.{webhook-timestamp}.{body}", sent base64 as
"v1,<signature>" in webhook-signature; the timestamp must be within 5 minutes of
this machine's clock (an old request replayed later is refused). A verified event
is answered 204 and printed; anything else is answered 401 (400 when a header is
missing) and the reason printed. The daemon retries a delivery that got no
answer with the same webhook-id, so a repeated id is acknowledged and not
counted twice.

--count N   exit 0 after N verified events.
--timeout S give up after S seconds: with --count, not having N events by then is
            a failure (exit 1); without it, S is simply how long to listen (exit 0).
"""

import argparse
import base64
import binascii
import hashlib
import hmac
import json
import sys
import time
from http.server import BaseHTTPRequestHandler, HTTPServer

TOLERANCE_S = 5 * 60  # how far webhook-timestamp may be from our clock
MAX_BODY = 1024 * 1024  # motorlab's events are a few hundred bytes


def key_of(secret: str) -> bytes:
    """The HMAC key of a `whsec_<base64>` secret."""
    b64 = secret.removeprefix("whsec_")
    # The daemon accepts the base64 with or without its trailing '=': so do we.
    return base64.b64decode(b64 + "=" * (-len(b64) % 4), validate=True)


def check(key: bytes, msg_id: str, timestamp: str, body: bytes, signatures: str) -> str | None:
    """None when the request is genuine and fresh, else why it is not."""
    try:
        ts = int(timestamp)
    except ValueError:
        return f"webhook-timestamp {timestamp!r} is not a number of seconds"
    skew = time.time() - ts
    if abs(skew) > TOLERANCE_S:
        return f"webhook-timestamp is {skew:+.0f} s from this machine's clock (more than {TOLERANCE_S} s)"
    signed = f"{msg_id}.{timestamp}.".encode() + body
    expected = base64.b64encode(hmac.new(key, signed, hashlib.sha256).digest()).decode()
    # The header may carry several signatures, space-separated (during a key change).
    for candidate in signatures.split(" "):
        version, _, sig = candidate.partition(",")
        if version == "v1" and hmac.compare_digest(sig, expected):
            return None
    return "no v1 signature matches (another secret signed it, or the body was changed)"


def describe(event: dict) -> str:
    """One line for a verified event."""
    kind, data = event.get("type"), event.get("data") or {}
    if kind in ("alarm.raised", "alarm.cleared"):
        # The detector that raised it: "band", "validity" or a [[detectors]] name.
        detector = f" by {data['detector']}" if data.get("detector") else ""
        parts = [data.get("kind", "?") + detector]
        if data.get("side"):
            parts.append(f"{data['side']} side")
        if data.get("residual") is not None:
            parts.append(f"residual {data['residual']:+.5f}")
        exp = data.get("experiment_id") or data.get("raised_experiment_id")
        parts.append(f"experiment {exp}" if exp else "monitoring")
        return f"{kind}: {', '.join(parts)}"
    if kind == "experiment.finished":
        return f"{kind}: experiment {data.get('id')} {data.get('state')}"
    return f"{kind}"


class Receiver(HTTPServer):
    """The server and what it has seen."""

    def __init__(self, port: int, key: bytes):
        super().__init__(("127.0.0.1", port), Handler)
        self.key = key
        self.verified = 0
        self.seen_ids: set[str] = set()


class Handler(BaseHTTPRequestHandler):
    server: Receiver
    timeout = 10  # a client that connects and sends nothing does not hold us up

    def do_POST(self):
        msg_id = self.headers.get("webhook-id")
        timestamp = self.headers.get("webhook-timestamp")
        signatures = self.headers.get("webhook-signature")
        length = int(self.headers.get("content-length") or 0)
        if length > MAX_BODY:
            return self.answer(413, f"body of {length} bytes is too large")
        body = self.rfile.read(length)
        if not (msg_id and timestamp and signatures):
            return self.answer(400, "not a Standard Webhooks request: a webhook-* header is missing")
        why = check(self.server.key, msg_id, timestamp, body, signatures)
        if why:
            return self.answer(401, f"{msg_id}: {why}")
        if msg_id in self.server.seen_ids:
            # A retry of something already handled (its 204 was lost): ack it again.
            self.answer(204)
            print(f"duplicate {msg_id}: already handled")
            return
        self.server.seen_ids.add(msg_id)
        self.answer(204)
        self.server.verified += 1
        print(f"{describe(json.loads(body))} ({msg_id})")

    def answer(self, status: int, reason: str | None = None):
        if reason:
            print(f"rejected ({status}): {reason}")
        self.send_response(status)
        self.send_header("content-length", "0")
        self.end_headers()

    def log_message(self, format, *args):
        pass  # one line per event is printed above; no access log


def main() -> int:
    p = argparse.ArgumentParser(description="Receive and verify motorlab's webhooks.")
    p.add_argument("--port", type=int, default=8090, help="port on 127.0.0.1 (default 8090)")
    p.add_argument("--secret", required=True, help="the endpoint's whsec_... secret")
    p.add_argument("--count", type=int, help="exit 0 after this many verified events")
    p.add_argument("--timeout", type=float, help="give up after this many seconds")
    args = p.parse_args()
    sys.stdout.reconfigure(line_buffering=True)  # each line at once, also into a pipe
    try:
        key = key_of(args.secret)
    except (binascii.Error, ValueError) as e:
        print(f"webhook_receiver: --secret: the part after whsec_ is not base64 ({e})", file=sys.stderr)
        return 1
    try:
        server = Receiver(args.port, key)
    except OSError as e:
        print(f"webhook_receiver: cannot listen on 127.0.0.1:{args.port}: {e}", file=sys.stderr)
        return 1
    print(f"listening on http://127.0.0.1:{server.server_port}/")
    deadline = None if args.timeout is None else time.monotonic() + args.timeout
    with server:
        # One request at a time, so that --count and --timeout are simple to keep.
        while args.count is None or server.verified < args.count:
            if deadline is not None:
                left = deadline - time.monotonic()
                if left <= 0:
                    if args.count is None:
                        return 0  # listened for as long as asked
                    print(
                        f"webhook_receiver: timed out after {args.timeout:g} s with "
                        f"{server.verified} of {args.count} verified event(s)",
                        file=sys.stderr,
                    )
                    return 1
                server.timeout = left  # handle_request returns at the latest then
            server.handle_request()
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except KeyboardInterrupt:
        sys.exit(130)
