//! The Modbus shaker's configuration (TOML `[shaker]`): where the controller is, its register
//! map, the rig's limits, and the link and watchdog timing.
//!
//! ```toml
//! [shaker]
//! address = "192.168.10.20:502"   # Modbus TCP, or Modbus RTU on a serial port:
//! # serial = { path = "/dev/ttyUSB0", baud_rate = 19200, parity = "even", stop_bits = 1 }
//! unit_id = 1
//! ramp_rate = 0.0                  # Gamma/s written at connect; 0 = jump
//! heartbeat_interval = 0.2         # s
//! watchdog_timeout = 1.0           # s, written to the controller at connect
//! request_timeout = 0.5            # s per request
//! [shaker.limits]                  # required: the rig's safety envelope
//! max_gamma = 8.0
//! min_frequency = 20.0
//! max_frequency = 1000.0
//! max_step = 4.0                   # optional: largest jump |new - current| Gamma
//! max_ramp_rate = 10.0             # optional: Gamma/s
//! [shaker.map]                     # optional overrides of the default register map
//! [shaker.backoff]                 # optional: attempts, initial, max (s)
//! ```

use crate::error::{DriverError, ErrorKind, Instrument, Result};
use crate::modbus::map::RegisterMap;
use crate::modbus::serial::SerialConfig;
use crate::retry::Backoff;
use crate::secs;
use crate::shaker::{Drive, ShakerLimits};
use crate::units::{Gamma, Hertz};
use serde::{Deserialize, Serialize};
use std::net::SocketAddr;
use std::time::Duration;

/// The rig's limits, checked before anything is written.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModbusShakerLimits {
    /// TOML `max_gamma`: the highest level.
    pub max_gamma: Gamma,
    /// TOML `min_frequency`, Hz (inclusive).
    pub min_frequency: Hertz,
    /// TOML `max_frequency`, Hz (inclusive).
    pub max_frequency: Hertz,
    /// TOML `max_step`: the largest change |new - current| of the Gamma setpoint in one
    /// `set_drive` while the controller jumps (`ramp_rate = 0`); starting from stopped counts
    /// from 0. With a ramp, `max_ramp_rate` bounds the change instead. Absent: no bound.
    #[serde(default)]
    pub max_step: Option<Gamma>,
    /// TOML `max_ramp_rate`: the fastest ramp, Gamma/s. Absent: no bound.
    #[serde(default)]
    pub max_ramp_rate: Option<f64>,
}

impl ModbusShakerLimits {
    /// The limits of the `Shaker` trait.
    pub fn shaker_limits(&self) -> ShakerLimits {
        ShakerLimits {
            max_gamma: self.max_gamma,
            min_frequency: self.min_frequency,
            max_frequency: self.max_frequency,
        }
    }

    /// Refuses a drive beyond the limits, including a jump too large from `current`.
    pub fn check(&self, drive: &Drive, current: Gamma, ramp_rate: f64) -> Result<()> {
        self.shaker_limits().check(drive)?;
        if let Some(max_step) = self.max_step
            && ramp_rate == 0.0
        {
            let step = (drive.gamma.value() - current.value()).abs();
            if step > max_step.value() {
                return Err(out_of_range(format!(
                    "Gamma step {step} (from {} to {}) is above the rig limit {} for a jump; \
                     set a ramp rate or step in smaller changes",
                    current.value(),
                    drive.gamma.value(),
                    max_step.value()
                )));
            }
        }
        Ok(())
    }

    /// Refuses a ramp rate that is negative, not finite, or above `max_ramp_rate`.
    pub fn check_ramp_rate(&self, rate: f64) -> Result<()> {
        if !rate.is_finite() || rate < 0.0 {
            return Err(out_of_range(format!(
                "ramp rate {rate} Gamma/s must be finite and non-negative"
            )));
        }
        if let Some(max) = self.max_ramp_rate
            && rate > max
        {
            return Err(out_of_range(format!(
                "ramp rate {rate} Gamma/s is above the rig limit {max} Gamma/s"
            )));
        }
        Ok(())
    }
}

pub(crate) fn out_of_range(message: String) -> DriverError {
    DriverError::new(Instrument::Shaker, ErrorKind::OutOfRange, message)
}

