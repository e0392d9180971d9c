//! How often a recording is made durable, and whether it keeps the positions.
//!
//! A flush closes the open chunk and fsyncs the file, so it bounds what a crash (kill -9,
//! power cut) can take: at step boundaries alone that was minutes of lab data (the last step
//! of the default run holds most of its frames), so the writer also flushes once the oldest
//! unflushed message is [`RecorderOptions::flush_interval`] old. Its cost (smaller chunks
//! compress a little worse, one fsync per interval) is measured in BENCHMARKS.md.

use super::RecorderError;
use std::ops::RangeInclusive;
use std::time::Duration;

/// The flush interval when nothing else is asked for: a crash loses about a second.
pub const DEFAULT_FLUSH_INTERVAL: Duration = Duration::from_secs(1);

/// The intervals accepted, in seconds. Below 50 ms the fsyncs and the tiny chunks cost more
/// than they save on a lab disk; above a minute "a crash loses about a second" is no longer
/// true enough to be worth the setting.
pub const FLUSH_INTERVAL_RANGE_S: RangeInclusive<f64> = 0.05..=60.0;

/// The environment variable [`RecorderOptions::from_env`] reads, in seconds.
pub const FLUSH_INTERVAL_ENV: &str = "KOVACSD_FLUSH_INTERVAL";

/// Options of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RecorderOptions {
    /// Longest time a written message waits before the writer flushes it to disk. `None`
    /// flushes at step boundaries and at the end only; that is for measuring what the timed
    /// flush costs, never for a run in the lab.
    pub flush_interval: Option<Duration>,
    /// Whether chunks get MCAP message indexes. Off: no reader needs them (see
    /// [`super::write_options`]); on only to measure what they cost.
    pub message_indexes: bool,
    /// Whether every frame's sphere positions go on `/camera/positions`. On by default: a run
    /// in the lab is worth keeping only with its raw data. Off for planning runs on the twin,
    /// whose true positions cost 8 bytes per sphere and frame (gigabytes over the paper's MD
    /// protocol) and can be made again from the seed.
    pub positions: bool,
}

impl Default for RecorderOptions {
    fn default() -> Self {
        RecorderOptions {
            flush_interval: Some(DEFAULT_FLUSH_INTERVAL),
            message_indexes: false,
            positions: true,
        }
    }
}

impl RecorderOptions {
    /// Options with a flush every `seconds`, refused outside [`FLUSH_INTERVAL_RANGE_S`].
    pub fn with_flush_interval(seconds: f64) -> Result<Self, RecorderError> {
        if !FLUSH_INTERVAL_RANGE_S.contains(&seconds) {
            return Err(RecorderError::FlushInterval(format!(
                "{seconds} s is outside {}..={} s",
                FLUSH_INTERVAL_RANGE_S.start(),
                FLUSH_INTERVAL_RANGE_S.end()
            )));
        }
        Ok(RecorderOptions {
            flush_interval: Some(Duration::from_secs_f64(seconds)),
            ..Self::default()
        })
    }

    /// Flushes at step boundaries and at the end only (see [`Self::flush_interval`]).
    pub fn boundaries_only() -> Self {
        RecorderOptions {
            flush_interval: None,
            ..Self::default()
        }
    }

    /// The defaults, with the interval from [`FLUSH_INTERVAL_ENV`] (seconds) if it is set: the
    /// daemon's setting, read where every recording is created so that `kovacsd run` and
    /// `kovacsd serve` honour it alike. A value that is not a number in range is an error, so
    /// a typo never silently leaves the default.
    pub fn from_env() -> Result<Self, RecorderError> {
        match std::env::var(FLUSH_INTERVAL_ENV) {
            Err(std::env::VarError::NotPresent) => Ok(Self::default()),
            Err(std::env::VarError::NotUnicode(v)) => Err(RecorderError::FlushInterval(format!(
                "{FLUSH_INTERVAL_ENV}={v:?} is not a number of seconds"
            ))),
            Ok(text) => {
                let seconds: f64 = text.trim().parse().map_err(|_| {
                    RecorderError::FlushInterval(format!(
                        "{FLUSH_INTERVAL_ENV}={text:?} is not a number of seconds"
                    ))
                })?;
                Self::with_flush_interval(seconds).map_err(|e| match e {
                    RecorderError::FlushInterval(why) => {
                        RecorderError::FlushInterval(format!("{FLUSH_INTERVAL_ENV}: {why}"))
                    }
                    other => other,
                })
            }
        }
    }

    /// The interval as the `run` metadata states it, in seconds; `none` without one.
    pub(crate) fn metadata_value(&self) -> String {
        self.flush_interval
            .map_or_else(|| "none".to_string(), |d| d.as_secs_f64().to_string())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_range_is_enforced_at_both_ends_and_for_nonsense() {
        assert_eq!(
            RecorderOptions::default().flush_interval,
            Some(Duration::from_secs(1))
        );
        for ok in [0.05, 1.0, 60.0] {
            let o = RecorderOptions::with_flush_interval(ok).unwrap();
            assert_eq!(o.flush_interval, Some(Duration::from_secs_f64(ok)));
        }
        for bad in [0.0, 0.049, 60.01, -1.0, f64::NAN, f64::INFINITY] {
            let e = RecorderOptions::with_flush_interval(bad).unwrap_err();
            assert!(e.to_string().contains("0.05..=60"), "{e}");
        }
        assert_eq!(RecorderOptions::boundaries_only().metadata_value(), "none");
        assert_eq!(RecorderOptions::default().metadata_value(), "1");
    }
}
