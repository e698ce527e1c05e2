//! The OpenAPI 3 document of the API, served at `/api/v1/openapi.json`. Written by hand next to the
//! router; a test walks every path and method listed here against the router.

use serde_json::{Value, json};

fn param(name: &str, location: &str, description: &str, schema: Value) -> Value {
    json!({ "name": name, "in": location, "required": location == "path", "description": description, "schema": schema })
}

fn robot_id() -> Value {
    param("id", "path", "Robot id.", json!({ "type": "string", "pattern": "^[A-Za-z0-9_-]{1,32}$" }))
}

fn errors(codes: &[&str]) -> serde_json::Map<String, Value> {
    let mut m = serde_json::Map::new();
    for c in codes {
        let description = match *c {
            "400" => "Bad query parameter or body.",
            "401" => "Missing bearer token.",
            "403" => "Wrong token, or uploads disabled (no token configured).",
            "404" => "Unknown robot, merged map or ground truth.",
            "413" => "Body larger than `[api] max_upload_bytes`.",
            "503" => "The store cannot be opened.",
            _ => "Error.",
        };
        m.insert(
            (*c).into(),
            json!({ "description": description, "content": { "application/json": { "schema": { "$ref": "#/components/schemas/Error" } } } }),
        );
    }
    m
}

fn op(summary: &str, params: Vec<Value>, ok: Value, codes: &[&str]) -> Value {
    let mut responses = errors(codes);
    responses.insert("200".into(), ok);
    json!({ "summary": summary, "parameters": params, "responses": responses })
}

fn json_ok(description: &str) -> Value {
    json!({ "description": description, "content": { "application/json": { "schema": { "type": "object" } } } })
}

fn format_param(choices: &[&str]) -> Value {
    param(
        "format",
        "query",
        &format!("Response format (default {}).", choices[0]),
        json!({ "type": "string", "enum": choices, "default": choices[0] }),
    )
}

fn source_param() -> Value {
    param(
        "source",
        "query",
        "`stream`: the agent's keyframe poses placed through T_world_odom of their epoch (falls back to the snapshot's keyframes when the store has none); `optimised`: the snapshot's optimised keyframe poses.",
        json!({ "type": "string", "enum": ["stream", "optimised"], "default": "optimised" }),
    )
}

