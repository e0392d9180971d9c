//! The recording's topic tree and the schema of every topic.
//!
//! Low-rate topics are JSON with a permissive JSON Schema: the schema names the message kind
//! and the fields every reader may rely on (`realization` and `step`, required on the topics
//! whose every message has them, see [`Topic::placement`]), and leaves the rest to the
//! producer's `serde` types, which change more often than readers care. Every JSON message is
//! an object (Foxglove reads nothing else); `/log` is Foxglove's own `foxglove.Log`. High-rate topics use
//! the ROS 2 `ros2msg` schema encoding with `cdr` messages (see [`super::cdr`]), which Foxglove,
//! the `mcap` CLI and the Python `mcap-ros2-support` package all decode without help.

use serde_json::json;
use std::fmt;

/// A low-rate topic recorded as JSON, by [`super::Recorder::json`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Topic {
    /// `/protocol/events`: step starts and ends, aborts, the instants the protocol located.
    ProtocolEvents,
    /// `/shaker/command`: every drive command sent to the shaker, after the limit checks.
    ShakerCommand,
    /// `/shaker/status`: the shaker's own report (running, setpoint, alarms).
    ShakerStatus,
    /// `/accel`: accelerometer readings.
    Accel,
    /// `/analysis/curves`: temperature curves averaged over realizations.
    AnalysisCurve,
    /// `/analysis/results`: the derived numbers (H_min, t_min, ...).
    AnalysisResults,
    /// `/log`: the daemon's own tracing events as `foxglove.Log`, by [`super::LogLayer`].
    Log,
    /// `/camera/exact`: per clip of position frames, the exact moments beside the
    /// frame-difference ones (simulations only), for the bias of the measured temperature.
    CameraExact,
    /// `/camera/clips`: one message per clip: where its frames came from (the file the camera
    /// saved, with its size and SHA-256), how many, and the extent of the positions.
    CameraClips,
}

impl Topic {
    pub const ALL: [Topic; 9] = [
        Topic::ProtocolEvents,
        Topic::ShakerCommand,
        Topic::ShakerStatus,
        Topic::Accel,
        Topic::AnalysisCurve,
        Topic::AnalysisResults,
        Topic::Log,
        Topic::CameraExact,
        Topic::CameraClips,
    ];

