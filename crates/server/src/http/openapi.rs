//! `GET /api/openapi.json`: the API described in OpenAPI 3.1. Written out by hand
//! next to the handlers it describes; a test requests every path and method listed
//! here and checks that each one is served.

use serde_json::{Value, json};

use super::limits::{
    MAX_ALARMS_LIMIT, MAX_BY_CHARS, MAX_COMMENT_CHARS, MAX_POINTS, MAX_SHELVE_S, MAX_UNIX_MS,
};
use super::schemas::{
    Limits, MSG_ID_PATTERN, alarm_record, alarm_record_fields, all_required, closed, error,
    experiment, experiment_request, fault, shelving, shelving_or_null, webhook_events,
};

fn error_response(description: &str) -> Value {
    json!({"description": description, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}})
}

fn ok_json(description: &str, schema: Value) -> Value {
    json!({"description": description, "content": {"application/json": {"schema": schema}}})
}

fn id_param() -> Value {
    // Ids are 64-bit: a larger number is "not an id" (400), not a missing one.
    json!({"name": "id", "in": "path", "required": true, "schema": {"type": "integer", "minimum": 1, "maximum": i64::MAX}})
}

/// `limit` and `offset`; the offset is 32-bit (a larger one was refused with 400
/// while the document allowed any integer).
fn page_params(max_limit: u32, default_limit: u32) -> Value {
    json!([
        {"name": "limit", "in": "query", "schema": {"type": "integer", "minimum": 1, "maximum": max_limit, "default": default_limit}},
        {"name": "offset", "in": "query", "schema": {"type": "integer", "minimum": 0, "maximum": u32::MAX, "default": 0}}
    ])
}

/// White space as the daemon trims it (Rust's `str::trim`: Unicode White_Space),
/// spelled out: a regex's `\s` differs from it (Python's takes U+001C..U+001F,
/// ECMAScript's U+FEFF).
const SPACE: &str = "\\t\\n\\u000b\\u000c\\r \\u0085\\u00a0\\u1680\\u2000-\\u200a\\u2028\\u2029\\u202f\\u205f\\u3000";

/// A text of a body as the daemon reads it: trimmed of white space, then at most
/// `max` characters (at least one unless `may_be_empty`, when an empty one counts
/// as not given), and, when `one_line`, without a control character (a name).
/// The pattern states exactly that, so that what the document calls valid is what
/// the daemon accepts.
fn text_pattern(max: u32, may_be_empty: bool, one_line: bool) -> String {
    let space = format!("[{SPACE}]*");
    // A character of the trimmed text, and one at its ends.
    let (inner, edge) = if one_line {
        (
            "[^\\u0000-\\u001f\\u007f-\\u009f]".to_string(),
            format!("[^\\u0000-\\u001f\\u007f-\\u009f{SPACE}]"),
        )
    } else {
        ("[\\s\\S]".to_string(), format!("[^{SPACE}]"))
    };
    let core = format!("{edge}(?:{inner}{{0,{}}}{edge})?", max - 2);
    let core = if may_be_empty {
        format!("(?:{core})?")
    } else {
        core
    };
    format!("^{space}{core}{space}$")
}

/// A text field of a body (see [`text_pattern`]).
fn text_field(max: u32, one_line: bool, description: &str) -> Value {
    json!({"type": "string", "pattern": text_pattern(max, false, one_line), "description": description})
}

