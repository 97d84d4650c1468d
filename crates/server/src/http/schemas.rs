//! The JSON schemas the documents share: an alarm episode ([`alarm_record`]), a
//! shelving, an alarm frame's fields, which are also the `alarm.raised` and
//! `alarm.cleared` webhook data the OpenAPI document describes, the `samples`
//! frame, the webhook events' bodies ([`webhook_events`]), which the lab bus
//! carries as they are, and `POST /api/experiments`' schedule and answers
//! ([`experiment_request`], [`experiment`], [`error`]), which the bus's experiment
//! command takes and replies with.
//!
//! Key decision: a leaf below [`super::openapi`], [`super::asyncapi`] and
//! [`super::asyncapi_bus`], so that each type is described once and the documents
//! cannot disagree about it (nor import each other: a cycle).

use serde_json::{Value, json};

/// A closed object: these properties, those of them required, nothing else.
pub(super) fn closed<S: serde::Serialize>(required: &[S], properties: Value) -> Value {
    json!({"type": "object", "required": required, "properties": properties,
        "additionalProperties": false})
}

/// A closed object whose properties are all required.
pub(super) fn all_required(properties: Value) -> Value {
    required_but(&[], properties)
}

/// A closed object whose properties are all required but `optional`.
pub(super) fn required_but(optional: &[&str], properties: Value) -> Value {
    let required: Vec<String> = properties
        .as_object()
        .into_iter()
        .flat_map(|p| p.keys())
        .filter(|k| !optional.contains(&k.as_str()))
        .cloned()
        .collect();
    closed(&required, properties)
}

/// A message told apart by its `type` (a WebSocket frame, a bus message): its
/// `type` and its fields, all of them required but `optional`.
pub(super) fn frame(kind: &str, optional: &[&str], fields: Value) -> Value {
    let mut properties = json!({"type": {"const": kind}});
    if let (Some(p), Some(f)) = (properties.as_object_mut(), fields.as_object()) {
        p.extend(f.clone());
    }
    required_but(optional, properties)
}

/// The band in force (rad/s).
pub(super) fn band() -> Value {
    let number = json!({"type": "number"});
    closed(
        &["lower", "upper"],
        json!({"lower": number, "upper": number}),
    )
}

/// What the daemon is doing (`crate::model::Mode`).
pub(super) fn mode() -> Value {
    json!({"enum": ["idle", "monitoring", "experiment", "stopped"]})
}

/// The WebSocket's `samples` frame: consecutive loop ticks, a column per quantity.
/// Also the bus's samples with `[nats] samples = "full"`.
pub(super) fn samples_frame() -> Value {
    let tick = json!({"type": "integer", "minimum": 0});
    let id_or_null = json!({"type": ["integer", "null"], "minimum": 1});
    // NaN (an invalid measurement) is sent as null.
    let column = json!({"type": "array", "items": {"type": ["number", "null"]}});
    frame(
        "samples",
        &[],
        json!({
            "experiment_id": id_or_null,
            "first_tick": tick,
            "unix_ms": {"type": "number"},
            "t_s": column,
            "u_v": column,
            "y": column,
            "y_hat": column,
            "r": column,
            "alarm": {"type": "array", "items": {"enum": [0, 1]}}
        }),
    )
}

