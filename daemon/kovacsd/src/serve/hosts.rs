//! Which `Host` and `Origin` the daemon answers. A page on another site can point its own
//! name at 127.0.0.1 (DNS rebinding) and then read the API as if it were same-origin; the
//! browser still sends that site's name as `Host`, so a request naming a host the daemon was
//! not told about is refused before any handler sees it. `Origin`, when a browser sends one,
//! must name an allowed host too, so that another site's page cannot drive the API either.
//!
//! Allowed: `localhost`, `127.0.0.1` and `::1`, the address the daemon listens on (unless it
//! is a wildcard such as `0.0.0.0`), and the names of the `allowed_hosts` option. Names are
//! compared without regard to case and to a trailing dot; the port is not compared, since a
//! rebinding page must use the daemon's own port anyway, and an SSH tunnel may forward another.

use super::error::ApiError;
use axum::extract::{Request, State};
use axum::http::{HeaderMap, StatusCode, Version, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use std::net::{IpAddr, SocketAddr};
use std::sync::Arc;

/// Names every daemon answers to.
pub const LOOPBACK: [&str; 3] = ["localhost", "127.0.0.1", "::1"];

/// The allowed host names, normalized.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct HostPolicy {
    names: Vec<String>,
}

/// Why an `allowed_hosts` entry is refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "allowed_hosts (--allowed-host): {entry:?} is not a host name or IP address (no scheme, port or path)"
)]
pub struct BadHost {
    pub entry: String,
}

/// A host name as compared: lowercase, no trailing dot, IPv6 without brackets.
fn normalize(name: &str) -> String {
    let n = name.trim();
    let n = n
        .strip_prefix('[')
        .and_then(|n| n.strip_suffix(']'))
        .unwrap_or(n);
    n.trim_end_matches('.').to_ascii_lowercase()
}

/// Whether `name` can be a host name or an IP address.
fn is_host_name(name: &str) -> bool {
    if name.parse::<IpAddr>().is_ok() {
        return true;
    }
    !name.is_empty()
        && name.len() <= 253
        && name.split('.').all(|label| {
            !label.is_empty()
                && label.len() <= 63
                && label
                    .bytes()
                    .all(|b| b.is_ascii_alphanumeric() || b == b'-' || b == b'_')
        })
}

