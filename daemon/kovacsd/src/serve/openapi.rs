//! The OpenAPI 3.1 description of the HTTP API, served at `/api/openapi.json`. Written by
//! hand (the API is small and its shapes are plain); a test checks that it names every route
//! the router serves, and nothing else.

use super::assets::ASSETS;
use super::curves::{DEFAULT_POINTS, MAX_POINTS, MIN_POINTS};
use super::limits::{MAX_BODY, QUEUE_FULL_RETRY_S};
use super::logs::LOG_RING;
use serde_json::{Map, Value, json};

fn run_id_param() -> Value {
    json!({"name": "id", "in": "path", "required": true, "schema": {"type": "string"}})
}

fn error_response(description: &str) -> Value {
    json!({"description": description, "content": {"application/json": {"schema": {"$ref": "#/components/schemas/Error"}}}})
}

fn json_response(description: &str, schema: Value) -> Value {
    json!({"description": description, "content": {"application/json": {"schema": schema}}})
}

fn schema_ref(name: &str) -> Value {
    json!({"$ref": format!("#/components/schemas/{name}")})
}

/// The 401 of a control endpoint, with the challenge every 401 carries.
fn unauthorized() -> Value {
    let mut r = error_response("missing or wrong token");
    r["headers"] = json!({"WWW-Authenticate": {"required": true,
        "description": "Bearer realm=\"kovacsd\", with error=\"invalid_token\" for a wrong token",
        "schema": {"type": "string"}}});
    r
}

/// The answers every operation may give besides its own: a request without `Host` (400) or
/// naming a host or origin the daemon does not answer to (403).
fn with_refusals(mut responses: Value, bad_request: &str) -> Value {
    let r = responses.as_object_mut().expect("responses is an object");
    r.entry("400")
        .or_insert_with(|| error_response(bad_request));
    r.entry("403").or_insert_with(|| {
        error_response("the Host or Origin names a host the daemon does not answer to")
    });
    responses
}

/// A read: its answer, and the refusals any request may get.
fn read(summary: &str, parameters: Value, responses: Value) -> Value {
    let has_query = parameters
        .as_array()
        .is_some_and(|ps| ps.iter().any(|p| p["in"] == "query"));
    let bad_request = if has_query {
        "no Host header, or a query parameter not a whole number within its bounds"
    } else {
        "no Host header"
    };
    json!({"summary": summary, "parameters": parameters,
        "responses": with_refusals(responses, bad_request)})
}

fn control(summary: &str, ok: &str) -> Value {
    json!({
        "summary": summary,
        "security": [{"bearer": []}],
        "parameters": [run_id_param()],
        "responses": with_refusals(json!({
            "200": json_response(ok, schema_ref("Run")),
            "401": unauthorized(),
            "404": error_response("no such run"),
            "409": error_response("not possible in the run's state")
        }), "no Host header")
    })
}

fn nullable(t: &str) -> Value {
    json!({"type": [t, "null"]})
}

/// The request body of `POST /api/runs`: exactly one of the two keys, nothing else.
fn submit_schema() -> Value {
    let one = |key: &str, description: &str| {
        json!({"type": "object", "required": [key], "additionalProperties": false,
            "properties": {key: {"type": "string", "description": description}}})
    };
    json!({"description": "exactly one of the two", "oneOf": [
        one("protocol", "a name from /api/protocols"),
        one("protocol_toml", "a protocol file's text")]})
}