/// The fields of an alarm episode as the alarm log keeps it (`AlarmRecord`).
pub(super) fn alarm_record_fields() -> Value {
    let ms = json!({"type": "number", "description": "Unix ms"});
    let ms_or_null = json!({"type": ["number", "null"], "description": "Unix ms"});
    json!({
        "id": {"type": "integer", "minimum": 1},
        "kind": {"enum": ["residual", "measurement_invalid"]},
        "detector": {"description": "The detector that raised it: band (the paper's threshold band on the residual), validity (the measurement-invalid alarm) or the name of a [[detectors]] entry (a CUSUM, a ramp GLR).", "type": "string", "pattern": "^[A-Za-z0-9_-]{1,32}$"},
        "state": {"description": "open until the episode ends; cleared once it ended (its condition cleared, it was closed by a reset or a shutdown, or a latched one was acknowledged after its condition ended); interrupted when the daemon died while it was open (closed at the next start, closed_by restart). A latched episode whose condition ended but which is not yet acknowledged is open, with cleared_unix_ms set.",
            "enum": ["open", "cleared", "interrupted"]},
        "side": {"description": "For a residual raise, the side of the band it left; else null.", "enum": ["upper", "lower", null]},
        "experiment_id": {"type": ["integer", "null"], "minimum": 1},
        "band": {"description": "The band in force at the raise (rad/s).",
            "type": "object", "required": ["lower", "upper"], "additionalProperties": false,
            "properties": {"lower": {"type": "number"}, "upper": {"type": "number"}}},
        "raised_tick": {"description": "The loop tick of the raise.", "type": "integer", "minimum": 0},
        "raised_unix_ms": ms,
        "residual_at_raise": {"description": "rad/s; null when it was not a number.", "type": ["number", "null"]},
        "peak_abs_r": {"description": "The largest |r| over the episode's raised ticks (so far, while it is open), rad/s; null for measurement_invalid.", "type": ["number", "null"], "minimum": 0},
        "cleared_tick": {"description": "The loop tick at which the condition cleared (the residual came back); null while raised, and for a closing.", "type": ["integer", "null"], "minimum": 0},
        "cleared_unix_ms": {"description": "When the condition ended: its clearing, or its closing (reset, shutdown, restart); null while it holds.", "type": ["number", "null"]},
        "closed_by": {"description": "Set when no clearing ended the condition: a reset of the detector (a new band, an experiment's start), the daemon's shutdown, or its next start after it died.", "enum": ["reset", "shutdown", "restart", null]},
        "ended_unix_ms": {"description": "When the episode ended; null while it is open. For a latched episode, the acknowledgement that released it.", "type": ["number", "null"]},
        "latched": {"description": "[residual] latch was on at the raise: the episode stays open after its condition ends, until it is acknowledged.", "type": "boolean"},
        "shelved": {"description": "Alarms were shelved at the raise: no alarm webhook is sent for this episode.", "type": "boolean"},
        "diagnosis": {"description": "What the alarm looks like, once the samples after its raise are in (1.5 s; see the alarm_diagnosed frame); null before, and for measurement_invalid. With one speed sensor, sensor and actuator faults are told apart only by the shape of the residual's transient: ambiguous when the two fit about equally.",
            "type": ["object", "null"], "additionalProperties": false,
            "required": ["kind", "target", "onset_tick", "onset_unix_ms", "onset_before_raise_s", "onset_s", "magnitude", "slope_per_s", "confidence"],
            "properties": {
                "kind": {"enum": ["abrupt", "incipient", "intermittent", "disconnect", "unknown"]},
                "target": {"enum": ["sensor", "actuator", "ambiguous"]},
                "onset_tick": {"description": "The loop tick the fault began at, as estimated.", "type": "integer", "minimum": 0},
                "onset_unix_ms": {"type": "number", "description": "Unix ms"},
                "onset_before_raise_s": {"description": "How long before the raise the fault began (s).", "type": "number"},
                "onset_s": {"description": "The onset on the alarm's own clock, its t_s: from the experiment's start inside one, from monitoring's start outside (s; may be just below 0 for a fault at an experiment's start). null only in a record diagnosed by a daemon before it was added.", "type": ["number", "null"]},
                "magnitude": {"description": "A step's size: rad/s on the sensor, V on the actuator; null for a ramp or unknown.", "type": ["number", "null"]},
                "slope_per_s": {"description": "A ramp's slope (rad/s or V per s); null otherwise.", "type": ["number", "null"]},
                "confidence": {"type": "number", "minimum": 0, "maximum": 1}
            }},
        "acknowledged": {"type": "boolean"},
        "acknowledged_by": {"type": ["string", "null"]},
        "acknowledged_unix_ms": ms_or_null,
        "comment": {"type": ["string", "null"]}
    })
}