/// TOML `[shaker]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModbusShakerConfig {
    /// TOML `address`: the controller's Modbus TCP address, for
    /// [`crate::modbus::ModbusShaker::connect`]. Absent when the link is built in code.
    #[serde(default)]
    pub address: Option<SocketAddr>,
    /// TOML `serial`: a serial port for Modbus RTU instead of `address`.
    #[serde(default)]
    pub serial: Option<SerialConfig>,
    /// TOML `unit_id` (default 1): the Modbus unit (slave) id.
    #[serde(default = "default_unit_id")]
    pub unit_id: u8,
    /// TOML `[limits]`, required.
    pub limits: ModbusShakerLimits,
    /// TOML `[map]`: the register map (default: the documented map).
    #[serde(default)]
    pub map: RegisterMap,
    /// TOML `ramp_rate` (default 0 = jump): Gamma/s, written to the controller at connect.
    #[serde(default)]
    pub ramp_rate: f64,
    /// TOML `heartbeat_interval` (default 0.2 s), at most a third of `watchdog_timeout` so
    /// that a lost beat or two never trips the watchdog.
    #[serde(default = "default_heartbeat", with = "secs")]
    pub heartbeat_interval: Duration,
    /// TOML `watchdog_timeout` (default 1.0 s, 0.01 to 65.535 s): written to the controller at
    /// connect; the longest the shaker stays driven after the driver goes silent.
    #[serde(default = "default_watchdog", with = "secs")]
    pub watchdog_timeout: Duration,
    /// TOML `request_timeout` (default 0.5 s): the deadline of one request.
    #[serde(default = "default_request_timeout", with = "secs")]
    pub request_timeout: Duration,
    /// TOML `[backoff]`: retries of idempotent requests (default 4 tries from 50 ms).
    #[serde(default)]
    pub backoff: Backoff,
}

fn default_unit_id() -> u8 {
    1
}
fn default_heartbeat() -> Duration {
    Duration::from_millis(200)
}
fn default_watchdog() -> Duration {
    Duration::from_secs(1)
}
fn default_request_timeout() -> Duration {
    Duration::from_millis(500)
}

impl ModbusShakerConfig {
    /// The defaults around the given limits.
    pub fn new(limits: ModbusShakerLimits) -> Self {
        ModbusShakerConfig {
            address: None,
            serial: None,
            unit_id: default_unit_id(),
            limits,
            map: RegisterMap::default(),
            ramp_rate: 0.0,
            heartbeat_interval: default_heartbeat(),
            watchdog_timeout: default_watchdog(),
            request_timeout: default_request_timeout(),
            backoff: Backoff::default(),
        }
    }

    /// Refuses a configuration that cannot work or is unsafe, before anything is written.
    pub fn validate(&self) -> Result<()> {
        self.map
            .validate()
            .map_err(|e| out_of_range(e.to_string()))?;
        if self.address.is_some() && self.serial.is_some() {
            return Err(out_of_range(
                "give the controller an `address` or a `serial` port, not both".into(),
            ));
        }
        let l = &self.limits;
        if l.min_frequency > l.max_frequency {
            return Err(out_of_range(format!(
                "limits: min_frequency {} is above max_frequency {}",
                l.min_frequency, l.max_frequency
            )));
        }
        l.check_ramp_rate(self.ramp_rate)?;
        let ms = self.watchdog_timeout.as_millis();
        if !(10..=65535).contains(&ms) {
            return Err(out_of_range(format!(
                "watchdog_timeout {:?} is outside 0.01 to 65.535 s (a u16 of ms)",
                self.watchdog_timeout
            )));
        }
        if self.heartbeat_interval.is_zero() || self.heartbeat_interval * 3 > self.watchdog_timeout
        {
            return Err(out_of_range(format!(
                "heartbeat_interval {:?} must be positive and at most a third of \
                 watchdog_timeout {:?}",
                self.heartbeat_interval, self.watchdog_timeout
            )));
        }
        if self.request_timeout.is_zero() {
            return Err(out_of_range("request_timeout must be positive".into()));
        }
        Ok(())
    }