/// The webhook events (OpenAPI 3.1 `webhooks`): what the daemon POSTs to each
/// `[[webhooks]]` endpoint subscribed to the event (crate::webhook), one entry per
/// event type of `motorlab_config::WEBHOOK_EVENTS`.
fn webhooks() -> Value {
    let headers = json!([
        {"name": "webhook-id", "in": "header", "required": true,
            "description": "The message's id, the same for every attempt of it (delivery is at least once: a receiver dedupes on it) and for every endpoint it goes to.",
            "schema": {"type": "string", "pattern": MSG_ID_PATTERN}},
        {"name": "webhook-timestamp", "in": "header", "required": true,
            "description": "When this attempt was made: Unix seconds. A receiver refuses one too far from its own clock (Standard Webhooks: 5 minutes).",
            "schema": {"type": "integer", "minimum": 0}},
        {"name": "webhook-signature", "in": "header", "required": true,
            "description": "Standard Webhooks: v1, then the base64 of the HMAC-SHA256 of {webhook-id}.{webhook-timestamp}.{the body as sent}, keyed with the base64-decoded part of the endpoint's secret after whsec_. Space-separated when there are several (a receiver accepts the message when one of them verifies).",
            "schema": {"type": "string", "pattern": "^v1,[A-Za-z0-9+/]+={0,2}( v1,[A-Za-z0-9+/]+={0,2})*$"}}
    ]);
    let responses = json!({
        "2XX": {"description": "delivered"},
        "408": {"description": "retried with an exponential backoff (1 s, 2 s, 4 s, … at most 10 min, ±25 %), honouring Retry-After, for up to about a day"},
        "429": {"description": "retried, as 408"},
        "5XX": {"description": "retried, as 408 (so are network errors and timeouts)"},
        "410": {"description": "the endpoint is disabled: nothing more is sent to it"},
        "default": {"description": "failed, not retried (redirects are not followed)"}
    });
    webhook_events()
        .into_iter()
        .map(|e| {
            let item = json!({"post": {
                "operationId": e.name.replace('.', "_"),
                "summary": e.summary,
                "parameters": headers.clone(),
                "requestBody": {"required": true, "content": {"application/json": {"schema": e.body}}},
                "responses": responses.clone()
            }});
            (e.name.to_string(), item)
        })
        .collect::<serde_json::Map<String, Value>>()
        .into()
}