/// `AlarmRecord`: one alarm episode of the alarm log. Also the `alarm` of the
/// WebSocket's `alarm_acknowledged` frame and the data of the `alarm.acknowledged`
/// webhook event.
pub(super) fn alarm_record() -> Value {
    let mut schema = all_required(alarm_record_fields());
    schema["description"] =
        json!("One alarm episode, from its raise to its end (times in Unix ms).");
    schema
}

/// `Shelving`: alarms shelved by whom, why, from when until when. Also in the
/// WebSocket's `hello` and `shelving` frames.
pub(super) fn shelving() -> Value {
    let mut schema = all_required(json!({
        "by": {"type": "string"},
        "reason": {"type": "string"},
        "since_unix_ms": {"type": "number", "description": "Unix ms"},
        "until_unix_ms": {"type": "number", "description": "Unix ms: it ends by itself then"}
    }));
    schema["description"] = json!(
        "Alarms are shelved: still detected, logged and streamed (shelved: true), but no alarm webhook is sent for an episode raised meanwhile. It survives a restart of the daemon."
    );
    schema
}

/// [`shelving`] or null (not shelved): one schema with the object's properties at
/// its top, so that a reader of the document finds them without a `oneOf`.
pub(super) fn shelving_or_null() -> Value {
    let mut schema = shelving();
    schema["type"] = json!(["object", "null"]);
    schema["description"] = json!("The shelving in force; null when alarms are not shelved.");
    schema
}

/// The fields of an alarm frame only some of them carry: a closing's `closed_by`,
/// a held clearing's `latched`.
pub(super) const ALARM_OPTIONAL: [&str; 2] = ["closed_by", "latched"];

/// The raises in force: the alarm frames (without `type`) of the alarms raised
/// now, latched episodes awaiting their acknowledgement included. `hello`'s
/// `alarms`, and the bus status's `open_alarms`.
pub(super) fn raises_in_force() -> Value {
    required_but(&ALARM_OPTIONAL, alarm_fields())
}

/// The alarm frame's fields (without `type`): also those of the raises in force
/// in `hello`, and the data of the `alarm.raised` and `alarm.cleared` webhook
/// events in the OpenAPI document.
pub(super) fn alarm_fields() -> Value {
    let tick_or_null = json!({"type": ["integer", "null"], "minimum": 0});
    let id_or_null = json!({"type": ["integer", "null"], "minimum": 1});
    let number = json!({"type": "number"});
    let number_or_null = json!({"type": ["number", "null"]});
    json!({
        "state": {"description": "raised; cleared (the condition cleared, or the daemon closed the alarm: closed_by); latched: the condition of a latched episode ended (cleared, or closed by a reset) and the episode stays raised until it is acknowledged, when its clearing is sent (latched: true).",
            "enum": ["raised", "cleared", "latched"]},
        "kind": {"enum": ["residual", "measurement_invalid"]},
        "detector": {"description": "The detector that raised it: band (the paper's threshold band on the residual), validity (the measurement-invalid alarm) or the name of a [[detectors]] entry (a CUSUM, a ramp GLR).", "type": "string", "pattern": "^[A-Za-z0-9_-]{1,32}$"},
        "tick": {"description": "The loop tick of the transition; null for a closing. For a raise, the tick of the sample it was raised at: the samples' alarm flag is set from that tick on.", "type": ["integer", "null"], "minimum": 0},
        "experiment_tick": tick_or_null,
        "t_s": number_or_null,
        "side": {"description": "For a residual raise, the side of the band it left.", "enum": ["upper", "lower", null]},
        "residual": number_or_null,
        "experiment_id": id_or_null,
        "unix_ms": number,
        "raised_tick": {"description": "For a clearing, the loop tick of the raise it ends.", "type": ["integer", "null"], "minimum": 0},
        "raised_experiment_id": id_or_null,
        "raised_side": {"description": "For a clearing, the side of the raise it ends.", "enum": ["upper", "lower", null]},
        "closed_by": {"description": "Only for an alarm that no clearing ended, closed by the daemon.", "enum": ["shutdown", "restart", "reset"]},
        "alarm_id": {"description": "The episode in the alarm log (GET /api/alarms/{id}).", "type": "integer", "minimum": 1},
        "shelved": {"description": "Alarms were shelved when this episode was raised: no alarm webhook is sent for it.", "type": "boolean"},
        "latched": {"description": "Only on a clearing held by the latch until its acknowledgement (sent at the acknowledgement).", "const": true}
    })
}

