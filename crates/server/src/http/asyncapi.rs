//! `GET /api/asyncapi.json`: the WebSocket stream (`/ws`) described in AsyncAPI
//! 3.0, the counterpart of [`super::openapi`] for the REST API.
//!
//! The key decision: **written out by hand next to the frame types it describes
//! ([`crate::frames`]), every object closed (`additionalProperties: false`) and its
//! fields required**, so that the document is a contract a test can hold the daemon
//! to: `crates/server/tests/asyncapi.rs` has the official AsyncAPI parser check the
//! document, then checks every frame a daemon sends, of every type, against the
//! schema of its message; a frame with a field the document does not list fails
//! it. Only fields some frames of a type lack (a gap's `missed_frames`, a
//! closing's `closed_by`, a held clearing's `latched`) are optional.

use serde_json::{Value, json};

use super::schemas::{
    ALARM_OPTIONAL, alarm_fields, alarm_record, band, closed as object, frame, mode,
    raises_in_force, samples_frame, shelving_or_null,
};

/// The message of a frame type (or a bus message's), in `components.messages`.
pub(super) fn message(kind: &str, schema: &str, summary: &str) -> Value {
    json!({
        "name": kind,
        "title": kind,
        "summary": summary,
        "contentType": "application/json",
        "payload": {"$ref": format!("#/components/schemas/{schema}")}
    })
}