    /// The MCAP topic name.
    pub fn name(self) -> &'static str {
        match self {
            Topic::ProtocolEvents => "/protocol/events",
            Topic::ShakerCommand => "/shaker/command",
            Topic::ShakerStatus => "/shaker/status",
            Topic::Accel => "/accel",
            Topic::AnalysisCurve => "/analysis/curves",
            Topic::AnalysisResults => "/analysis/results",
            Topic::Log => "/log",
            Topic::CameraExact => "/camera/exact",
            Topic::CameraClips => "/camera/clips",
        }
    }

    /// The name of the topic's JSON Schema, as MCAP readers list it.
    pub fn schema_name(self) -> &'static str {
        match self {
            Topic::ProtocolEvents => "kovacs/ProtocolEvent",
            Topic::ShakerCommand => "kovacs/ShakerCommand",
            Topic::ShakerStatus => "kovacs/ShakerStatus",
            Topic::Accel => "kovacs/AccelReading",
            Topic::AnalysisCurve => "kovacs/AnalysisCurve",
            Topic::AnalysisResults => "kovacs/AnalysisResults",
            Topic::Log => LOG_SCHEMA,
            Topic::CameraExact => "kovacs/CameraExact",
            Topic::CameraClips => "kovacs/CameraClip",
        }
    }

    fn description(self) -> &'static str {
        match self {
            Topic::ProtocolEvents => {
                "A protocol event: a step started or ended, an abort, a located instant."
            }
            Topic::ShakerCommand => "A drive command sent to the shaker after the limit checks.",
            Topic::ShakerStatus => "The shaker's status report.",
            Topic::Accel => "An accelerometer reading at the plate.",
            Topic::AnalysisCurve => {
                "A curve of the analysis, e.g. T(t) averaged over realizations."
            }
            Topic::AnalysisResults => {
                "Numbers derived by the analysis; a list of them (the final table) as {\"items\": [...]}."
            }
            Topic::Log => "A tracing event of the daemon.",
            Topic::CameraExact => {
                "Exact moments beside the frame-difference ones of a clip, with the bias of T."
            }
            Topic::CameraClips => {
                "One camera clip: its source file (path, size, sha256) where the camera saved one, its frames and the extent of its positions."
            }
        }
    }

    /// Which of `realization` and `step` every message of the topic carries.
    pub fn placement(self) -> Placement {
        match self {
            Topic::ShakerCommand | Topic::Accel | Topic::CameraExact | Topic::CameraClips => {
                Placement::Both
            }
            Topic::ProtocolEvents | Topic::ShakerStatus => Placement::Step,
            Topic::AnalysisCurve | Topic::AnalysisResults | Topic::Log => Placement::Neither,
        }
    }

    /// The topic's JSON Schema document.
    pub(crate) fn json_schema(self) -> String {
        let mut properties = json!({
            "realization": {
                "type": "integer",
                "minimum": 0,
                "description": "Realization the message belongs to; with step, what separates the realizations."
            },
            "step": { "type": "string", "description": "Protocol step the message belongs to." }
        });
        let mut required: Vec<&str> = match self.placement() {
            Placement::Both => vec!["realization", "step"],
            Placement::Step => vec!["step"],
            Placement::Neither => vec![],
        };
        let extra = match self {
            Topic::Log => {
                required.extend(["timestamp", "level", "message", "name", "file", "line"]);
                Some(foxglove_log_properties())
            }
            Topic::AnalysisResults => Some(json!({
                "items": { "type": "array", "description": "A list of results (the final table)." }
            })),
            _ => None,
        };
        if let (Some(p), Some(e)) = (properties.as_object_mut(), extra)
            && let Some(e) = e.as_object()
        {
            p.extend(e.clone());
        }
        let mut schema = json!({
            "$schema": "https://json-schema.org/draft/2020-12/schema",
            "title": self.schema_name(),
            "description": self.description(),
            "type": "object",
            "properties": properties,
            "additionalProperties": true
        });
        if !required.is_empty() {
            schema["required"] = json!(required);
        }
        schema.to_string()
    }
}

/// Schema name of `/log`: Foxglove's log message, which its Log panel shows.
pub const LOG_SCHEMA: &str = "foxglove.Log";

/// The fields of `foxglove.Log` (Foxglove's JSON schema of it, `schemas/jsonschema/Log.json`
/// of foxglove-sdk) and the daemon's own beside them.
fn foxglove_log_properties() -> serde_json::Value {
    let level = |title: &str, value: u8| json!({ "title": title, "const": value });
    json!({
        "timestamp": {
            "type": "object",
            "title": "time",
            "properties": {
                "sec": { "type": "integer", "minimum": 0 },
                "nsec": { "type": "integer", "minimum": 0, "maximum": 999_999_999 }
            },
            "description": "Unix time of the event"
        },
        "level": {
            "title": "foxglove.LogLevel",
            "description": "Log level (tracing's trace and debug are both DEBUG)",
            "oneOf": [
                level("UNKNOWN", 0),
                level("DEBUG", 1),
                level("INFO", 2),
                level("WARNING", 3),
                level("ERROR", 4),
                level("FATAL", 5)
            ]
        },
        "message": { "type": "string", "description": "Log message" },
        "name": { "type": "string", "description": "The event's target (module path)" },
        "file": { "type": "string", "description": "Source file, empty when unknown" },
        "line": { "type": "integer", "minimum": 0, "description": "Line in the file, 0 when unknown" },
        "fields": { "type": "object", "description": "The event's other fields, formatted." },
        "spans": { "type": "array", "items": { "type": "string" }, "description": "Enclosing spans, outermost first." }
    })
}