/// The document. The panel's files are listed from [`ASSETS`], so that adding one stays a
/// one-line change there.
pub fn document() -> Value {
    let mut doc = json!({
        "openapi": "3.1.0",
        "info": {
            "title": "kovacsd",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "The Kovacs rig daemon: rig status, a queue of protocol runs, live \
                state over server-sent events, run history and downloads. Reading needs no \
                token; control endpoints need `Authorization: Bearer <token>`. Every refusal is \
                JSON of one shape (Error): {\"error\": message, \"status\": code, \"code\": word, \
                \"field\": the protocol or request field at fault, when one is}. Requests must \
                name an allowed host in Host (and Origin, when sent)."
        },
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "schemas": {
                "Error": {"type": "object", "required": ["error", "status", "code"],
                    "additionalProperties": false, "properties": {
                    "error": {"type": "string", "description": "what is wrong, for people"},
                    "status": {"type": "integer", "minimum": 400, "maximum": 599},
                    "code": {"type": "string", "description": "what is wrong, for programs: e.g. invalid_protocol, unknown_protocol, queue_full, token_required"},
                    "field": {"type": "string", "description": "the protocol field (e.g. gamma_s) or request field (protocol, protocol_toml, n, points) at fault"}}},
                "Instrument": {"type": "object", "properties": {
                    "name": {"enum": ["shaker", "accelerometer", "scope", "trigger", "camera"]},
                    "healthy": {"type": "boolean"}, "detail": {"type": "string"}}},
                "Live": {"type": "object", "properties": {
                    "run_id": nullable("string"),
                    "state": {"enum": ["idle", "running", "paused", "pausing", "aborting"]},
                    "step": nullable("string"),
                    "step_index": nullable("integer"),
                    "realization": nullable("integer"),
                    "realizations": nullable("integer"),
                    "realizations_done": nullable("integer"),
                    "gamma_setpoint": nullable("number"),
                    "gamma_measured": nullable("number"),
                    "latest_t": nullable("number"),
                    "eta": {"type": ["object", "null"], "description": "how far the run is and the time it has left",
                        "properties": {
                        "fraction": {"type": "number", "minimum": 0, "maximum": 1},
                        "elapsed": {"type": "number", "description": "wall seconds since the run started"},
                        "remaining": {"type": ["number", "null"], "description": "wall seconds left; null before a rate or prior exists"},
                        "measured": {"type": "boolean", "description": "remaining comes from the measured rate, not the prior"},
                        "realizations_done": {"type": "integer"}, "realizations": {"type": "integer"}}}}},
                "Status": {"type": "object", "properties": {
                    "rig": {"type": "object", "properties": {
                        "name": {"type": "string"},
                        "kind": {"enum": ["simulated", "lab"]},
                        "instruments": {"type": "array", "items": schema_ref("Instrument")}}},
                    "live": schema_ref("Live")}},
                "Protocol": {"type": "object", "properties": {
                    "name": {"type": "string"},
                    "kind": {"enum": ["kovacs", "step-down", "manifold"]},
                    "description": {"type": "string"}}},
                "Submit": submit_schema(),
                "Run": {"type": "object", "properties": {
                    "id": {"type": "string"},
                    "protocol": {"type": "string"},
                    "kind": {"enum": ["kovacs", "step-down", "manifold"]},
                    "status": {"enum": ["queued", "running", "paused", "finished", "aborted", "failed", "interrupted"]},
                    "submitted": {"type": "string", "format": "date-time"},
                    "started": {"type": ["string", "null"], "format": "date-time"},
                    "ended": {"type": ["string", "null"], "format": "date-time"},
                    "error": nullable("string"),
                    "has_results": {"type": "boolean"},
                    "has_recording": {"type": "boolean"},
                    "rig": {"type": "string"},
                    "recovery": {"type": "object", "description": "after a crash: what recovery did"},
                    "estimate": {"type": "object", "description": "the run's cost, estimated when it was admitted (docs/PROTOCOLS.md)",
                        "required": ["realizations", "rig_seconds_min", "rig_seconds_max", "recording_bytes", "memory_bytes"],
                        "properties": {
                        "realizations": {"type": "integer", "minimum": 1},
                        "rig_seconds_min": {"type": "number"}, "rig_seconds_max": {"type": "number"},
                        "recording_bytes": {"type": "number"}, "memory_bytes": {"type": "number"}}}}},
                "Row": {"type": "object", "properties": {
                    "gamma_w": {"type": "number"}, "t_w": {"type": "number"},
                    "h_min": {"type": "number"}, "h_min_err": {"type": "number"},
                    "t_min": {"type": "number"}, "t_m": nullable("number"),
                    "T_s_star": {"type": "number"}, "switch_mismatch": {"type": "number"},
                    "realizations": {"type": "integer"}}},
                "Curves": {"type": "object", "properties": {
                    "live": {"type": "object", "properties": {
                        "t": {"type": "array", "items": {"type": "number"}},
                        "T": {"type": "array", "items": {"type": "number"}}}},
                    "relaxation": {"type": ["object", "null"], "properties": {
                        "t": {"type": "array"}, "T": {"type": "array"}, "stderr": {"type": "array"}}},
                    "waiting_times": {"type": "array", "items": {"type": "object", "properties": {
                        "gamma_w": {"type": "number"}, "t_w": {"type": "number"}, "t_s_star": {"type": "number"}}}},
                    "kovacs": {"type": "array", "items": {"type": "object", "properties": {
                        "gamma_w": {"type": "number"}, "t": {"type": "array"}, "H": {"type": "array"},
                        "stderr": {"type": "array"}}}},
                    "setpoint": {"type": "array", "description": "[t, Gamma] pairs",
                        "items": {"type": "array", "items": {"type": "number"},
                            "minItems": 2, "maxItems": 2}}}},
                "Layer": {"type": "object", "required": ["frame"], "properties": {
                    "frame": {"type": ["object", "null"], "description": "the last frame with positions of the latest clip; null before the first, and once the run is no longer the active or latest one",
                        "required": ["step", "realization", "index", "t", "width", "height", "diameter", "x", "y"],
                        "properties": {
                            "step": {"type": "string"}, "realization": {"type": "integer", "minimum": 0},
                            "index": {"type": "integer", "minimum": 0}, "t": {"type": "number"},
                            "width": {"type": "number", "description": "m"}, "height": {"type": "number", "description": "m"},
                            "diameter": {"type": "number", "description": "a sphere's, m"},
                            "x": {"type": "array", "items": {"type": "number"}, "description": "centres, m from the view's top-left corner"},
                            "y": {"type": "array", "items": {"type": "number"}}}}}},
                "LogLine": {"type": "object", "properties": {
                    "level": {"type": "string"}, "target": {"type": "string"},
                    "message": {"type": "string"}, "time": {"type": "string", "format": "date-time"}}}
            }
        },
        "paths": {
            "/api/openapi.json": {"get": read("this document", json!([]),
                json!({"200": {"description": "OpenAPI 3.1", "content": {"application/json": {}}}}))},
            "/api/status": {"get": read("the rig, the health of each instrument, the live state", json!([]),
                json!({"200": json_response("status", schema_ref("Status"))}))},
            "/api/protocols": {"get": read("the named protocols a run may be submitted with", json!([]),
                json!({"200": json_response("protocols", json!({"type": "array", "items": schema_ref("Protocol")}))}))},
            "/api/runs": {
                "get": read("every run, newest first (history survives restarts)", json!([]),
                    json!({"200": json_response("runs", json!({"type": "array", "items": schema_ref("Run")}))})),
                "post": {"summary": "queue a run of a named protocol or of a protocol file's text",
                    "security": [{"bearer": []}],
                    "requestBody": {"required": true, "content": {"application/json": {"schema": schema_ref("Submit")}}},
                    "responses": with_refusals(json!({
                        "201": json_response("queued", schema_ref("Run")),
                        "400": error_response("not JSON of the Submit shape, or a protocol that does not parse or validate (field names the protocol's field)"),
                        "401": unauthorized(),
                        "404": error_response("unknown protocol name (the message lists the known ones)"),
                        "408": error_response("the body did not arrive within the body timeout"),
                        "413": error_response(&format!("body over {} KiB", MAX_BODY / 1024)),
                        "415": error_response("the body is not sent as application/json"),
                        "429": {
                            "description": "the queue is full (queue_cap runs wait)",
                            "headers": {"Retry-After": {"required": true,
                                "description": format!("seconds until it is worth trying again ({QUEUE_FULL_RETRY_S})"),
                                "schema": {"type": "string", "pattern": "^[0-9]+$"}}},
                            "content": {"application/json": {"schema": schema_ref("Error")}}},
                        "500": error_response("the run could not be recorded on disk (the daemon's log says why)")}),
                        "no Host header")}},
            "/api/runs/{id}": {
                "get": read("one run", json!([run_id_param()]),
                    json!({"200": json_response("run", schema_ref("Run")), "404": error_response("no such run")})),
                "delete": control("cancel a queued run, or abort a running one", "cancelled or aborting")},
            "/api/runs/{id}/pause": {"post": control("pause at the next step boundary (the shaker is stopped there)", "pausing")},
            "/api/runs/{id}/resume": {"post": control("go on after a pause", "running")},
            "/api/runs/{id}/abort": {"post": control("abort: every shaker stopped, the recording finished, the run marked aborted", "aborting")},
            "/api/runs/{id}/results.json": {"get": read("the results of a finished run", json!([run_id_param()]),
                json!({"200": {"description": "results.json", "content": {"application/json": {}}}, "404": error_response("no such run, or no results")}))},
            "/api/runs/{id}/recording.mcap": {"get": read("the run's MCAP recording", json!([run_id_param()]),
                json!({"200": {"description": "MCAP", "content": {"application/octet-stream": {}}}, "404": error_response("no such run, or no recording")}))},
            "/api/runs/{id}/curves": {"get": read("the curves so far, decimated (min/max per bucket)",
                json!([run_id_param(), {"name": "points", "in": "query", "schema": {"type": "integer", "minimum": MIN_POINTS, "maximum": MAX_POINTS, "default": DEFAULT_POINTS}}]),
                json!({"200": json_response("curves", schema_ref("Curves")), "404": error_response("no such run")}))},
            "/api/runs/{id}/layer": {"get": read("the spheres as last seen: the positions of the latest clip's last frame", json!([run_id_param()]),
                json!({"200": json_response("layer", schema_ref("Layer")), "404": error_response("no such run")}))},
            "/api/runs/{id}/table": {"get": read("the Kovacs rows so far", json!([run_id_param()]),
                json!({"200": json_response("rows", json!({"type": "array", "items": schema_ref("Row")})), "404": error_response("no such run")}))},
            "/api/events": {"get": read("server-sent events: live (LIVE, at most 10/s), run (RUN on a status change), row ({run_id} and a Row), curve ({run_id, name}), log (LogLine)",
                json!([]), json!({"200": {"description": "an event stream", "content": {"text/event-stream": {}}}}))},
            "/api/logs": {"get": read("the last n log lines",
                json!([{"name": "n", "in": "query", "schema": {"type": "integer", "minimum": 1, "maximum": LOG_RING, "default": super::api::DEFAULT_LOG_LINES}}]),
                json!({"200": json_response("lines", json!({"type": "array", "items": schema_ref("LogLine")}))}))}
        }
    });
    let paths = doc["paths"].as_object_mut().expect("paths is an object");
    for asset in ASSETS {
        let media = asset
            .content_type
            .split(';')
            .next()
            .unwrap_or(asset.content_type);
        let mut ok = Map::new();
        ok.insert(
            "200".into(),
            json!({"description": asset.path, "content": {media: {}}}),
        );
        paths.insert(
            asset.path.to_string(),
            json!({"get": read("a file of the panel", json!([]), Value::Object(ok))}),
        );
    }
    doc
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    #[test]
    fn every_route_is_documented_and_nothing_else() {
        let doc = document();
        assert_eq!(doc["openapi"], "3.1.0");
        let documented: BTreeSet<(String, String)> = doc["paths"]
            .as_object()
            .unwrap()
            .iter()
            .flat_map(|(path, ops)| {
                ops.as_object()
                    .unwrap()
                    .keys()
                    .map(move |m| (m.clone(), path.clone()))
            })
            .collect();
        let routed: BTreeSet<(String, String)> = super::super::api::route_table()
            .into_iter()
            .map(|(m, p)| (m.to_string(), p.to_string()))
            .collect();
        let undocumented: Vec<_> = routed.difference(&documented).collect();
        let unrouted: Vec<_> = documented.difference(&routed).collect();
        assert!(
            undocumented.is_empty(),
            "routes missing from the document: {undocumented:?}"
        );
        assert!(
            unrouted.is_empty(),
            "documented but not routed: {unrouted:?}"
        );
        // Every reference resolves.
        let text = doc.to_string();
        for name in text.split("#/components/schemas/").skip(1) {
            let name = name.split('"').next().unwrap();
            assert!(
                doc["components"]["schemas"].get(name).is_some(),
                "dangling $ref {name}"
            );
        }
    }
}