/// The document.
pub fn document(version: &str) -> Value {
    let tick = json!({"type": "integer", "minimum": 0});
    let id_or_null = json!({"type": ["integer", "null"], "minimum": 1});

    let samples = samples_frame();
    let alarm = frame("alarm", &ALARM_OPTIONAL, alarm_fields());
    let shelving_or_null = shelving_or_null();
    let hello = frame(
        "hello",
        &[],
        json!({
            "version": {"type": "string"},
            "period_s": {"type": "number", "exclusiveMinimum": 0},
            "band": band(),
            "mode": mode(),
            "experiment_id": id_or_null,
            "backfill_s": {"type": "number", "minimum": 0},
            "alarms": {
                "description": "The alarms raised when the connection began, latched episodes awaiting their acknowledgement included: their raise frames, without the type (added).",
                "type": "array",
                "items": raises_in_force()
            },
            "shelving": shelving_or_null.clone()
        }),
    );
    let experiment = frame(
        "experiment",
        &[],
        json!({
            "id": {"type": "integer", "minimum": 1},
            "state": {"enum": ["queued", "running", "finished", "stopped", "failed", "interrupted", "not_run"]}
        }),
    );
    let gap = frame(
        "gap",
        &["missed_frames"],
        json!({
            "from_tick": tick,
            "to_tick": tick,
            "missed": tick,
            "missed_frames": {"description": "Only when this client fell behind: the frames it lost.", "type": "integer", "minimum": 1},
            "reason": {"enum": ["older than the backfill kept", "this client fell behind"]}
        }),
    );
    let stopped = frame(
        "stopped",
        &[],
        json!({
            "reason": {"type": "string"},
            "fault": {"description": "A fault (deadman, card, over-speed, panic), not an orderly stop.", "type": "boolean"},
            "severity": {"enum": ["info", "error"]}
        }),
    );

    let alarm_acknowledged = frame("alarm_acknowledged", &[], json!({"alarm": alarm_record()}));
    let alarm_diagnosed = frame("alarm_diagnosed", &[], json!({"alarm": alarm_record()}));
    let shelving = frame("shelving", &[], json!({"shelving": shelving_or_null}));

    let messages = [
        (
            "hello",
            "Hello",
            "The first frame: version, loop period, band, mode.",
        ),
        (
            "samples",
            "Samples",
            "Consecutive loop ticks, a column per quantity (backfill, then live).",
        ),
        (
            "alarm",
            "Alarm",
            "An alarm raised, cleared, or latched (its condition ended, held until acknowledged).",
        ),
        (
            "alarm_acknowledged",
            "AlarmAcknowledged",
            "An alarm episode acknowledged: its record in the alarm log (one frame per episode of a bulk acknowledgement).",
        ),
        (
            "shelving",
            "Shelving",
            "Alarms shelved (started or replaced), or unshelved (ended or expired: null).",
        ),
        (
            "alarm_diagnosed",
            "AlarmDiagnosed",
            "A residual alarm episode diagnosed (kind, target, onset, size, confidence), once the samples after its raise are in: its record in the alarm log.",
        ),
        ("experiment", "Experiment", "An experiment changed state."),
        ("gap", "Gap", "Ticks this client will not get."),
        ("stopped", "Stopped", "The real-time loop stopped."),
    ];
    let refs: Vec<Value> = messages
        .iter()
        .map(|(k, _, _)| json!({"$ref": format!("#/channels/stream/messages/{k}")}))
        .collect();
    json!({
        "asyncapi": "3.0.0",
        "info": {
            "title": "motorlab live stream",
            "version": version,
            "description": "The daemon's WebSocket /ws: JSON text frames, one message per frame, told apart by `type`: hello, samples, alarm, alarm_acknowledged, alarm_diagnosed, shelving, experiment, gap, stopped. On connect a client gets hello, then a backfill (samples, with a gap first when ?since_tick asks for more than is kept), then live frames. Compatibility is additive: fields may be added, none is removed or renamed. The REST API is described in /api/openapi.json, the lab bus ([nats]) in /api/asyncapi-bus.json; the same Host and Origin rules apply."
        },
        "defaultContentType": "application/json",
        "channels": {
            "stream": {
                "address": "/ws",
                "title": "The live stream",
                "messages": messages.iter().map(|(k, _, _)| {
                    (k.to_string(), json!({"$ref": format!("#/components/messages/{k}")}))
                }).collect::<serde_json::Map<String, Value>>(),
                "bindings": {
                    "ws": {
                        "method": "GET",
                        "query": object::<&str>(&[], json!({
                            "since_tick": {"description": "Resume from this loop tick (what is still kept of it).", "type": "integer", "minimum": 0}
                        }))
                    }
                }
            }
        },
        "operations": {
            "sendFrames": {
                "action": "send",
                "title": "The daemon streams frames",
                "channel": {"$ref": "#/channels/stream"},
                "messages": refs
            }
        },
        "components": {
            "messages": messages.iter().map(|(k, schema, summary)| {
                (k.to_string(), message(k, schema, summary))
            }).collect::<serde_json::Map<String, Value>>(),
            "schemas": {
                "Hello": hello,
                "Samples": samples,
                "Alarm": alarm,
                "AlarmAcknowledged": alarm_acknowledged,
                "AlarmDiagnosed": alarm_diagnosed,
                "Shelving": shelving,
                "Experiment": experiment,
                "Gap": gap,
                "Stopped": stopped
            }
        }
    })
}

/// Asserts that `doc` has a message for each of `kinds` and of `untyped` and no
/// other, each with a closed payload: whose `type` is its own, or without a
/// `type` for those of `untyped` (the lab bus's command and its reply).
#[cfg(test)]
pub(super) fn assert_messages(doc: &Value, kinds: &[&str], untyped: &[&str]) {
    let messages = doc["components"]["messages"].as_object().unwrap();
    let mut documented: Vec<&str> = messages.keys().map(String::as_str).collect();
    documented.sort_unstable();
    let mut all = [kinds, untyped].concat();
    all.sort_unstable();
    assert_eq!(documented, all);
    for (kind, m) in messages {
        // A payload may be another name for a schema of the document.
        let mut schema = &m["payload"];
        while let Some(r) = schema["$ref"].as_str() {
            schema = doc.pointer(&r[1..]).unwrap();
        }
        if untyped.contains(&kind.as_str()) {
            assert!(schema["properties"]["type"].is_null(), "{kind}");
        } else {
            assert_eq!(schema["properties"]["type"]["const"], kind.as_str());
        }
        assert_eq!(schema["additionalProperties"], false, "{kind}");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_message_for_every_frame_type() {
        assert_messages(&document("0"), &crate::frames::Frame::TYPES, &[]);
    }
}
