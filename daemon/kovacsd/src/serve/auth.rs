//! The control token: whoever may start, pause or abort runs on the rig shows it as
//! `Authorization: Bearer <token>`. Reading needs none.
//!
//! It comes from the config (or `--token`), or is generated at the first start, printed once,
//! and kept in `<data>/token` (mode 0600), so that restarts keep it.

use std::io::Write;
use std::path::Path;

/// The token file's name in the data directory.
pub const TOKEN_FILE: &str = "token";

/// The token to use, and whether it was generated now.
pub fn load_or_create(data: &Path, configured: Option<&str>) -> std::io::Result<(String, bool)> {
    if let Some(t) = configured {
        return Ok((t.to_string(), false));
    }
    let path = data.join(TOKEN_FILE);
    match std::fs::read_to_string(&path) {
        Ok(text) if !text.trim().is_empty() => return Ok((text.trim().to_string(), false)),
        Ok(_) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => return Err(e),
    }
    let token = generate();
    let mut options = std::fs::OpenOptions::new();
    options.write(true).create(true).truncate(true);
    #[cfg(unix)]
    {
        use std::os::unix::fs::OpenOptionsExt;
        options.mode(0o600);
    }
    let mut f = options.open(&path)?;
    writeln!(f, "{token}")?;
    f.sync_all()?;
    Ok((token, true))
}

/// 256 random bits from the thread's cryptographically secure generator, in hex.
fn generate() -> String {
    let bytes: [u8; 32] = rand::random();
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// The realm named in every `WWW-Authenticate` challenge.
pub const REALM: &str = "kovacsd";

/// Why a request is not authorized, which decides its challenge (RFC 6750, section 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Refusal {
    /// No bearer credentials at all (no header, or another scheme).
    Missing,
    /// A bearer token, not the right one.
    Wrong,
}

impl Refusal {
    /// The `WWW-Authenticate` value of the 401: a bare challenge when no token was given,
    /// `error="invalid_token"` when a wrong one was.
    pub fn challenge(self) -> String {
        match self {
            Refusal::Missing => format!("Bearer realm=\"{REALM}\""),
            Refusal::Wrong => format!("Bearer realm=\"{REALM}\", error=\"invalid_token\""),
        }
    }
}

/// The token of a `Bearer` credential. The scheme is matched without regard to case, and
/// any run of spaces may follow it (RFC 7235, section 2.1).
fn bearer(header: &str) -> Option<&str> {
    let header = header.trim_start();
    let (scheme, rest) = header.split_at_checked(header.find(' ')?)?;
    scheme
        .eq_ignore_ascii_case("bearer")
        .then(|| rest.trim_matches(' '))
}

/// Whether the `Authorization` header value carries `token`. Compares in time independent of
/// where the strings differ, so the token cannot be guessed a byte at a time.
pub fn check(header: Option<&str>, token: &str) -> Result<(), Refusal> {
    let given = header.and_then(bearer).ok_or(Refusal::Missing)?;
    let (a, b) = (given.as_bytes(), token.as_bytes());
    if a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0 {
        Ok(())
    } else {
        Err(Refusal::Wrong)
    }
}

/// Whether the `Authorization` header value carries `token`.
pub fn is_authorized(header: Option<&str>, token: &str) -> bool {
    check(header, token).is_ok()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_the_right_bearer_token_passes() {
        let t = "abc123";
        assert!(is_authorized(Some("Bearer abc123"), t));
        assert!(!is_authorized(Some("Bearer abc124"), t));
        assert!(!is_authorized(Some("Bearer abc12"), t));
        assert!(!is_authorized(Some("abc123"), t));
        assert!(!is_authorized(Some("Basic abc123"), t));
        assert!(!is_authorized(None, t));
    }

    #[test]
    fn the_scheme_is_case_insensitive_and_refusals_say_why() {
        let t = "abc123";
        for h in [
            "bearer abc123",
            "BEARER abc123",
            "BeArEr   abc123",
            "Bearer abc123 ",
        ] {
            assert!(is_authorized(Some(h), t), "{h}");
        }
        assert_eq!(check(None, t), Err(Refusal::Missing));
        assert_eq!(check(Some("Basic abc123"), t), Err(Refusal::Missing));
        assert_eq!(check(Some("Bearerabc123"), t), Err(Refusal::Missing));
        assert_eq!(check(Some("bearer nope"), t), Err(Refusal::Wrong));
        assert_eq!(check(Some("Bearer "), t), Err(Refusal::Wrong));
        assert!(Refusal::Missing.challenge().starts_with("Bearer realm="));
        assert!(
            Refusal::Wrong
                .challenge()
                .contains("error=\"invalid_token\"")
        );
    }

    #[test]
    fn a_generated_token_is_kept_across_restarts() {
        let dir = std::env::temp_dir().join(format!("kovacs-token-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let (first, generated) = load_or_create(&dir, None).unwrap();
        assert!(generated);
        assert_eq!(first.len(), 64);
        let (again, generated) = load_or_create(&dir, None).unwrap();
        assert!(!generated);
        assert_eq!(first, again);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(dir.join(TOKEN_FILE))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o077, 0, "the token file is private");
        }
        let (configured, generated) = load_or_create(&dir, Some("mine")).unwrap();
        assert_eq!((configured.as_str(), generated), ("mine", false));
        let _ = std::fs::remove_dir_all(&dir);
    }
}
