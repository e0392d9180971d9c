//! One error type for every instrument, classified by [`ErrorKind`] so that a protocol can
//! react (retry, reconnect, give up) without knowing which device failed or how it talks.

use std::fmt;

/// What went wrong, in the terms a protocol decides on.
///
/// "The instrument said no" ([`ErrorKind::Rejected`], [`ErrorKind::OutOfRange`]) stays
/// distinct from "could not talk to it" ([`ErrorKind::Timeout`], [`ErrorKind::Disconnected`]):
/// the first is never worth a retry, the second often is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ErrorKind {
    /// No reply within the deadline.
    Timeout,
    /// The link to the instrument is down (connection refused, dropped, port gone).
    Disconnected,
    /// The instrument understood the request and refused it (an error queue entry, a Modbus
    /// exception, an alarm that blocks driving).
    Rejected,
    /// The request was refused before it reached the instrument because it breaks a limit.
    OutOfRange,
    /// The instrument's reply could not be understood (malformed, truncated, unexpected).
    Protocol,
    /// The request does not make sense in the instrument's current state (fetching a capture
    /// that was never armed, stopping a clip that was never started).
    State,
}

/// Which instrument an error came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Instrument {
    Shaker,
    Accelerometer,
    Oscilloscope,
    CameraTrigger,
    Camera,
    Clock,
}

impl fmt::Display for Instrument {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let name = match self {
            Instrument::Shaker => "shaker",
            Instrument::Accelerometer => "accelerometer",
            Instrument::Oscilloscope => "oscilloscope",
            Instrument::CameraTrigger => "camera trigger",
            Instrument::Camera => "camera",
            Instrument::Clock => "clock",
        };
        f.write_str(name)
    }
}

/// An instrument failure: the instrument, the kind, and a message naming what was wrong.
#[derive(Debug, Clone, thiserror::Error)]
#[error("{instrument}: {message} ({kind:?})")]
pub struct DriverError {
    pub instrument: Instrument,
    pub kind: ErrorKind,
    pub message: String,
}

impl DriverError {
    pub fn new(instrument: Instrument, kind: ErrorKind, message: impl Into<String>) -> Self {
        DriverError {
            instrument,
            kind,
            message: message.into(),
        }
    }

    /// Whether trying the same request again could succeed.
    pub fn is_transient(&self) -> bool {
        matches!(self.kind, ErrorKind::Timeout | ErrorKind::Disconnected)
    }
}

pub type Result<T, E = DriverError> = std::result::Result<T, E>;
