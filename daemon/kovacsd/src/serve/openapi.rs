//! The OpenAPI 3.1 description of the HTTP API, served at `/api/openapi.json`. Written by
//! hand (the API is small and its shapes are plain); a test checks that it names every route
//! the router serves, and nothing else.

use super::assets::ASSETS;
use serde_json::{Value, json};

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

fn control(summary: &str, ok: &str) -> Value {
    json!({
        "summary": summary,
        "security": [{"bearer": []}],
        "parameters": [run_id_param()],
        "responses": {
            "200": json_response(ok, schema_ref("Run")),
            "401": error_response("missing or wrong token"),
            "404": error_response("no such run"),
            "409": error_response("not possible in the run's state")
        }
    })
}

fn nullable(t: &str) -> Value {
    json!({"type": [t, "null"]})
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
                token; control endpoints need `Authorization: Bearer <token>`. Every error is \
                JSON: {\"error\": message, \"status\": code}."
        },
        "components": {
            "securitySchemes": {"bearer": {"type": "http", "scheme": "bearer"}},
            "schemas": {
                "Error": {"type": "object", "required": ["error", "status"], "properties": {
                    "error": {"type": "string"}, "status": {"type": "integer"}}},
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
                    "latest_t": nullable("number")}},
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
                "Submit": {"type": "object", "description": "exactly one of the two",
                    "properties": {
                        "protocol": {"type": "string", "description": "a name from /api/protocols"},
                        "protocol_toml": {"type": "string", "description": "a protocol file's text"}}},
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
                    "recovery": {"type": "object", "description": "after a crash: what recovery did"}}},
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
                    "setpoint": {"type": "array", "items": {"type": "array", "prefixItems": [
                        {"type": "number"}, {"type": "number"}]}}}},
                "LogLine": {"type": "object", "properties": {
                    "level": {"type": "string"}, "target": {"type": "string"},
                    "message": {"type": "string"}, "time": {"type": "string", "format": "date-time"}}}
            }
        },
        "paths": {
            "/api/openapi.json": {"get": {"summary": "this document",
                "responses": {"200": {"description": "OpenAPI 3.1", "content": {"application/json": {}}}}}},
            "/api/status": {"get": {"summary": "the rig, the health of each instrument, the live state",
                "responses": {"200": json_response("status", schema_ref("Status"))}}},
            "/api/protocols": {"get": {"summary": "the named protocols a run may be submitted with",
                "responses": {"200": json_response("protocols", json!({"type": "array", "items": schema_ref("Protocol")}))}}},
            "/api/runs": {
                "get": {"summary": "every run, newest first (history survives restarts)",
                    "responses": {"200": json_response("runs", json!({"type": "array", "items": schema_ref("Run")}))}},
                "post": {"summary": "queue a run of a named protocol or of a protocol file's text",
                    "security": [{"bearer": []}],
                    "requestBody": {"required": true, "content": {"application/json": {"schema": schema_ref("Submit")}}},
                    "responses": {
                        "201": json_response("queued", schema_ref("Run")),
                        "400": error_response("malformed JSON, or a protocol that does not parse or validate (the message names the field)"),
                        "401": error_response("missing or wrong token"),
                        "404": error_response("unknown protocol name (the message lists the known ones)"),
                        "413": error_response("body over 256 KiB")}}},
            "/api/runs/{id}": {
                "get": {"summary": "one run", "parameters": [run_id_param()],
                    "responses": {"200": json_response("run", schema_ref("Run")), "404": error_response("no such run")}},
                "delete": control("cancel a queued run, or abort a running one", "cancelled or aborting")},
            "/api/runs/{id}/pause": {"post": control("pause at the next step boundary (the shaker is stopped there)", "pausing")},
            "/api/runs/{id}/resume": {"post": control("go on after a pause", "running")},
            "/api/runs/{id}/abort": {"post": control("abort: every shaker stopped, the recording finished, the run marked aborted", "aborting")},
            "/api/runs/{id}/results.json": {"get": {"summary": "the results of a finished run", "parameters": [run_id_param()],
                "responses": {"200": {"description": "results.json", "content": {"application/json": {}}}, "404": error_response("none")}}},
            "/api/runs/{id}/recording.mcap": {"get": {"summary": "the run's MCAP recording", "parameters": [run_id_param()],
                "responses": {"200": {"description": "MCAP", "content": {"application/octet-stream": {}}}, "404": error_response("none")}}},
            "/api/runs/{id}/curves": {"get": {"summary": "the curves so far, decimated (min/max per bucket)",
                "parameters": [run_id_param(), {"name": "points", "in": "query", "schema": {"type": "integer", "minimum": 10, "maximum": 20000, "default": 1000}}],
                "responses": {"200": json_response("curves", schema_ref("Curves")), "404": error_response("no such run")}}},
            "/api/runs/{id}/table": {"get": {"summary": "the Kovacs rows so far", "parameters": [run_id_param()],
                "responses": {"200": json_response("rows", json!({"type": "array", "items": schema_ref("Row")})), "404": error_response("no such run")}}},
            "/api/events": {"get": {"summary": "server-sent events: live (LIVE, at most 10/s), run (RUN on a status change), row ({run_id} and a Row), curve ({run_id, name}), log (LogLine)",
                "responses": {"200": {"description": "an event stream", "content": {"text/event-stream": {}}}}}},
            "/api/logs": {"get": {"summary": "the last n log lines",
                "parameters": [{"name": "n", "in": "query", "schema": {"type": "integer", "minimum": 1, "default": 200}}],
                "responses": {"200": json_response("lines", json!({"type": "array", "items": schema_ref("LogLine")}))}}}
        }
    });
    let paths = doc["paths"].as_object_mut().expect("paths is an object");
    for asset in ASSETS {
        let media = asset
            .content_type
            .split(';')
            .next()
            .unwrap_or(asset.content_type);
        paths.insert(
            asset.path.to_string(),
            json!({"get": {"summary": "a file of the panel",
                "responses": {"200": {"description": asset.path, "content": {media: {}}}}}}),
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