impl HostPolicy {
    /// Loopback names, `bind`'s address unless it is a wildcard, and `extra`.
    pub fn new(extra: &[String], bind: Option<SocketAddr>) -> Result<HostPolicy, BadHost> {
        let mut names: Vec<String> = LOOPBACK.iter().map(|n| n.to_string()).collect();
        if let Some(addr) = bind
            && !addr.ip().is_unspecified()
        {
            names.push(addr.ip().to_string());
        }
        for entry in extra {
            let n = normalize(entry);
            if !is_host_name(&n) {
                return Err(BadHost {
                    entry: entry.clone(),
                });
            }
            names.push(n);
        }
        names.sort();
        names.dedup();
        Ok(HostPolicy { names })
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    fn allows(&self, name: &str) -> bool {
        let n = normalize(name);
        self.names.contains(&n)
    }

    /// Checks a `Host` value (`name`, `name:port`, `[v6]:port`).
    pub fn allows_host(&self, host: &str) -> bool {
        split_port(host).is_some_and(|name| self.allows(name))
    }

    /// Checks an `Origin` value (`http://name:port`).
    pub fn allows_origin(&self, origin: &str) -> bool {
        let Some(rest) = origin
            .strip_prefix("http://")
            .or_else(|| origin.strip_prefix("https://"))
        else {
            return false;
        };
        !rest.contains('/') && self.allows_host(rest)
    }

    /// The refusal of a request, if it names a host or origin not allowed.
    pub fn refusal(
        &self,
        version: Version,
        headers: &HeaderMap,
        authority: Option<&str>,
    ) -> Option<ApiError> {
        let host = headers
            .get(header::HOST)
            .map(|h| h.to_str().unwrap_or(""))
            .or(authority);
        match host {
            // HTTP/1.0 may leave it out; browsers never do, so it opens nothing.
            None if version <= Version::HTTP_10 => {}
            None => {
                return Some(ApiError::bad_request(
                    "missing_host",
                    "the request has no Host header",
                ));
            }
            Some(h) if !self.allows_host(h) => {
                return Some(
                    ApiError::new(
                        StatusCode::FORBIDDEN,
                        format!(
                            "host {h:?} is not one this daemon answers to (allowed: {}; see the \
                             allowed_hosts option)",
                            self.names.join(", ")
                        ),
                    )
                    .with_code("host_not_allowed"),
                );
            }
            Some(_) => {}
        }
        if let Some(origin) = headers.get(header::ORIGIN) {
            let origin = origin.to_str().unwrap_or("");
            if !self.allows_origin(origin) {
                return Some(
                    ApiError::new(
                        StatusCode::FORBIDDEN,
                        format!("requests from pages of {origin:?} are not answered"),
                    )
                    .with_code("origin_not_allowed"),
                );
            }
        }
        None
    }
}

/// The name of a `Host` value, or `None` if the value is malformed.
fn split_port(host: &str) -> Option<&str> {
    let (name, port) = if let Some(rest) = host.strip_prefix('[') {
        let end = rest.find(']')?;
        let port = &rest[end + 1..];
        (
            &rest[..end],
            port.strip_prefix(':').or(port.is_empty().then_some(""))?,
        )
    } else {
        match host.rsplit_once(':') {
            Some((name, port)) => (name, port),
            None => (host, ""),
        }
    };
    (port.bytes().all(|b| b.is_ascii_digit()) && port.len() <= 5 && !name.is_empty())
        .then_some(name)
}

/// The middleware in front of every route.
pub async fn check(
    State(policy): State<Arc<HostPolicy>>,
    request: Request,
    next: Next,
) -> Response {
    let authority = request.uri().authority().map(|a| a.as_str().to_string());
    match policy.refusal(request.version(), request.headers(), authority.as_deref()) {
        Some(refusal) => {
            tracing::warn!(
                "refused {} {}: {}",
                request.method(),
                request.uri().path(),
                refusal.message
            );
            refusal.into_response()
        }
        None => next.run(request).await,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn policy(extra: &[&str], bind: &str) -> HostPolicy {
        let extra: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        HostPolicy::new(&extra, Some(bind.parse().unwrap())).unwrap()
    }

    #[test]
    fn loopback_the_bind_address_and_configured_names_are_allowed() {
        let p = policy(&["Rig-PC.lab."], "192.168.1.7:8470");
        for h in [
            "localhost",
            "localhost:8470",
            "LOCALHOST:8470",
            "127.0.0.1:8470",
            "[::1]:8470",
            "[::1]",
            "192.168.1.7:8470",
            "rig-pc.lab",
            "rig-pc.lab.:8470",
        ] {
            assert!(p.allows_host(h), "{h}");
        }
        for h in [
            "evil.example",
            "evil.example:8470",
            "localhost.evil.example",
            "127.0.0.2:8470",
            "",
            ":8470",
            "localhost:84x0",
            "[::1",
            "[::1]x",
        ] {
            assert!(!p.allows_host(h), "{h}");
        }
    }

    #[test]
    fn a_wildcard_bind_adds_no_name() {
        let p = policy(&[], "0.0.0.0:8470");
        assert!(!p.allows_host("0.0.0.0:8470"));
        assert_eq!(p.names().len(), LOOPBACK.len());
    }

    #[test]
    fn origins_must_name_an_allowed_host() {
        let p = policy(&[], "127.0.0.1:8470");
        assert!(p.allows_origin("http://127.0.0.1:8470"));
        assert!(p.allows_origin("http://localhost:8470"));
        assert!(!p.allows_origin("http://evil.example"));
        assert!(!p.allows_origin("null"));
        assert!(!p.allows_origin("http://localhost:8470/x"));
        assert!(!p.allows_origin("file://"));
    }

    #[test]
    fn bad_entries_are_refused_by_name() {
        for bad in ["http://rig", "rig:8470", "rig/x", "", "a b"] {
            let e = HostPolicy::new(&[bad.to_string()], None).unwrap_err();
            assert!(e.to_string().contains("allowed_hosts"), "{e}");
        }
        assert!(HostPolicy::new(&["[fe80::1]".into(), "10.0.0.5".into()], None).is_ok());
    }

    #[test]
    fn refusals_are_403_in_the_error_shape_and_http_1_1_needs_a_host() {
        let p = policy(&[], "127.0.0.1:8470");
        let mut h = HeaderMap::new();
        assert_eq!(
            p.refusal(Version::HTTP_11, &h, None).unwrap().code,
            "missing_host"
        );
        assert!(p.refusal(Version::HTTP_10, &h, None).is_none());
        h.insert(header::HOST, "evil.example:8470".parse().unwrap());
        let e = p.refusal(Version::HTTP_11, &h, None).unwrap();
        assert_eq!(
            (e.status, e.code),
            (StatusCode::FORBIDDEN, "host_not_allowed")
        );
        h.insert(header::HOST, "127.0.0.1:8470".parse().unwrap());
        assert!(p.refusal(Version::HTTP_11, &h, None).is_none());
        h.insert(header::ORIGIN, "http://evil.example".parse().unwrap());
        let e = p.refusal(Version::HTTP_11, &h, None).unwrap();
        assert_eq!(
            (e.status, e.code),
            (StatusCode::FORBIDDEN, "origin_not_allowed")
        );
    }
}