/// Which of `realization` and `step` the messages of a JSON topic carry, every one of them
/// (docs/RECORDING.md lists the same).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Placement {
    /// Both, on every message.
    Both,
    /// `step` on every message; `realization` on some (see docs/RECORDING.md).
    Step,
    /// Required on none: ensemble results of the run, or log events (which carry what their
    /// spans say, when they say it).
    Neither,
}

impl fmt::Display for Topic {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// `/camera/frames`: one `kovacs/CameraFrame` per frame.
pub const CAMERA_FRAMES: &str = "/camera/frames";
/// `/camera/positions`: one `kovacs/Positions` per frame that has positions.
pub const CAMERA_POSITIONS: &str = "/camera/positions";
/// `/scope/drive`: one `kovacs/ScopeTrace` per captured drive trace.
pub const SCOPE_DRIVE: &str = "/scope/drive";
/// `/scope/trigger`: one `kovacs/ScopeTrace` per captured trigger trace.
pub const SCOPE_TRIGGER: &str = "/scope/trigger";

/// Schema name of the camera frames.
pub const CAMERA_FRAME_SCHEMA: &str = "kovacs/CameraFrame";
/// Schema name of the positions.
pub const POSITIONS_SCHEMA: &str = "kovacs/Positions";
/// Schema name of the scope traces.
pub const SCOPE_TRACE_SCHEMA: &str = "kovacs/ScopeTrace";

/// The `ros2msg` definition of `kovacs/CameraFrame`; [`super::cdr::encode_camera_frame`] writes
/// these fields in this order.
pub const CAMERA_FRAME_MSG: &str = "\
# One camera frame's moments. t is camera time from the trigger; the MCAP publish time is the
# rig time trigger + t, the log time the recording's run clock.
uint32 realization
string step
uint64 index
# Seconds from the trigger to the middle of the exposure, camera clock.
float64 t
# Horizontal granular temperature, J.
float64 temperature
# Vertical temperature, J; NaN when the source does not know it.
float64 tz
# Kurtosis of the horizontal velocities; NaN when not measured.
float64 kurtosis
";

/// The `ros2msg` definition of `kovacs/Positions`; [`super::cdr::encode_positions`] writes
/// these fields in this order.
pub const POSITIONS_MSG: &str = "\
# The horizontal positions of the spheres in one camera frame: the true ones on the MD scenes,
# the tracker's on images. Sphere i of x and y is the same sphere; between frames, only where
# the source keeps identities (the MD scenes): tracked frames are linked by the analysis.
uint32 realization
string step
uint64 index
# Seconds from the trigger, camera clock (the publish time is the rig time trigger + t).
float64 t
# Extent of the view, m: the periodic box on the MD scenes, the image on tracked frames.
float64 width
float64 height
# Metres from the view's corner (the image's top-left, x along the columns, y down the rows).
float32[] x
float32[] y
";

/// The `ros2msg` definition of `kovacs/ScopeTrace`; [`super::cdr::encode_scope_trace`] writes
/// these fields in this order.
pub const SCOPE_TRACE_MSG: &str = "\
# One oscilloscope capture: sample i was taken at t0 + i * dt (rig time, s).
uint32 realization
string step
# drive or trigger
string signal
float64 t0
float64 dt
float32[] volts
";

/// Every channel the recorder may open: the JSON topics and the four binary ones. Channels are
/// opened on their first message, so a file lists only the topics its run produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Stream {
    Json(Topic),
    CameraFrames,
    ScopeDrive,
    ScopeTrigger,
    CameraPositions,
}

/// How many [`Stream`]s there are, for per-stream tables.
pub(crate) const STREAMS: usize = Topic::ALL.len() + 4;