/// The document.
pub fn document() -> Value {
    let tum_or_json = |d: &str| {
        json!({ "description": d, "content": {
            "application/json": { "schema": { "type": "object" } },
            "text/plain": { "schema": { "type": "string", "description": "TUM: `timestamp tx ty tz qx qy qz qw` per line, `#` comments." } }
        } })
    };
    let paths = json!({
        "/healthz": { "get": op("Health: the store answers a read and, on a running server, the ingest thread runs and its last transaction committed (`store`, `ingest`). 503 when either fails.", vec![], json_ok("Healthy."), &["503"]) },
        "/metrics": { "get": op("Prometheus metrics: keyframes, link bytes and rejections by reason, loops, graph version, optimisation time.", vec![],
            json!({ "description": "Prometheus text exposition format 0.0.4.", "content": { "text/plain": { "schema": { "type": "string" } } } }), &["503"]) },
        "/": { "get": op("The web viewer (HTML; polls the API every second).", vec![],
            json!({ "description": "HTML page.", "content": { "text/html": { "schema": { "type": "string" } } } }), &[]) },
        "/viewer.js": { "get": op("Viewer script.", vec![], json!({ "description": "JavaScript.", "content": { "text/javascript": { "schema": { "type": "string" } } } }), &[]) },
        "/viewer.css": { "get": op("Viewer style sheet.", vec![], json!({ "description": "CSS.", "content": { "text/css": { "schema": { "type": "string" } } } }), &[]) },
        "/api/v1/openapi.json": { "get": op("This document.", vec![], json_ok("OpenAPI 3 document."), &[]) },
        "/api/v1/robots": { "get": op("Every known robot: connected or disconnected, last seen, epochs, keyframes, merged map, latest pose, ground truth, link counters.",
            vec![], json_ok("`{ server_time_ms, graph_version, robots: [...] }`."), &["400", "503"]) },
        "/api/v1/robots/{id}": { "get": op("One robot's status (as in /api/v1/robots).", vec![robot_id()], json_ok("Robot status."), &["400", "404", "503"]) },
        "/api/v1/robots/{id}/trajectory": { "get": op("A robot's trajectory T_world_cam (or T_odom_cam).", vec![
            robot_id(),
            format_param(&["json", "tum"]),
            param("frame", "query", "`world`: the merged map's frame (epochs not yet in a map are left out and listed in `unplaced_epochs`); `odom`: each epoch's own frame.", json!({ "type": "string", "enum": ["world", "odom"], "default": "world" })),
            source_param(),
            param("epoch", "query", "Only this epoch.", json!({ "type": "integer", "minimum": 0 })),
        ], tum_or_json("Trajectory: JSON `{ robot, frame, source, graph_version, unplaced_epochs, poses: [{ stamp, epoch, seq, t, q, merged_map }] }` or TUM text."), &["400", "404", "503"]) },
        "/api/v1/robots/{id}/groundtruth": {
            "get": op("A robot's ground truth (from the fleet file's dataset folder, or uploaded).", vec![robot_id(), format_param(&["json", "tum"])],
                tum_or_json("Ground truth T_world_cam."), &["400", "404", "503"]),
            "put": {
                "summary": "Upload a robot's ground truth (TUM text); replaces the one held. Needs `Authorization: Bearer <token>`.",
                "security": [{ "bearer": [] }],
                "parameters": [robot_id()],
                "requestBody": { "required": true, "content": { "text/plain": { "schema": { "type": "string" } } } },
                "responses": {
                    "200": json_ok("`{ robot, poses, first_stamp, last_stamp }`."),
                    "400": { "description": "Malformed TUM text: `line` is the 1-based line.", "content": { "application/json": { "schema": { "$ref": "#/components/schemas/TumError" } } } },
                    "401": errors(&["401"])["401"], "403": errors(&["403"])["403"], "404": errors(&["404"])["404"], "413": errors(&["413"])["413"]
                }
            }
        },
        "/api/v1/map": { "get": op("The merged maps' points (voxel-downsampled by the mapper; `voxel` re-downsamples to the centroid per voxel, robot and merged map).", vec![
            format_param(&["json", "ply"]),
            param("voxel", "query", "Voxel size in metres (> 0).", json!({ "type": "number", "exclusiveMinimum": 0 })),
            param("robot", "query", "Comma-separated robot ids whose points to keep.", json!({ "type": "string" })),
            param("merged", "query", "Only this merged map, `robot:epoch` of its id map.", json!({ "type": "string" })),
            param("max_points", "query", "At most this many points (every k-th).", json!({ "type": "integer", "minimum": 1 })),
            param("encoding", "query", "PLY encoding.", json!({ "type": "string", "enum": ["binary", "ascii"], "default": "binary" })),
        ], json!({ "description": "JSON `{ graph_version, voxel, total, count, merged_maps, robots, points: [[x,y,z]], merged: [index], robot: [index] }` or PLY (x y z float, red green blue by robot).",
            "content": { "application/json": { "schema": { "type": "object" } }, "application/octet-stream": { "schema": { "type": "string", "format": "binary" } } } }), &["400", "404"]) },
        "/api/v1/loops": { "get": op("Loop closures with their status (accepted, pending, rejected_consistency, rejected_graph) and end positions when both ends share a merged map.",
            vec![], json_ok("`{ graph_version, loops: [...] }`."), &["400"]) },
        "/api/v1/graph": { "get": op("Pose-graph statistics, graph version, maps and merged maps.", vec![], json_ok("Graph statistics."), &["400"]) },
        "/api/v1/ate": { "get": op("ATE per robot (own alignment), joint per merged map, and for the fleet when all robots share one merged map; evo's APE definitions (rmse, mean, median, std, min, max, pairs).", vec![
            param("align", "query", "Alignment of the estimate to the ground truth.", json!({ "type": "string", "enum": ["se3", "sim3", "none"], "default": "se3" })),
            param("max_diff", "query", "Largest timestamp difference for association, seconds.", json!({ "type": "number", "minimum": 0, "default": 0.01 })),
            source_param(),
            format_param(&["json", "text"]),
        ], json!({ "description": "ATE table (JSON, or the text table the demo prints).", "content": {
            "application/json": { "schema": { "type": "object" } }, "text/plain": { "schema": { "type": "string" } } } }), &["400", "503"]) },
    });
    json!({
        "openapi": "3.0.3",
        "info": {
            "title": "AcousticFusion fleet SLAM server",
            "version": env!("CARGO_PKG_VERSION"),
            "description": "Robots, trajectories, merged map, loops, pose graph and accuracy of the fleet. Poses are `{ t: [x, y, z], q: [qx, qy, qz, qw] }`, T_a_b mapping frame b into frame a; merged maps are named `robot:epoch` after their id map.",
        },
        "paths": paths,
        "components": {
            "securitySchemes": { "bearer": { "type": "http", "scheme": "bearer" } },
            "schemas": {
                "Error": {
                    "type": "object",
                    "required": ["error", "detail"],
                    "properties": { "error": { "type": "string" }, "detail": { "type": "string" } },
                },
                "TumError": {
                    "type": "object",
                    "required": ["error", "detail"],
                    "properties": { "error": { "type": "string", "enum": ["bad_tum"] }, "detail": { "type": "string" }, "line": { "type": "integer" } },
                },
            },
        },
    })
}
