//! What can go wrong on a SCPI link, in the link's own terms; converted into the rig's
//! [`DriverError`] at the driver edge so that protocols decide on an [`ErrorKind`] only.

use crate::error::{DriverError, ErrorKind, Instrument};
use std::fmt;
use std::time::Duration;

/// One entry of the instrument's error queue, as `:SYSTem:ERRor?` reports it:
/// `-113,"Undefined header"`. Code 0 (`+0,"No error"`) means the queue is empty.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct QueueEntry {
    pub code: i32,
    pub message: String,
}

impl QueueEntry {
    pub fn new(code: i32, message: impl Into<String>) -> Self {
        QueueEntry {
            code,
            message: message.into(),
        }
    }

    /// The entry that says the queue is empty.
    pub fn no_error() -> Self {
        QueueEntry::new(0, "No error")
    }

    pub fn is_no_error(&self) -> bool {
        self.code == 0
    }

    /// Parses a `:SYSTem:ERRor?` reply: a signed code, a comma, and a quoted message (the
    /// quotes are optional, as some firmware versions drop them).
    pub fn parse(reply: &str) -> Option<Self> {
        let (code, message) = reply.trim().split_once(',')?;
        let code = code.trim().parse::<i32>().ok()?;
        let message = message.trim();
        let message = message
            .strip_prefix('"')
            .and_then(|m| m.strip_suffix('"'))
            .unwrap_or(message);
        Some(QueueEntry::new(code, message))
    }
}

impl fmt::Display for QueueEntry {
    /// As the instrument writes it, so that a report quotes the scope verbatim.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{:+},\"{}\"", self.code, self.message)
    }
}

fn quote_all(errors: &[QueueEntry]) -> String {
    errors
        .iter()
        .map(QueueEntry::to_string)
        .collect::<Vec<_>>()
        .join("; ")
}

/// A failed SCPI exchange.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScpiError {
    /// The TCP connection could not be opened (refused, unreachable, or not within the
    /// request timeout).
    #[error("cannot connect to {address}: {reason}")]
    Connect { address: String, reason: String },
    /// The request went out but its reply did not arrive in time.
    #[error("no reply to `{request}` within {timeout:?}")]
    Timeout { request: String, timeout: Duration },
    /// The connection closed or failed while the request or its reply was in flight.
    #[error("the connection dropped during `{request}`: {reason}")]
    Dropped { request: String, reason: String },
    /// A reply arrived that is not what the request calls for.
    #[error("malformed reply to `{request}`: {detail}")]
    Malformed { request: String, detail: String },
    /// The instrument queued errors for what it was sent.
    #[error("the scope refused {context}: {}", quote_all(.errors))]
    Rejected {
        context: String,
        errors: Vec<QueueEntry>,
    },
}

impl ScpiError {
    pub fn malformed(request: &str, detail: impl Into<String>) -> Self {
        ScpiError::Malformed {
            request: request.to_owned(),
            detail: detail.into(),
        }
    }

    /// How a protocol should read this failure.
    pub fn kind(&self) -> ErrorKind {
        match self {
            ScpiError::Connect { .. } | ScpiError::Dropped { .. } => ErrorKind::Disconnected,
            ScpiError::Timeout { .. } => ErrorKind::Timeout,
            ScpiError::Malformed { .. } => ErrorKind::Protocol,
            ScpiError::Rejected { .. } => ErrorKind::Rejected,
        }
    }
}

impl From<ScpiError> for DriverError {
    fn from(e: ScpiError) -> Self {
        DriverError::new(Instrument::Oscilloscope, e.kind(), e.to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn queue_entries_parse_and_print_as_the_scope_writes_them() {
        let e = QueueEntry::parse("-113,\"Undefined header\"").unwrap();
        assert_eq!(e, QueueEntry::new(-113, "Undefined header"));
        assert_eq!(e.to_string(), "-113,\"Undefined header\"");
        let none = QueueEntry::parse("+0,\"No error\"\r").unwrap();
        assert!(none.is_no_error());
        assert_eq!(none.to_string(), "+0,\"No error\"");
        assert!(QueueEntry::parse("garbage").is_none());
        assert!(QueueEntry::parse("x,\"y\"").is_none());
    }

    #[test]
    fn kinds_follow_the_rig_classification() {
        let rejected = ScpiError::Rejected {
            context: "the capture settings".into(),
            errors: vec![QueueEntry::new(-224, "Illegal parameter value")],
        };
        assert_eq!(rejected.kind(), ErrorKind::Rejected);
        let d = DriverError::from(rejected);
        assert!(
            d.message.contains("-224,\"Illegal parameter value\""),
            "{d}"
        );
        assert_eq!(d.instrument, Instrument::Oscilloscope);
        let t = ScpiError::Timeout {
            request: "*IDN?".into(),
            timeout: Duration::from_millis(5),
        };
        assert!(DriverError::from(t).is_transient());
    }
}
