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

/// Whether the `Authorization` header value carries `token`. Compares in time independent of
/// where the strings differ, so the token cannot be guessed a byte at a time.
pub fn is_authorized(header: Option<&str>, token: &str) -> bool {
    let Some(given) = header.and_then(|h| h.strip_prefix("Bearer ")) else {
        return false;
    };
    let (a, b) = (given.trim().as_bytes(), token.as_bytes());
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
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