    /// The watchdog timeout as the controller's register holds it.
    pub(crate) fn watchdog_ms(&self) -> u16 {
        self.watchdog_timeout.as_millis().min(65535) as u16
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINIMAL: &str =
        "[limits]\nmax_gamma = 8.0\nmin_frequency = 20.0\nmax_frequency = 1000.0\n";

    #[test]
    fn a_minimal_config_gets_the_documented_defaults() {
        let c: ModbusShakerConfig = toml::from_str(MINIMAL).unwrap();
        assert_eq!(c.address, None);
        assert_eq!(c.serial, None);
        assert_eq!(c.unit_id, 1);
        assert_eq!(c.map, RegisterMap::default());
        assert_eq!(c.ramp_rate, 0.0);
        assert_eq!(c.heartbeat_interval, Duration::from_millis(200));
        assert_eq!(c.watchdog_timeout, Duration::from_secs(1));
        assert_eq!(c.request_timeout, Duration::from_millis(500));
        assert_eq!(c.backoff, Backoff::default());
        assert_eq!(c.limits.max_step, None);
        c.validate().unwrap();
        assert_eq!(c, ModbusShakerConfig::new(c.limits));
    }

    #[test]
    fn a_full_config_parses_and_typos_are_refused() {
        let text = format!(
            "address = \"127.0.0.1:1502\"\nunit_id = 3\nramp_rate = 2.5\nheartbeat_interval = 0.1\n\
             watchdog_timeout = 0.5\nrequest_timeout = 0.25\n{MINIMAL}max_step = 4.0\n\
             max_ramp_rate = 10.0\n[map]\nheartbeat = 40\n[backoff]\nattempts = 2\n"
        );
        let c: ModbusShakerConfig = toml::from_str(&text).unwrap();
        assert_eq!(c.address, Some("127.0.0.1:1502".parse().unwrap()));
        assert_eq!(c.unit_id, 3);
        assert_eq!(c.map.heartbeat, 40);
        assert_eq!(c.limits.max_step, Some(Gamma::new(4.0).unwrap()));
        assert_eq!(c.backoff.attempts, 2);
        c.validate().unwrap();
        assert!(
            toml::from_str::<ModbusShakerConfig>(&format!("heartbeat = 1\n{MINIMAL}")).is_err()
        );
        assert!(
            toml::from_str::<ModbusShakerConfig>("unit_id = 1").is_err(),
            "limits are required"
        );
        let both = format!("serial = {{ path = \"/dev/ttyUSB0\" }}\n{text}");
        let c: ModbusShakerConfig = toml::from_str(&both).unwrap();
        assert_eq!(c.serial.as_ref().unwrap().baud_rate, 19200);
        assert!(c.validate().unwrap_err().message.contains("not both"));
    }

    #[test]
    fn unsafe_timing_and_ramps_are_refused() {
        let mut c: ModbusShakerConfig = toml::from_str(MINIMAL).unwrap();
        c.heartbeat_interval = Duration::from_millis(400);
        assert_eq!(c.validate().unwrap_err().kind, ErrorKind::OutOfRange);
        let mut c: ModbusShakerConfig = toml::from_str(MINIMAL).unwrap();
        c.watchdog_timeout = Duration::from_secs(70);
        assert!(
            c.validate()
                .unwrap_err()
                .message
                .contains("watchdog_timeout")
        );
        let mut c: ModbusShakerConfig = toml::from_str(MINIMAL).unwrap();
        c.limits.max_ramp_rate = Some(1.0);
        c.ramp_rate = 2.0;
        assert!(c.validate().unwrap_err().message.contains("ramp rate"));
    }

    #[test]
    fn a_jump_beyond_max_step_is_refused_but_a_ramp_is_not() {
        let mut l: ModbusShakerLimits = toml::from_str::<ModbusShakerConfig>(MINIMAL)
            .unwrap()
            .limits;
        l.max_step = Some(Gamma::new(2.0).unwrap());
        let d = Drive {
            frequency: Hertz::new(180.0).unwrap(),
            gamma: Gamma::new(5.0).unwrap(),
        };
        let e = l.check(&d, Gamma::new(2.5).unwrap(), 0.0).unwrap_err();
        assert_eq!(e.kind, ErrorKind::OutOfRange);
        assert!(e.message.contains("step"), "{e}");
        l.check(&d, Gamma::new(3.5).unwrap(), 0.0).unwrap();
        l.check(&d, Gamma::ZERO, 1.0).unwrap();
    }
}
