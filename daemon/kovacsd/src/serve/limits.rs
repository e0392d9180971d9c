//! What one client may hold of the daemon: how long it may take to send a request's head and
//! body, how large a body may be, and how many runs may wait in the queue. Without them a
//! client that stalls half-way, or one that queues runs in a loop, ties the daemon up for
//! everyone. Every number here is an option with a range checked before serving starts.

use super::error::ApiError;
use axum::body::{Body, Bytes};
use axum::http::StatusCode;
use http_body_util::{BodyExt, LengthLimitError, Limited};
use std::time::Duration;

/// The largest request body accepted (a protocol file is a few KiB).
pub const MAX_BODY: usize = 256 * 1024;

/// The `Retry-After` of a refusal for a full queue: runs take minutes, so a minute is soon
/// enough to look again.
pub const QUEUE_FULL_RETRY_S: u64 = 60;

/// A numeric option: its names and its inclusive range.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Bounded {
    /// The config key; the command-line option is `--` and this with `-` for `_`.
    pub key: &'static str,
    pub min: u64,
    pub max: u64,
    pub default: u64,
    pub unit: &'static str,
}

/// Seconds a client may take to send a request's head.
pub const HEADER_TIMEOUT: Bounded = Bounded {
    key: "header_timeout",
    min: 1,
    max: 300,
    default: 10,
    unit: "seconds",
};

/// Seconds a client may take to send a request's body.
pub const BODY_TIMEOUT: Bounded = Bounded {
    key: "body_timeout",
    min: 1,
    max: 600,
    default: 30,
    unit: "seconds",
};

/// Runs that may wait in the queue (the run in progress not counted).
pub const QUEUE_CAP: Bounded = Bounded {
    key: "queue_cap",
    min: 1,
    max: 1000,
    default: 100,
    unit: "runs",
};

/// A numeric option out of its range.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "{key} (--{flag}) must be {min} to {max} {unit}, got {value}",
    key = bounded.key,
    flag = bounded.key.replace('_', "-"),
    min = bounded.min,
    max = bounded.max,
    unit = bounded.unit
)]
pub struct OutOfRange {
    pub bounded: Bounded,
    pub value: u64,
}

impl Bounded {
    /// `value`, or the default when none is given, if it is in range.
    pub fn check(self, value: Option<u64>) -> Result<u64, OutOfRange> {
        let v = value.unwrap_or(self.default);
        if (self.min..=self.max).contains(&v) {
            Ok(v)
        } else {
            Err(OutOfRange {
                bounded: self,
                value: v,
            })
        }
    }
}

/// Reads a whole request body, at most [`MAX_BODY`] bytes, within `deadline`.
pub async fn read_body(body: Body, deadline: Duration) -> Result<Bytes, ApiError> {
    match tokio::time::timeout(deadline, Limited::new(body, MAX_BODY).collect()).await {
        Err(_) => Err(ApiError::new(
            StatusCode::REQUEST_TIMEOUT,
            format!(
                "the request body did not arrive within {} s",
                deadline.as_secs()
            ),
        )),
        Ok(Err(e)) if e.downcast_ref::<LengthLimitError>().is_some() => Err(ApiError::new(
            StatusCode::PAYLOAD_TOO_LARGE,
            format!(
                "the request body is over the limit of {} KiB",
                MAX_BODY / 1024
            ),
        )),
        Ok(Err(e)) => Err(ApiError::bad_request(
            "unreadable_body",
            format!("cannot read the request body: {e}"),
        )),
        Ok(Ok(collected)) => Ok(collected.to_bytes()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn options_out_of_range_are_refused_naming_the_option() {
        assert_eq!(HEADER_TIMEOUT.check(None), Ok(10));
        assert_eq!(QUEUE_CAP.check(Some(1)), Ok(1));
        let e = HEADER_TIMEOUT.check(Some(0)).unwrap_err().to_string();
        assert_eq!(
            e,
            "header_timeout (--header-timeout) must be 1 to 300 seconds, got 0"
        );
        let e = QUEUE_CAP.check(Some(1001)).unwrap_err().to_string();
        assert!(e.contains("--queue-cap") && e.contains("1001"), "{e}");
        assert!(BODY_TIMEOUT.check(Some(601)).is_err());
    }

    #[tokio::test]
    async fn a_body_is_read_whole_or_refused() {
        let ok = read_body(Body::from("{}"), Duration::from_secs(5)).await;
        assert_eq!(ok.unwrap(), Bytes::from_static(b"{}"));
        let big = read_body(Body::from(vec![b' '; MAX_BODY + 1]), Duration::from_secs(5)).await;
        assert_eq!(big.unwrap_err().status, StatusCode::PAYLOAD_TOO_LARGE);
        let (_tx, stalled) = tokio::sync::mpsc::channel::<Result<Bytes, std::io::Error>>(1);
        let stalled = Body::from_stream(tokio_stream_of(stalled));
        let late = read_body(stalled, Duration::from_millis(50)).await;
        assert_eq!(late.unwrap_err().status, StatusCode::REQUEST_TIMEOUT);
    }

    /// A stream of a channel's items, for a body that never ends while the sender lives.
    fn tokio_stream_of<T: Send + 'static>(
        mut rx: tokio::sync::mpsc::Receiver<T>,
    ) -> impl futures_util::Stream<Item = T> + Send + 'static {
        futures_util::stream::poll_fn(move |cx| rx.poll_recv(cx))
    }
}