/// The data of an `alarm.raised` (`state` "raised") or `alarm.cleared` (`state`
/// "cleared") webhook event: its alarm frame without `type`. A raise carries
/// neither `closed_by` nor `latched`.
pub(super) fn alarm_event_data(state: &str) -> Value {
    let mut fields = alarm_fields();
    let optional: &[&str] = if state == "raised" {
        if let Some(f) = fields.as_object_mut() {
            for k in ALARM_OPTIONAL {
                f.remove(k);
            }
        }
        &[]
    } else {
        &ALARM_OPTIONAL
    };
    fields["state"] = json!({"const": state});
    if state == "cleared" {
        // The closing at a start of an alarm a daemon from before the alarm log
        // left raised names no episode.
        fields["alarm_id"] = json!({"description": "The episode in the alarm log (GET /api/alarms/{id}); null only for the closing of an alarm raised by a daemon from before the alarm log.",
            "type": ["integer", "null"], "minimum": 1});
    }
    required_but(optional, fields)
}

/// The form of a webhook-id, the bus's `Nats-Msg-Id`.
pub(super) const MSG_ID_PATTERN: &str = "^msg_[0-9a-f]{32}$";

/// An event's body as the webhooks POST it and the bus carries it: its type, when
/// it happened, and its data.
pub(super) fn event_body(name: &str, data: Value) -> Value {
    all_required(json!({
        "type": {"const": name},
        "timestamp": {"type": "string", "format": "date-time",
            "pattern": "^[0-9]{4}-[0-9]{2}-[0-9]{2}T[0-9]{2}:[0-9]{2}:[0-9]{2}\\.[0-9]{3}Z$",
            "description": "When the event happened (RFC 3339, UTC, milliseconds): the same for every attempt"},
        "data": data
    }))
}

/// One event of the outbox: its type, what it says, and its body's schema.
pub(super) struct Event {
    /// `alarm.raised`, …
    pub name: &'static str,
    /// What happened, and when it is (not) sent.
    pub summary: &'static str,
    /// Its body ([`event_body`]).
    pub body: Value,
}

/// The data of `experiment.finished`: how an experiment ended, its scoring.
fn experiment_finished_data() -> Value {
    let score = all_required(json!({
        "period_s": {"type": "number"},
        "ticks": {"type": "integer", "minimum": 0},
        "voltage_v": {"type": "number"},
        "schedule": {"type": "object"},
        "alarms": {"type": "array", "items": {"type": "object"}},
        "faults": {"type": "array", "items": {"type": "object"}},
        "false_alarms": {"type": "integer", "minimum": 0},
        "false_alarm_starts_s": {"type": "array", "items": {"type": "number"}},
        "detectors": {"type": "object",
            "description": "Each [[detectors]] entry's scoring by its name: its alarms with the measurement-invalid ones, the detection of each fault, its false alarms (the fields above are the band's).",
            "additionalProperties": all_required(json!({
                "alarms": {"type": "array", "items": {"type": "object"}},
                "faults": {"type": "array", "items": {"type": "object"}},
                "false_alarms": {"type": "integer", "minimum": 0},
                "false_alarm_starts_s": {"type": "array", "items": {"type": "number"}}
            }))}
    }));
    let fields = json!({
        "id": {"type": "integer", "minimum": 1},
        "state": {"enum": ["finished", "stopped", "failed", "interrupted", "not_run"]},
        "message": {"type": ["string", "null"], "description": "how it ended, when not finished"},
        "score": {"description": "the scoring of a finished run; null otherwise", "oneOf": [score, {"type": "null"}]},
        "closed_by": {"description": "only for an experiment the daemon ended itself: queued at its shutdown (not_run), or left running or queued by a daemon that died (closed at the next start)", "enum": ["shutdown", "restart"]}
    });
    closed(&["id", "state", "message", "score"], fields)
}

