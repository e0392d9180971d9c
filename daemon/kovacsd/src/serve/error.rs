//! The one shape of every refusal the API answers:
//!
//! ```json
//! {"error": "what is wrong", "status": 400, "code": "invalid_protocol", "field": "gamma_s"}
//! ```
//!
//! `error` is for people, `code` for programs (a stable word per kind of refusal), `field`
//! (only when one is at fault) names the protocol field or request field to fix. A client that
//! only reads `error` and `status` keeps working. Internal errors are logged in full and
//! answered with a message that carries no local path, since paths tell a stranger how the
//! machine is laid out.

use axum::Json;
use axum::http::{HeaderValue, StatusCode, header};
use axum::response::{IntoResponse, Response};

/// An error answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ApiError {
    pub status: StatusCode,
    /// A stable word per kind of refusal, e.g. `queue_full`.
    pub code: &'static str,
    pub message: String,
    /// The protocol field or request field at fault, if one is.
    pub field: Option<String>,
    /// Seconds after which the same request may succeed (`Retry-After`).
    pub retry_after: Option<u64>,
    /// The `WWW-Authenticate` challenge of a 401.
    pub challenge: Option<String>,
}

/// The code of a status when no more telling one is given.
fn default_code(status: StatusCode) -> &'static str {
    match status {
        StatusCode::BAD_REQUEST => "bad_request",
        StatusCode::UNAUTHORIZED => "unauthorized",
        StatusCode::FORBIDDEN => "forbidden",
        StatusCode::NOT_FOUND => "not_found",
        StatusCode::METHOD_NOT_ALLOWED => "method_not_allowed",
        StatusCode::REQUEST_TIMEOUT => "request_timeout",
        StatusCode::CONFLICT => "conflict",
        StatusCode::PAYLOAD_TOO_LARGE => "payload_too_large",
        StatusCode::UNSUPPORTED_MEDIA_TYPE => "unsupported_media_type",
        StatusCode::TOO_MANY_REQUESTS => "queue_full",
        _ if status.is_server_error() => "internal",
        _ => "error",
    }
}

impl ApiError {
    pub fn new(status: StatusCode, message: impl Into<String>) -> Self {
        ApiError {
            status,
            code: default_code(status),
            message: message.into(),
            field: None,
            retry_after: None,
            challenge: None,
        }
    }

    pub fn with_code(mut self, code: &'static str) -> Self {
        self.code = code;
        self
    }

    pub fn with_field(mut self, field: impl Into<String>) -> Self {
        self.field = Some(field.into());
        self
    }

    pub fn with_retry_after(mut self, seconds: u64) -> Self {
        self.retry_after = Some(seconds);
        self
    }

    pub fn with_challenge(mut self, challenge: impl Into<String>) -> Self {
        self.challenge = Some(challenge.into());
        self
    }

    pub fn not_found(what: impl Into<String>) -> Self {
        Self::new(StatusCode::NOT_FOUND, what)
    }

    pub fn no_run(id: &str) -> Self {
        Self::not_found(format!("no run {id}"))
    }

    pub fn bad_request(code: &'static str, message: impl Into<String>) -> Self {
        Self::new(StatusCode::BAD_REQUEST, message).with_code(code)
    }

    /// A failure of the daemon itself: `detail` (which may hold paths) goes to the log only,
    /// the answer says what failed in words that hold none.
    pub fn internal(what: &str, detail: impl std::fmt::Display) -> Self {
        tracing::error!("{what}: {detail}");
        Self::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            format!("{what}: an internal error; the daemon's log has the details"),
        )
    }

    /// The JSON body of the answer.
    pub fn body(&self) -> serde_json::Value {
        let mut v = serde_json::json!({
            "error": self.message,
            "status": self.status.as_u16(),
            "code": self.code,
        });
        if let Some(f) = &self.field {
            v["field"] = serde_json::Value::String(f.clone());
        }
        v
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        let mut response = (self.status, Json(self.body())).into_response();
        let h = response.headers_mut();
        if let Some(s) = self.retry_after {
            h.insert(header::RETRY_AFTER, HeaderValue::from(s));
        }
        if let Some(c) = self.challenge.as_deref().and_then(|c| c.parse().ok()) {
            h.insert(header::WWW_AUTHENTICATE, c);
        }
        if self.status == StatusCode::REQUEST_TIMEOUT {
            // The rest of a body that stalled may still come: the connection cannot carry
            // another request.
            h.insert(header::CONNECTION, HeaderValue::from_static("close"));
        }
        response
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_body_has_one_shape_and_field_only_when_given() {
        let e = ApiError::bad_request("invalid_protocol", "`gamma_s` must be positive")
            .with_field("gamma_s");
        assert_eq!(
            e.body(),
            serde_json::json!({"error": "`gamma_s` must be positive", "status": 400,
                "code": "invalid_protocol", "field": "gamma_s"})
        );
        let e = ApiError::not_found("no run x");
        assert_eq!(e.body()["code"], "not_found");
        assert!(e.body().get("field").is_none());
    }

    #[test]
    fn an_internal_error_answers_without_its_detail() {
        let e = ApiError::internal("cannot queue the run", "/var/lib/kovacsd/runs/x: EIO");
        assert_eq!(e.status, StatusCode::INTERNAL_SERVER_ERROR);
        assert!(!e.message.contains('/'), "{}", e.message);
        assert_eq!(e.code, "internal");
    }

    #[test]
    fn retry_after_and_the_challenge_are_headers() {
        let r = ApiError::new(StatusCode::TOO_MANY_REQUESTS, "full")
            .with_retry_after(30)
            .into_response();
        assert_eq!(r.headers()[header::RETRY_AFTER], "30");
        let r = ApiError::new(StatusCode::UNAUTHORIZED, "token")
            .with_challenge("Bearer realm=\"kovacsd\"")
            .into_response();
        assert_eq!(
            r.headers()[header::WWW_AUTHENTICATE],
            "Bearer realm=\"kovacsd\""
        );
    }
}