/// What a channel is declared with.
pub(crate) struct ChannelSpec {
    pub topic: &'static str,
    pub schema_name: &'static str,
    pub schema_encoding: &'static str,
    pub schema_data: Vec<u8>,
    pub message_encoding: &'static str,
}

impl Stream {
    pub(crate) fn index(self) -> usize {
        match self {
            Stream::Json(t) => t as usize,
            Stream::CameraFrames => Topic::ALL.len(),
            Stream::ScopeDrive => Topic::ALL.len() + 1,
            Stream::ScopeTrigger => Topic::ALL.len() + 2,
            Stream::CameraPositions => Topic::ALL.len() + 3,
        }
    }

    pub(crate) fn topic(self) -> &'static str {
        match self {
            Stream::Json(t) => t.name(),
            Stream::CameraFrames => CAMERA_FRAMES,
            Stream::ScopeDrive => SCOPE_DRIVE,
            Stream::ScopeTrigger => SCOPE_TRIGGER,
            Stream::CameraPositions => CAMERA_POSITIONS,
        }
    }

    pub(crate) fn spec(self) -> ChannelSpec {
        match self {
            Stream::Json(t) => ChannelSpec {
                topic: t.name(),
                schema_name: t.schema_name(),
                schema_encoding: "jsonschema",
                schema_data: t.json_schema().into_bytes(),
                message_encoding: "json",
            },
            Stream::CameraFrames => ChannelSpec {
                topic: CAMERA_FRAMES,
                schema_name: CAMERA_FRAME_SCHEMA,
                schema_encoding: "ros2msg",
                schema_data: CAMERA_FRAME_MSG.as_bytes().to_vec(),
                message_encoding: "cdr",
            },
            Stream::CameraPositions => ChannelSpec {
                topic: CAMERA_POSITIONS,
                schema_name: POSITIONS_SCHEMA,
                schema_encoding: "ros2msg",
                schema_data: POSITIONS_MSG.as_bytes().to_vec(),
                message_encoding: "cdr",
            },
            Stream::ScopeDrive | Stream::ScopeTrigger => ChannelSpec {
                topic: self.topic(),
                schema_name: SCOPE_TRACE_SCHEMA,
                schema_encoding: "ros2msg",
                schema_data: SCOPE_TRACE_MSG.as_bytes().to_vec(),
                message_encoding: "cdr",
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stream_indexes_are_distinct_and_dense() {
        let mut streams: Vec<Stream> = Topic::ALL.iter().map(|&t| Stream::Json(t)).collect();
        streams.extend([
            Stream::CameraFrames,
            Stream::ScopeDrive,
            Stream::ScopeTrigger,
            Stream::CameraPositions,
        ]);
        let mut seen = [false; STREAMS];
        for s in streams {
            assert!(!seen[s.index()], "{s:?} shares an index");
            seen[s.index()] = true;
        }
        assert!(seen.iter().all(|&b| b));
    }

    #[test]
    fn json_schemas_are_valid_json_with_their_title() {
        for t in Topic::ALL {
            let v: serde_json::Value = serde_json::from_str(&t.json_schema()).unwrap();
            assert_eq!(v["title"], t.schema_name());
            assert_eq!(v["type"], "object");
            assert!(t.name().starts_with('/'));
            let required = v["required"].as_array().cloned().unwrap_or_default();
            let has = |f: &str| required.iter().any(|r| r == f);
            match t.placement() {
                Placement::Both => assert!(has("realization") && has("step"), "{t}"),
                Placement::Step => assert!(!has("realization") && has("step"), "{t}"),
                Placement::Neither => assert!(!has("realization") && !has("step"), "{t}"),
            }
        }
        let log: serde_json::Value = serde_json::from_str(&Topic::Log.json_schema()).unwrap();
        assert_eq!(Topic::Log.schema_name(), "foxglove.Log");
        assert_eq!(
            log["required"],
            json!(["timestamp", "level", "message", "name", "file", "line"])
        );
    }
}
