//! Configuration of the serial trigger box, as it appears in a rig file:
//!
//! ```toml
//! [trigger_box]
//! port = "/dev/ttyACM0"   # better a udev symlink that names the box
//! baud = 115200
//! timeout = 0.25          # s, per query (ID?, ARM, STATUS?, TIME?)
//! fire_timeout = 0.5      # s, for FIRE
//! clock_samples = 4       # TIME? round trips per clock refresh
//! [trigger_box.retry]     # queries only; FIRE is never retried
//! attempts = 4
//! initial = 0.05
//! max = 1.0
//! ```

use crate::retry::Backoff;
use crate::secs;
use serde::{Deserialize, Serialize};
use std::time::Duration;

/// How to reach the box and how patient to be with it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TriggerBoxConfig {
    /// Serial device the box enumerates as.
    pub port: String,
    /// Line rate; 8 data bits, no parity, 1 stop bit, no flow control. A USB CDC box ignores
    /// it, a UART bridge needs it to match the firmware.
    pub baud: u32,
    /// Deadline of each query, seconds. A box answers in well under 10 ms; the margin covers a
    /// loaded host, and a dead box is still found out quickly.
    #[serde(with = "secs")]
    pub timeout: Duration,
    /// Deadline of `FIRE`, seconds: longer than a query's, since the box replies only after
    /// the edge, and a timed-out `FIRE` cannot be retried.
    #[serde(with = "secs")]
    pub fire_timeout: Duration,
    /// Retry of the idempotent requests on a timeout or a dropped link (which reopens the
    /// port first).
    pub retry: Backoff,
    /// `TIME?` round trips per clock refresh, combined into the anchor of the map. More
    /// give a better chance of short, undisturbed round trips, at ~1 ms each.
    pub clock_samples: u32,
}

impl Default for TriggerBoxConfig {
    fn default() -> Self {
        TriggerBoxConfig {
            port: "/dev/ttyACM0".into(),
            baud: 115_200,
            timeout: Duration::from_millis(250),
            fire_timeout: Duration::from_millis(500),
            retry: Backoff::default(),
            clock_samples: 4,
        }
    }
}

/// A configuration that cannot work, naming the field.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("trigger box config: `{field}` {message}")]
pub struct ConfigError {
    pub field: &'static str,
    pub message: &'static str,
}

impl TriggerBoxConfig {
    /// Refuses values no box can be driven with.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let fail = |field, message| Err(ConfigError { field, message });
        if self.baud == 0 {
            return fail("baud", "must be positive");
        }
        if self.timeout.is_zero() {
            return fail("timeout", "must be positive");
        }
        if self.fire_timeout.is_zero() {
            return fail("fire_timeout", "must be positive");
        }
        if self.clock_samples == 0 {
            return fail("clock_samples", "must be at least 1");
        }
        if self.retry.attempts == 0 {
            return fail(
                "retry.attempts",
                "must be at least 1 (the first try counts)",
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_fills_in_defaults_and_refuses_unknown_fields() {
        let c: TriggerBoxConfig = toml::from_str("port = \"/dev/pts/9\"\ntimeout = 0.1").unwrap();
        assert_eq!(c.port, "/dev/pts/9");
        assert_eq!(c.timeout, Duration::from_millis(100));
        assert_eq!(c.baud, 115_200);
        assert_eq!(c.retry, Backoff::default());
        assert!(toml::from_str::<TriggerBoxConfig>("bauds = 9600").is_err());
        assert!(toml::from_str::<TriggerBoxConfig>("timeout = -1.0").is_err());
        let round = toml::to_string(&TriggerBoxConfig::default()).unwrap();
        assert_eq!(
            toml::from_str::<TriggerBoxConfig>(&round).unwrap(),
            TriggerBoxConfig::default()
        );
    }

    #[test]
    fn validation_names_the_field() {
        assert_eq!(TriggerBoxConfig::default().validate(), Ok(()));
        let c = TriggerBoxConfig {
            clock_samples: 0,
            ..Default::default()
        };
        assert_eq!(c.validate().unwrap_err().field, "clock_samples");
    }
}