/// The webhook events, one per event type of `motorlab_config::WEBHOOK_EVENTS`:
/// the OpenAPI document's `webhooks`, and the lab bus's event messages (the bus
/// carries the same bodies).
pub(super) fn webhook_events() -> Vec<Event> {
    let event = |name, summary, data| Event {
        name,
        summary,
        body: event_body(name, data),
    };
    vec![
        event(
            "alarm.raised",
            "An alarm was raised: its alarm frame without type. None for an episode raised while alarms are shelved.",
            alarm_event_data("raised"),
        ),
        event(
            "alarm.cleared",
            "An alarm cleared, or the daemon closed it (closed_by: a reset, its shutdown, its next start after it died): its alarm frame without type. A latched episode's clearing is sent at its acknowledgement (latched: true). None for an episode raised while alarms are shelved; one raised before the shelving still gets its clearing.",
            alarm_event_data("cleared"),
        ),
        event(
            "alarm.acknowledged",
            "An alarm episode was acknowledged (POST /api/alarms/{id}/ack, or one per episode of POST /api/alarms/ack): its record. None for an episode raised while alarms are shelved.",
            alarm_record(),
        ),
        event(
            "alarm.diagnosed",
            "A residual alarm's diagnosis was made, 1.5 s after its raise (when the samples after it are in): its record, diagnosis set. After the episode's alarm.raised, and possibly after its alarm.cleared. None for an episode raised while alarms are shelved.",
            alarm_record(),
        ),
        event(
            "experiment.finished",
            "An experiment ended, whichever way: exactly one per experiment queued.",
            experiment_finished_data(),
        ),
    ]
}

/// The bounds of this daemon that the documents state: they depend on its
/// configuration, so the documents are built per daemon.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    /// `[loop] period_s`: the shortest experiment is one period.
    pub period_s: f64,
    /// The largest |voltage| an experiment may ask for: `[loop] max_voltage_v`, else
    /// the card's range.
    pub max_voltage_v: f64,
}

/// `Error`: the body of every error answer of the REST API.
pub(super) fn error() -> Value {
    json!({
        "type": "object",
        "required": ["error", "message"],
        "properties": {
            "error": {"type": "string"},
            "message": {"type": "string"},
            "field": {"type": ["string", "null"]}
        }
    })
}

/// One kind of fault: its required keys and their schemas, nothing else.
fn fault_kind(kind: &str, required: &[&str], properties: Value) -> Value {
    let mut props = json!({
        "kind": {"const": kind},
        "target": {"enum": ["sensor", "actuator"]}
    });
    if let (Some(p), Some(extra)) = (props.as_object_mut(), properties.as_object()) {
        p.extend(extra.clone());
    }
    let mut req = vec!["kind", "target"];
    req.extend_from_slice(required);
    json!({"type": "object", "required": req, "properties": props, "additionalProperties": false})
}