/// The document.
pub fn document(version: &str, limits: Limits) -> Value {
    use motorlab_fdd::limits as L;
    let any = json!({"type": "object"});
    let band =
        json!({"type": "number", "minimum": -L::MAX_BAND_RAD_S, "maximum": L::MAX_BAND_RAD_S});
    // Optional settings take null as "the default" (schemathesis: `"runs": null` was
    // accepted while the document said integer).
    let count = json!({"type": ["integer", "null"], "minimum": 1, "maximum": L::MAX_ALARM_TICKS});
    let mutating_errors = |extra: &[(&str, &str)]| {
        let mut r = serde_json::Map::new();
        r.insert(
            "401".into(),
            error_response("a token is configured and the request lacks it"),
        );
        r.insert(
            "403".into(),
            error_response(
                "a browser page of another origin (Origin or Sec-Fetch-Site): only the daemon's own pages and server.allowed_origins may change things",
            ),
        );
        r.insert(
            "415".into(),
            error_response(
                "a body that is not Content-Type: application/json (a request without a body may omit it)",
            ),
        );
        for (code, what) in extra {
            r.insert((*code).into(), error_response(what));
        }
        Value::Object(r)
    };
    let merge = |mut a: Value, b: Value| {
        if let (Some(a), Some(b)) = (a.as_object_mut(), b.as_object()) {
            for (k, v) in b {
                a.insert(k.clone(), v.clone());
            }
        }
        a
    };
    let mut doc = json!({
        "openapi": "3.1.0",
        "info": {
            "title": "motorlab",
            "version": version,
            "description": "Model-based fault detection on a DC motor bench: experiments, the residual band, status, recordings, webhook deliveries. Live data: the WebSocket /ws (JSON frames: hello, samples, alarm, alarm_acknowledged, alarm_diagnosed, shelving, experiment, gap, stopped), described in AsyncAPI 3.0 at /api/asyncapi.json. The lab bus (a daemon with [nats] puts its events, status and samples on the lab's NATS server): AsyncAPI 3.0 at /api/asyncapi-bus.json. The webhook events the daemon POSTs to each [[webhooks]] endpoint are under webhooks. Every request must name the daemon's own Host (421 otherwise); a change needs Content-Type: application/json when it has a body (415) and, from a browser, the daemon's own origin (403)."
        },
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "schemas": {
                "Error": error(),
                "Fault": fault(),
                "ExperimentRequest": experiment_request(limits),
                "Experiment": experiment(),
                "Residual": {
                    "type": "object",
                    "description": "lower must be below upper, both within ±1000 rad/s; the daemon refuses others with 422 naming the field.",
                    "required": ["lower", "upper"],
                    "properties": {
                        "lower": band,
                        "upper": band,
                        "raise_after": count,
                        "clear_after": count,
                        "arm_after_s": {"type": ["number", "null"], "minimum": 0, "maximum": L::MAX_ARM_AFTER_S},
                        "latch": {"type": ["boolean", "null"], "description": "alarms raised from now on stay raised after their condition ends until acknowledged ([residual] latch); a PUT without it keeps it as it is"}
                    },
                    "additionalProperties": false
                },
                "CalibrationRequest": {
                    "type": "object",
                    "description": "settle_s must be below duration_s; the daemon refuses others with 422. Without far_per_h, the paper's method: the band holds the settled residual's extremes with a margin. With far_per_h, the band (detector \"band\") or a CUSUM's threshold_h (detector: its [[detectors]] name) for that many false alarms an hour, measured on the runs at a ladder of thresholds and the tail extrapolated; give margin or far_per_h, not both. A CUSUM's proposal is for the configuration (apply refuses it: a detector's settings are the file's).",
                    "properties": {
                        "runs": {"type": ["integer", "null"], "minimum": 1, "maximum": 20, "default": 5},
                        "duration_s": {"type": ["number", "null"], "minimum": 1, "maximum": 600, "default": 10},
                        "settle_s": {"type": ["number", "null"], "minimum": 0, "description": "default: the band's arm_after_s, at least 1 s"},
                        "margin": {"type": ["number", "null"], "minimum": 0, "maximum": 10, "default": 0.25},
                        "far_per_h": {"type": ["number", "null"], "minimum": 1e-6, "maximum": 3600, "description": "the false alarms an hour the proposal aims at; a rate the runs cannot support (a band beyond the limits) fails the calibration, saying so"},
                        "detector": {"type": ["string", "null"], "default": "band", "description": "with far_per_h: band, or a [[detectors]] CUSUM's name"}
                    },
                    "additionalProperties": false
                }
            }
        },
        "paths": {
            "/": {"get": {"summary": "The dashboard", "responses": {
                "200": {"description": "HTML", "content": {"text/html": {"schema": {"type": "string"}}}}
            }}},
            "/api/health": {"get": {"summary": "Whether the real-time loop runs and the storage takes writes", "responses": {
                "200": ok_json("ok: running and recording", any.clone()),
                "503": ok_json("stopped (the loop has stopped) or degraded (the storage cannot be written: samples are being lost)", any.clone())
            }}},
            "/api/status": {"get": {"summary": "Card, loop timing, mode, experiment, queue, webhooks, the alarm log's counts, the shelving, the lab bus (null without [nats])", "responses": {
                "200": ok_json("status", any.clone())
            }}},
            "/api/scenarios": {"get": {"summary": "The paper's runs as schedules", "responses": {
                "200": ok_json("scenarios", json!({"type": "array", "items": {"type": "object"}}))
            }}},
            "/api/residual": {
                "get": {"summary": "The residual band in force", "responses": {
                    "200": ok_json("band", json!({"$ref": "#/components/schemas/Residual"}))
                }},
                "put": {"summary": "Set the band, live", "security": [{"bearer": []}],
                    "requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Residual"}}}},
                    "responses": merge(json!({"200": ok_json("the new band", json!({"$ref": "#/components/schemas/Residual"}))}),
                        mutating_errors(&[("400", "malformed JSON"), ("413", "body too large"), ("422", "an invalid band"), ("503", "the loop has stopped")]))}
            },
            "/api/experiments": {
                "get": {"summary": "Experiments, newest first", "parameters": page_params(200, 20), "responses": {
                    "200": ok_json("a page", json!({"type": "object", "properties": {
                        "items": {"type": "array", "items": {"$ref": "#/components/schemas/Experiment"}},
                        "total": {"type": "integer"}, "limit": {"type": "integer"}, "offset": {"type": "integer"}}})),
                    "400": error_response("a malformed query"),
                    "422": error_response("a limit out of range")
                }},
                "post": {"summary": "Queue an experiment", "security": [{"bearer": []}],
                    "requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ExperimentRequest"}}}},
                    "responses": merge(json!({"201": ok_json("queued", json!({"$ref": "#/components/schemas/Experiment"}))}),
                        mutating_errors(&[("400", "malformed JSON"), ("409", "the loop has stopped"), ("413", "body too large"), ("422", "an invalid schedule"), ("507", "the storage cannot be written (disk full or [storage] max_bytes reached)")]))}
            },
            "/api/experiments/{id}": {
                "get": {"summary": "One experiment with its scoring", "parameters": [id_param()], "responses": {
                    "200": ok_json("the experiment", json!({"$ref": "#/components/schemas/Experiment"})),
                    "400": error_response("not an id"), "404": error_response("no such experiment")
                }},
                "delete": {"summary": "Remove a queued experiment, or an ended one with its recorded ticks", "security": [{"bearer": []}], "parameters": [id_param()],
                    "responses": merge(json!({"204": {"description": "removed"}}),
                        mutating_errors(&[("400", "not an id"), ("404", "no such experiment (or deleted meanwhile)"), ("409", "it is running (stop it first)")]))}
            },
            "/api/experiments/{id}/stop": {"post": {"summary": "Stop a queued or running experiment", "security": [{"bearer": []}],
                "parameters": [id_param()],
                "responses": merge(json!({"200": ok_json("stopping", any.clone())}),
                    mutating_errors(&[("400", "not an id"), ("404", "no such experiment (or deleted meanwhile)"), ("409", "already ended (the message says how)")]))}},
            "/api/experiments/{id}/samples": {"get": {"summary": "An experiment's samples", "parameters": [id_param(),
                {"name": "format", "in": "query", "schema": {"enum": ["json", "csv", "parquet"], "default": "json"}}],
                "responses": {
                    "200": {"description": "samples", "content": {
                        "application/json": {"schema": any.clone()},
                        "text/csv": {"schema": {"type": "string"}},
                        "application/vnd.apache.parquet": {"schema": {"type": "string", "format": "binary"}}}},
                    "400": error_response("not an id"), "404": error_response("no such experiment"),
                    "422": error_response("an unknown format")
                }}},
            "/api/samples": {"get": {"summary": "Every recorded tick in a time range, monitoring and experiments alike, or a min/max-decimated series of it (max_points)",
                "parameters": [
                    {"name": "from_unix_ms", "in": "query", "required": true, "schema": {"type": "number", "minimum": 0, "maximum": MAX_UNIX_MS}, "description": "the range's start, ms since 1970-01-01 UTC"},
                    {"name": "to_unix_ms", "in": "query", "required": true, "schema": {"type": "number", "minimum": 0, "maximum": MAX_UNIX_MS}, "description": "its end (excluded); a range that ends at or before its start holds no tick"},
                    {"name": "format", "in": "query", "schema": {"enum": ["json", "csv", "parquet"], "default": "json"}},
                    {"name": "max_points", "in": "query", "schema": {"type": "integer", "minimum": 1, "maximum": MAX_POINTS}, "description": "at most this many buckets, each with its first, min, max and last value"}],
                "responses": {
                    "200": {"description": "the ticks (or buckets)", "content": {
                        "application/json": {"schema": any.clone()},
                        "text/csv": {"schema": {"type": "string"}},
                        "application/vnd.apache.parquet": {"schema": {"type": "string", "format": "binary"}}}},
                    "400": error_response("a malformed query"),
                    "422": error_response("a missing or invalid instant, max_points out of range, an unknown format")
                }}},
    "/api/provenance": {"get": {"summary": "What explains a recorded range: the runs of the loop with ticks in it (configuration, card, design, band, version) and the band and voltage changes within it",
                "parameters": [
                    {"name": "from_unix_ms", "in": "query", "required": true, "schema": {"type": "number", "minimum": 0, "maximum": MAX_UNIX_MS}},
                    {"name": "to_unix_ms", "in": "query", "required": true, "schema": {"type": "number", "minimum": 0, "maximum": MAX_UNIX_MS}}],
                "responses": {
                    "200": ok_json("segments and events", json!({"type": "object", "required": ["segments", "events"], "properties": {
                        "segments": {"type": "array", "items": {"type": "object"}}, "events": {"type": "array", "items": {"type": "object"}}}})),
                    "400": error_response("a malformed query"),
                    "422": error_response("a missing or invalid instant")
                }}},
            "/api/experiments/{id}/provenance": {"get": {"summary": "The record kept when it was queued: configuration, design, thresholds, schedule, version",
                "parameters": [id_param()], "responses": {
                    "200": ok_json("the provenance record", any.clone()),
                    "400": error_response("not an id"), "404": error_response("no such experiment")
                }}},
            "/api/calibrations": {"post": {"summary": "Calibrate the band from fault-free runs", "security": [{"bearer": []}],
                "requestBody": {"content": {"application/json": {"schema": {"$ref": "#/components/schemas/CalibrationRequest"}}}},
                "responses": merge(json!({"201": ok_json("running", any.clone())}),
                    mutating_errors(&[("400", "malformed JSON"), ("409", "the loop has stopped"), ("413", "body too large"), ("422", "invalid settings"), ("507", "the storage cannot be written (disk full or [storage] max_bytes reached)")]))}},
            "/api/calibrations/{id}": {"get": {"summary": "A calibration and its proposal", "parameters": [id_param()], "responses": {
                "200": ok_json("the calibration", any.clone()), "400": error_response("not an id"), "404": error_response("no such calibration")
            }}},
            "/api/calibrations/{id}/apply": {"post": {"summary": "Make the proposal the band", "security": [{"bearer": []}],
                "parameters": [id_param()],
                "responses": merge(json!({"200": ok_json("applied", any.clone())}),
                    mutating_errors(&[("400", "not an id"), ("404", "no such calibration"), ("409", "no proposal yet"), ("422", "the proposal is not a usable band"), ("503", "the loop has stopped")]))}},
            "/api/webhooks/deliveries": {"get": {"summary": "The webhook delivery log, newest first", "parameters": page_params(super::limits::MAX_DELIVERIES_LIMIT, 50), "responses": {
                "200": ok_json("a page", any.clone()), "400": error_response("a malformed query"),
                "422": error_response("a limit out of range")
            }}},
            "/api/webhooks/deliveries/{id}/retry": {"post": {"summary": "Send a delivery again (same webhook-id)", "security": [{"bearer": []}],
                "parameters": [id_param()],
                "responses": merge(json!({"200": ok_json("retrying", any.clone())}),
                    mutating_errors(&[("400", "not an id"), ("404", "no such delivery"), ("409", "its endpoint is disabled or gone")]))}},
            "/api/loop/start": {"post": {"summary": "Re-arm a stopped real-time loop: the card's self-check again, then a new loop, idle at 0 V (trips stay latched until this request)", "security": [{"bearer": []}],
                "responses": merge(json!({"200": ok_json("the loop runs again, idle at 0 V; the card's self-check", any.clone())}),
                    mutating_errors(&[("409", "the loop is already running, or a re-arm is under way"), ("503", "the card failed its self-check (the loop stays stopped), or the daemon is shutting down")]))}},
            "/api/openapi.json": {"get": {"summary": "This document", "responses": {"200": ok_json("OpenAPI 3.1", any.clone())}}},
            "/api/asyncapi.json": {"get": {"summary": "The WebSocket /ws's frames", "responses": {"200": ok_json("AsyncAPI 3.0", any.clone())}}},
            "/api/asyncapi-bus.json": {"get": {"summary": "The lab bus's messages ([nats]): subjects, headers, payloads", "responses": {"200": ok_json("AsyncAPI 3.0", any.clone())}}},
            "/metrics": {"get": {"summary": "Prometheus metrics (among them the gauges motorlab_alarms_open, motorlab_alarms_unacknowledged and motorlab_alarms_shelved)", "responses": {
                "200": {"description": "text format 0.0.4", "content": {"text/plain": {"schema": {"type": "string"}}}}
            }}}
        }
    });
    // Issue 15: the alarm log, acknowledgement, shelving.
    const STORAGE: &str =
        "the storage cannot take the change (a full disk): nothing changed (storage_unavailable)";
    let schemas = &mut doc["components"]["schemas"];
    schemas["AlarmRecord"] = alarm_record();
    schemas["AlarmDetail"] = {
        let mut fields = alarm_record_fields();
        fields["context"] = all_required(json!({
            "from_unix_ms": {"type": "number", "description": "alarm_context_s before the raise"},
            "to_unix_ms": {"type": "number", "description": "alarm_context_s after the condition ended (cleared_unix_ms), or after now while it holds"},
            "samples": {"type": "string", "description": "/api/samples?from_unix_ms=…&to_unix_ms=… of that range"}
        }));
        let mut schema = all_required(fields);
        schema["description"] = json!(
            "An alarm record with the range of samples around it ([storage] alarm_context_s before and after)."
        );
        schema
    };
    schemas["AlarmPage"] = all_required(json!({
        "items": {"type": "array", "items": {"$ref": "#/components/schemas/AlarmRecord"}},
        "total": {"type": "integer", "minimum": 0},
        "limit": {"type": "integer", "minimum": 1},
        "offset": {"type": "integer", "minimum": 0}
    }));
    schemas["Shelving"] = shelving();
    schemas["AckRequest"] = {
        let mut schema = closed(
            &["by"],
            json!({
                "by": text_field(MAX_BY_CHARS as u32, true, "who acknowledges: 1 to 64 characters after trimming white space, none of them a control character (422 naming by otherwise)"),
            "comment": {"type": ["string", "null"], "pattern": text_pattern(MAX_COMMENT_CHARS as u32, true, false), "description": "at most 1000 characters after trimming white space (422 naming comment otherwise); empty or null: none"}
            }),
        );
        schema["description"] = json!("Who acknowledges, and why.");
        schema
    };
    schemas["ShelveRequest"] = {
        let mut schema = closed(
            &["by", "reason"],
            json!({
                "for_s": {"type": ["number", "null"], "exclusiveMinimum": 0, "maximum": MAX_SHELVE_S, "description": "shelve for this long (s), at most 7 days"},
                "until_unix_ms": {"type": ["number", "null"], "description": "shelve until then (Unix ms): in the future, at most 7 days ahead (422 naming until_unix_ms otherwise)"},
                "by": text_field(MAX_BY_CHARS as u32, true, "who shelves: 1 to 64 characters after trimming white space, none of them a control character (422 naming by otherwise)"),
            "reason": text_field(MAX_COMMENT_CHARS as u32, false, "why: 1 to 1000 characters after trimming white space (422 naming reason otherwise)")
            }),
        );
        // Exactly one of for_s and until_unix_ms (a null one is not given): 422
        // naming for_s otherwise.
        schema["oneOf"] = json!([
            {"required": ["for_s"], "properties": {"for_s": {"type": "number"}, "until_unix_ms": {"type": "null"}}},
            {"required": ["until_unix_ms"], "properties": {"until_unix_ms": {"type": "number"}, "for_s": {"type": "null"}}}
        ]);
        schema["description"] = json!(
            "Shelve the alarms for for_s seconds or until until_unix_ms (exactly one of them), saying who and why. A new shelving replaces the one in force."
        );
        schema
    };
    schemas["AlreadyAcknowledged"] = {
        let mut schema = all_required(json!({
            "error": {"const": "already_acknowledged"},
            "message": {"type": "string"},
            "field": {"type": "null"},
            "alarm": {"$ref": "#/components/schemas/AlarmRecord"}
        }));
        schema["description"] = json!(
            "The episode was acknowledged before: its record, with the first acknowledgement."
        );
        schema
    };
    let record = || json!({"$ref": "#/components/schemas/AlarmRecord"});
    let shelving_ref = json!({"$ref": "#/components/schemas/Shelving"});
    let ack_body = json!({"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/AckRequest"}}}});
    let paths = &mut doc["paths"];
    paths["/api/alarms"] = json!({"get": {
        "summary": "The alarm log: alarm episodes, newest first (raised_unix_ms, then id, descending)",
        "parameters": [
            {"name": "from_unix_ms", "in": "query", "schema": {"type": "number", "minimum": 0, "maximum": MAX_UNIX_MS},
                "description": "only episodes that overlap [from_unix_ms, to_unix_ms]: raised at or before to_unix_ms, and still open or ended at or after from_unix_ms"},
            {"name": "to_unix_ms", "in": "query", "schema": {"type": "number", "minimum": 0, "maximum": MAX_UNIX_MS}},
            {"name": "state", "in": "query", "schema": {"enum": ["open", "cleared", "interrupted"]}},
            {"name": "acknowledged", "in": "query", "schema": {"type": "boolean"}},
            {"name": "experiment_id", "in": "query", "schema": {"type": "integer", "minimum": i64::MIN, "maximum": i64::MAX},
                "description": "only the episodes raised in this experiment (an id that is none selects none)"}
        ],
        "responses": {
            "200": ok_json("a page", json!({"$ref": "#/components/schemas/AlarmPage"})),
            "400": error_response("a malformed query"),
            "422": error_response("an invalid parameter (named by field)")
        }
    }});
    if let (Some(params), Some(page)) = (
        paths["/api/alarms"]["get"]["parameters"].as_array_mut(),
        page_params(MAX_ALARMS_LIMIT, 50).as_array(),
    ) {
        params.extend(page.iter().cloned());
    }
    paths["/api/alarms/{id}"] = json!({"get": {
        "summary": "One alarm episode, with the range of its context samples",
        "parameters": [id_param()],
        "responses": {
            "200": ok_json("the episode", json!({"$ref": "#/components/schemas/AlarmDetail"})),
            "400": error_response("not an id"),
            "404": error_response("no such alarm")
        }
    }});
    paths["/api/alarms/{id}/ack"] = json!({"post": {
        "summary": "Acknowledge an alarm episode (a latched one whose condition ended ends with it)",
        "security": [{"bearer": []}],
        "parameters": [id_param()],
        "requestBody": ack_body.clone(),
        "responses": merge(json!({
            "200": ok_json("acknowledged: its record", record()),
            "409": ok_json("already acknowledged: the first acknowledgement's record", json!({"$ref": "#/components/schemas/AlreadyAcknowledged"}))
        }), mutating_errors(&[("400", "malformed JSON, or not an id"), ("404", "no such alarm"), ("413", "body too large"), ("422", "an invalid by or comment (named by field)"), ("507", STORAGE)]))
    }});
    paths["/api/alarms/ack"] = json!({"post": {
        "summary": "Acknowledge every unacknowledged alarm episode, open or ended, at once",
        "security": [{"bearer": []}],
        "requestBody": ack_body,
        "responses": merge(json!({
            "200": ok_json("the episodes acknowledged (none when there were none)", all_required(json!({
                "acknowledged": {"type": "array", "items": record()}})))
        }), mutating_errors(&[("400", "malformed JSON"), ("413", "body too large"), ("422", "an invalid by or comment (named by field)"), ("507", STORAGE)]))
    }});
    paths["/api/shelve"] = json!({
        "get": {"summary": "The shelving in force", "responses": {
            "200": ok_json("the shelving, or null", all_required(json!({"shelving": shelving_or_null()})))
        }},
        "post": {"summary": "Shelve the alarms: still detected, logged and streamed, but no alarm webhooks for the episodes raised meanwhile; replaces the shelving in force; ends by itself at until_unix_ms",
            "security": [{"bearer": []}],
            "requestBody": {"required": true, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/ShelveRequest"}}}},
            "responses": merge(json!({"200": ok_json("shelved", shelving_ref.clone())}),
                mutating_errors(&[("400", "malformed JSON"), ("413", "body too large"), ("422", "both or neither of for_s and until_unix_ms, a duration out of range, an until_unix_ms in the past or more than 7 days ahead, an invalid by or reason (named by field)"), ("507", STORAGE)]))},
        "delete": {"summary": "End the shelving", "security": [{"bearer": []}],
            "responses": merge(json!({"200": ok_json("the shelving ended", all_required(json!({"ended": shelving_ref}))) }),
                mutating_errors(&[("404", "nothing is shelved"), ("507", STORAGE)]))}
    });
    // GET /api/status: what issue 15 adds to it (the rest stays undescribed).
    doc["paths"]["/api/status"]["get"]["responses"]["200"] = ok_json(
        "status",
        json!({
            "type": "object",
            "required": ["alarm_log", "shelving"],
            "properties": {
                "alarm_log": all_required(json!({
                    "open": {"type": "integer", "minimum": 0, "description": "alarm episodes open (latched ones awaiting their acknowledgement included)"},
                    "unacknowledged": {"type": "integer", "minimum": 0, "description": "alarm episodes not acknowledged, open or ended"},
                    "unwritten": {"type": "integer", "minimum": 0, "description": "episodes (or changes to them) waiting in memory for the storage (a full disk)"}
                })),
                "shelving": shelving_or_null()
            }
        }),
    );
    doc["webhooks"] = webhooks();
    // Every path, the dashboard's too, refuses a Host that is not the daemon's
    // (crate::http::access: DNS rebinding).
    if let Some(paths) = doc["paths"].as_object_mut() {
        for ops in paths.values_mut().filter_map(Value::as_object_mut) {
            for op in ops.values_mut() {
                if let Some(r) = op["responses"].as_object_mut() {
                    r.insert(
                        "421".into(),
                        error_response(
                            "a Host that is not this daemon's (localhost, 127.0.0.1, [::1], its listen address, server.allowed_hosts)",
                        ),
                    );
                }
            }
        }
    }
    doc
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_webhook_for_every_event_type() {
        let doc = document(
            "0",
            Limits {
                period_s: 0.005,
                max_voltage_v: 10.0,
            },
        );
        let webhooks = doc["webhooks"].as_object().unwrap();
        let mut documented: Vec<&str> = webhooks.keys().map(String::as_str).collect();
        documented.sort_unstable();
        let mut events = motorlab_config::WEBHOOK_EVENTS.to_vec();
        events.sort_unstable();
        assert_eq!(documented, events);
        for (name, item) in webhooks {
            let body = &item["post"]["requestBody"]["content"]["application/json"]["schema"];
            assert_eq!(body["properties"]["type"]["const"], name.as_str());
            assert_eq!(body["additionalProperties"], false);
        }
    }
}
