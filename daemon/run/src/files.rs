//! The files around runs: atomic writes, run names and times, and the recovery of the
//! recordings a crash left unfinished.

use crate::error::RunnerError;
use crate::recorder::{self, Interruption, RecorderError, Recovery};
use serde::Serialize;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime};

/// Writes `path` whole or not at all: a temporary file beside it, synced, then renamed.
pub fn write_atomically(path: &Path, bytes: &[u8]) -> Result<(), RunnerError> {
    use std::io::Write;
    let io = |source| RunnerError::Io {
        path: path.to_path_buf(),
        source,
    };
    let tmp = PathBuf::from(format!("{}.tmp", path.display()));
    let mut f = std::fs::File::create(&tmp).map_err(io)?;
    f.write_all(bytes).map_err(io)?;
    f.sync_all().map_err(io)?;
    drop(f);
    std::fs::rename(&tmp, path).map_err(io)?;
    if let Some(dir) = path.parent()
        && let Ok(d) = std::fs::File::open(if dir.as_os_str().is_empty() {
            Path::new(".")
        } else {
            dir
        })
    {
        let _ = d.sync_all();
    }
    Ok(())
}

/// The recordings under `dir` (to `depth` levels of folders) that a crash left unfinished:
/// `*.mcap` files not ending in the MCAP magic, and `*.mcap.partial` files whose recovery was
/// itself cut short (no `*.mcap` beside them).
pub fn unfinished_recordings(dir: &Path, depth: usize) -> Vec<PathBuf> {
    let mut found = Vec::new();
    let Ok(entries) = std::fs::read_dir(dir) else {
        return found;
    };
    let mut entries: Vec<PathBuf> = entries.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for path in entries {
        if path.is_dir() {
            if depth > 0 {
                found.extend(unfinished_recordings(&path, depth - 1));
            }
            continue;
        }
        let name = path.to_string_lossy();
        if name.ends_with(".mcap") {
            if !ends_with_magic(&path) {
                found.push(path);
            }
        } else if let Some(base) = name.strip_suffix(".mcap.partial") {
            let mcap = PathBuf::from(format!("{base}.mcap"));
            if !mcap.exists() {
                found.push(mcap);
            }
        }
    }
    found
}

/// A cheap test for a finished file: its last bytes are the MCAP magic. [`recorder::recover`]
/// checks the summary itself.
fn ends_with_magic(path: &Path) -> bool {
    use std::io::{Read, Seek, SeekFrom};
    let Ok(mut f) = std::fs::File::open(path) else {
        return true;
    };
    let n = mcap::MAGIC.len() as i64;
    let mut tail = vec![0; mcap::MAGIC.len()];
    f.seek(SeekFrom::End(-n)).is_ok() && f.read_exact(&mut tail).is_ok() && tail == mcap::MAGIC
}

/// What recovery did for one file.
#[derive(Debug, Serialize)]
pub struct Recovered {
    pub path: PathBuf,
    /// `None` when the file turned out finished.
    pub recovery: Option<Recovery>,
    pub error: Option<String>,
}

/// Recovers every unfinished recording under `dir` (see [`unfinished_recordings`]), noting
/// `interruption` in each. Recordings a live process writes are left alone.
pub fn recover_all(paths: &[PathBuf], interruption: &Interruption) -> Vec<Recovered> {
    paths
        .iter()
        .map(|path| match recorder::recover(path, interruption) {
            Ok(recovery) => {
                if let Some(r) = &recovery {
                    tracing::warn!(
                        "recovered the interrupted recording {}: {} messages in {} chunks kept \
                         (original kept as {})",
                        path.display(),
                        r.messages,
                        r.chunks,
                        r.partial.display()
                    );
                }
                Recovered {
                    path: path.clone(),
                    recovery,
                    error: None,
                }
            }
            Err(e) => {
                match &e {
                    RecorderError::InUse { .. } => {
                        tracing::info!("{} is being recorded; left alone", path.display())
                    }
                    e => tracing::error!("cannot recover {}: {e}", path.display()),
                }
                Recovered {
                    path: path.clone(),
                    recovery: None,
                    error: Some(e.to_string()),
                }
            }
        })
        .collect()
}

/// A run name from the protocol and the UTC time, so that runs sort by start. Characters
/// other than letters, digits, `.`, `_` and `-` become `-`, so the name is a safe file name.
pub fn run_id(protocol: &str, at: SystemTime) -> String {
    let c = Civil::of(at);
    let name: String = protocol
        .chars()
        .map(|ch| {
            if ch.is_ascii_alphanumeric() || matches!(ch, '.' | '_' | '-') {
                ch
            } else {
                '-'
            }
        })
        .collect();
    let name = name.trim_start_matches('.');
    format!(
        "{}-{:04}{:02}{:02}-{:02}{:02}{:02}",
        if name.is_empty() { "run" } else { name },
        c.year,
        c.month,
        c.day,
        c.hour,
        c.minute,
        c.second
    )
}

/// RFC 3339 UTC time with milliseconds, e.g. `2026-12-15T18:55:39.123Z`.
pub fn rfc3339(at: SystemTime) -> String {
    let c = Civil::of(at);
    format!(
        "{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z",
        c.year, c.month, c.day, c.hour, c.minute, c.second, c.millis
    )
}

/// A UTC calendar time.
struct Civil {
    year: i64,
    month: i64,
    day: i64,
    hour: u64,
    minute: u64,
    second: u64,
    millis: u32,
}

impl Civil {
    fn of(at: SystemTime) -> Civil {
        let d = at
            .duration_since(SystemTime::UNIX_EPOCH)
            .unwrap_or(Duration::ZERO);
        let secs = d.as_secs();
        let (days, rem) = (secs / 86_400, secs % 86_400);
        // Civil date from days since 1970-01-01 (H. Hinnant's algorithm).
        let z = days as i64 + 719_468;
        let era = z.div_euclid(146_097);
        let doe = z.rem_euclid(146_097);
        let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
        let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
        let mp = (5 * doy + 2) / 153;
        let day = doy - (153 * mp + 2) / 5 + 1;
        let month = if mp < 10 { mp + 3 } else { mp - 9 };
        let year = yoe + era * 400 + i64::from(month <= 2);
        Civil {
            year,
            month,
            day,
            hour: rem / 3600,
            minute: rem / 60 % 60,
            second: rem % 60,
            millis: d.subsec_millis(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calendar_times_match_known_dates() {
        let at = |s: u64| SystemTime::UNIX_EPOCH + Duration::from_secs(s);
        assert_eq!(rfc3339(at(0)), "1970-01-01T00:00:00.000Z");
        // 2000-02-29 (a leap day of a century leap year) 12:34:56.
        assert_eq!(rfc3339(at(951_827_696)), "2000-02-29T12:34:56.000Z");
        assert_eq!(
            rfc3339(at(1_781_539_200) + Duration::from_millis(5)),
            "2026-06-15T16:00:00.005Z"
        );
        assert_eq!(run_id("p", at(951_827_696)), "p-20000229-123456");
    }

    #[test]
    fn run_ids_are_safe_file_names() {
        let id = run_id("../etc/pass wd", SystemTime::UNIX_EPOCH);
        assert!(!id.contains('/') && !id.starts_with('.'), "{id}");
        assert_eq!(run_id("", SystemTime::UNIX_EPOCH), "run-19700101-000000");
    }
}
