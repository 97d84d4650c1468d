"""A schemathesis check for crates/motorlab/tests/schemathesis.rs: requests as a page
of another origin, or a rebound DNS name, would send them are refused.

Loaded through SCHEMATHESIS_HOOKS for the foreign runs only. The run sends every
request with one foreign header (and the daemon's token, so the refusal cannot be
the token's): a Host of FOREIGN_HOST must get 421 on every operation; an Origin of
FOREIGN_ORIGIN must get 403 on every change (a read stays allowed: CORS keeps the
page from reading the answer).
"""

import os

import schemathesis

FOREIGN_HOST = "evil.example"
FOREIGN_ORIGIN = "http://evil.example"
CHANGES = {"POST", "PUT", "PATCH", "DELETE"}


@schemathesis.check
def foreign_requests_are_refused(ctx, response, case):
    """421 for a foreign Host, 403 for a change from a foreign Origin."""
    sent = response.request.headers
    method = case.method.upper()
    host = sent.get("Host", "")
    # What it judged, for the Rust test to check that it ran and saw every operation.
    with open(os.environ["MOTORLAB_FOREIGN_LOG"], "a", encoding="utf-8") as log:
        log.write(f"{method} {case.operation.path} {response.status_code}\n")
    if host.split(":")[0] == FOREIGN_HOST:
        if response.status_code != 421:
            raise AssertionError(
                f"{method} {case.formatted_path} with Host {host}: "
                f"{response.status_code}, expected 421"
            )
    elif sent.get("Origin") == FOREIGN_ORIGIN and method in CHANGES:
        if response.status_code != 403:
            raise AssertionError(
                f"{method} {case.formatted_path} from Origin {FOREIGN_ORIGIN}: "
                f"{response.status_code}, expected 403"
            )