/// `Fault`: one fault of a schedule, one schema per kind (the keys each kind takes
/// and needs): with one loose schema for all four, `{"kind": "abrupt", "target":
/// "sensor"}` was valid and refused by the daemon.
pub(super) fn fault() -> Value {
    use motorlab_fdd::limits as L;
    let max_duration = super::limits::MAX_DURATION_S;
    // A fault starts inside the run: before `duration_s`, which the schema cannot
    // relate to; the daemon answers 422 naming the field.
    let start = json!({"type": "number", "minimum": 0, "exclusiveMaximum": max_duration});
    let length = json!({"type": "number", "exclusiveMinimum": 0, "maximum": max_duration});
    let end = json!({"type": ["number", "null"], "exclusiveMinimum": 0, "maximum": max_duration});
    // The bounds of motorlab_fdd::limits. A size's bound depends on its target
    // (rad/s on the sensor, V on the actuator), which the schema cannot relate to:
    // it states the wider one, and the daemon answers 422 naming the field.
    let size_max = L::MAX_SENSOR_OFFSET_RAD_S.max(L::MAX_ACTUATOR_OFFSET_V);
    let slope_max = L::MAX_SENSOR_SLOPE_RAD_S_PER_S.max(L::MAX_ACTUATOR_SLOPE_V_PER_S);
    let size = json!({"type": "number", "minimum": -size_max, "maximum": size_max,
        "description": "rad/s on the sensor (at most 1000), V on the actuator (at most 100); on the actuator, voltage_v plus the faults active at any instant must stay within the output range (422 naming the fault otherwise)"});
    let slope = json!({"type": "number", "minimum": -slope_max, "maximum": slope_max,
        "description": "rad/s per s on the sensor (at most 1000), V per s on the actuator (at most 100)"});
    json!({"oneOf": [
        fault_kind("abrupt", &["start_s", "magnitude"], json!({
            "start_s": start, "end_s": end, "magnitude": size})),
        fault_kind("incipient", &["start_s", "slope_per_s"], json!({
            "start_s": start, "end_s": end, "slope_per_s": slope})),
        fault_kind("intermittent", &["pulses"], json!({
            "pulses": {"type": "array", "minItems": 1, "items": {
                "type": "object",
                "required": ["start_s", "duration_s", "magnitude"],
                "properties": {
                    "start_s": start,
                    "duration_s": length,
                    "magnitude": size
                },
                "additionalProperties": false
            }}})),
        fault_kind("disconnect", &["start_s", "duration_s"], json!({
            "start_s": start, "duration_s": length})),
    ]})
}

/// `ExperimentRequest`: a schedule, the body of `POST /api/experiments` and the
/// payload of the bus's experiment command. Its faults are
/// `#/components/schemas/Fault`: a document that holds it holds [`fault`] under
/// that name.
pub(super) fn experiment_request(limits: Limits) -> Value {
    let max_duration = super::limits::MAX_DURATION_S;
    json!({
        "type": "object",
        "description": "A schedule. Every fault must start before duration_s and end after it starts; the voltage commanded at every instant (voltage_v plus the actuator faults active then) must stay within the card's output range and [loop] max_voltage_v; at most 1000 fault windows (one per fault, one per pulse). The daemon refuses others with 422 naming the field.",
        "required": ["duration_s"],
        "properties": {
            "name": {"type": ["string", "null"], "maxLength": 200},
            "duration_s": {"type": "number", "minimum": limits.period_s, "maximum": max_duration},
            "voltage_v": {"type": ["number", "null"], "minimum": -limits.max_voltage_v, "maximum": limits.max_voltage_v},
            "faults": {"type": "array", "items": {"$ref": "#/components/schemas/Fault"}}
        },
        "additionalProperties": false
    })
}

/// `Experiment`: an experiment as the REST API answers it (`POST
/// /api/experiments`' 201 and the bus command's reply to it included).
pub(super) fn experiment() -> Value {
    json!({
        "type": "object",
        "required": ["id", "state", "schedule", "created_ms", "samples"],
        "properties": {
            "id": {"type": "integer"},
            "name": {"type": ["string", "null"]},
            "state": {"enum": ["queued", "running", "finished", "stopped", "failed", "interrupted", "not_run"]},
            "phase": {"enum": ["resting", "running", null]},
            "position": {"type": ["integer", "null"]},
            "schedule": {"type": "object"},
            "created_ms": {"type": "integer"},
            "started_ms": {"type": ["integer", "null"]},
            "ended_ms": {"type": ["integer", "null"]},
            "message": {"type": ["string", "null"]},
            "score": {"type": ["object", "null"]},
            "samples": {"type": "integer"},
            "links": {"type": "object"}
        }
    })
}
