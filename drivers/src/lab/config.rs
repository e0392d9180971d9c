//! The rig config file (TOML): which driver talks to which instrument, where, and within which
//! limits. Read whole and checked before anything connects, so a wrong file is refused at
//! start with a message that names the field.

use crate::keysight::KeysightConfig;
use crate::lab::frame_link::FrameLinkConfig;
use crate::lab::phantom::PhantomFolderConfig;
use crate::modbus::{LabJackConfig, ManualShakerConfig, ModbusShakerConfig};
use crate::trigger_box::TriggerBoxConfig;
use serde::Deserialize;
use std::path::Path;

#[derive(Debug, thiserror::Error)]
pub enum RigConfigError {
    #[error("cannot read rig config {path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    #[error("rig config {origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("rig config {origin}: `{field}` {message}")]
    Invalid {
        origin: String,
        field: String,
        message: String,
    },
}

/// The whole rig.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigConfig {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// The vibration system's rated range (its data sheet): no configured limit may exceed it.
    pub rated: RatedRange,
    pub shaker: ShakerSection,
    pub accelerometer: AccelerometerSection,
    pub scope: ScopeSection,
    pub trigger: TriggerSection,
    pub camera: CameraSection,
    /// The file text, recorded with every run.
    #[serde(skip)]
    pub source: String,
}

/// What the shaker, amplifier and controller can do at all.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RatedRange {
    pub max_gamma: f64,
    pub min_frequency: f64,
    pub max_frequency: f64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "driver", rename_all = "kebab-case")]
pub enum ShakerSection {
    /// A closed-loop controller on Modbus TCP (`crate::modbus::ModbusShaker`).
    ModbusTcp(ModbusShakerConfig),
    /// The same controller on Modbus RTU over a serial line (`serial = { path = ... }`).
    ModbusRtu(ModbusShakerConfig),
    /// The operator sets the level by hand; the accelerometer confirms it.
    Manual(ManualShakerConfig),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "driver", rename_all = "kebab-case")]
pub enum AccelerometerSection {
    /// A triaxial accelerometer on a LabJack T7-style Modbus TCP DAQ.
    Labjack(LabJackConfig),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "driver", rename_all = "kebab-case")]
pub enum ScopeSection {
    /// Keysight InfiniiVision 2000 X-Series over SCPI on TCP.
    Keysight(KeysightConfig),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "driver", rename_all = "kebab-case")]
pub enum TriggerSection {
    /// The serial trigger box (`crate::trigger_box`).
    SerialBox(TriggerBoxConfig),
}

#[derive(Debug, Clone, Deserialize)]
#[serde(tag = "driver", rename_all = "kebab-case")]
pub enum CameraSection {
    /// Frames over a TCP frame link (`crate::lab::frame_link`).
    FrameLink(FrameLinkConfig),
    /// The Phantom's clips, as its software saves them into a folder (`crate::lab::phantom`).
    PhantomFolder(PhantomFolderConfig),
}

impl RigConfig {
    pub fn load(path: &Path) -> Result<RigConfig, RigConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| RigConfigError::Io {
            path: path.display().to_string(),
            source,
        })?;
        RigConfig::from_toml(&text, &path.display().to_string())
    }

    pub fn from_toml(text: &str, origin: &str) -> Result<RigConfig, RigConfigError> {
        let mut config: RigConfig = toml::from_str(text).map_err(|e| RigConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string(),
        })?;
        config.source = text.to_string();
        config.validate(origin)?;
        Ok(config)
    }

    fn validate(&self, origin: &str) -> Result<(), RigConfigError> {
        let bad = |field: &str, message: String| RigConfigError::Invalid {
            origin: origin.to_string(),
            field: field.to_string(),
            message,
        };
        let r = self.rated;
        for (field, v) in [
            ("rated.max_gamma", r.max_gamma),
            ("rated.min_frequency", r.min_frequency),
            ("rated.max_frequency", r.max_frequency),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(bad(field, format!("must be finite and > 0, got {v}")));
            }
        }
        let (prefix, limits) = match &self.shaker {
            ShakerSection::ModbusTcp(c) => {
                if c.address.is_none() {
                    return Err(bad(
                        "shaker.address",
                        "is missing: the controller's host:port".into(),
                    ));
                }
                ("shaker.limits", c.limits.shaker_limits())
            }
            ShakerSection::ModbusRtu(c) => {
                if c.serial.is_none() {
                    return Err(bad(
                        "shaker.serial",
                        "is missing: the controller's serial line (`serial = { path = ... }`)"
                            .into(),
                    ));
                }
                if c.address.is_some() {
                    return Err(bad(
                        "shaker.address",
                        "is for modbus-tcp; a modbus-rtu controller is reached by `serial`".into(),
                    ));
                }
                ("shaker.limits", c.limits.shaker_limits())
            }
            ShakerSection::Manual(c) => ("shaker.limits", c.limits),
        };
        if limits.max_gamma.value() > r.max_gamma {
            return Err(bad(
                &format!("{prefix}.max_gamma"),
                format!(
                    "= {} is above the controller's rated range (rated.max_gamma = {})",
                    limits.max_gamma.value(),
                    r.max_gamma
                ),
            ));
        }
        if limits.min_frequency.value() < r.min_frequency {
            return Err(bad(
                &format!("{prefix}.min_frequency"),
                format!(
                    "= {} Hz is below the rated range (rated.min_frequency = {})",
                    limits.min_frequency.value(),
                    r.min_frequency
                ),
            ));
        }
        if limits.max_frequency.value() > r.max_frequency {
            return Err(bad(
                &format!("{prefix}.max_frequency"),
                format!(
                    "= {} Hz is above the rated range (rated.max_frequency = {})",
                    limits.max_frequency.value(),
                    r.max_frequency
                ),
            ));
        }
        let AccelerometerSection::Labjack(daq) = &self.accelerometer;
        if daq.address.is_none() {
            return Err(bad(
                "accelerometer.address",
                "is missing: the DAQ's host:port".into(),
            ));
        }
        let ScopeSection::Keysight(scope) = &self.scope;
        if scope.address.trim().is_empty() {
            return Err(bad("scope.address", "is empty".into()));
        }
        let TriggerSection::SerialBox(trigger) = &self.trigger;
        if trigger.port.trim().is_empty() {
            return Err(bad("trigger.port", "is empty".into()));
        }
        match &self.camera {
            CameraSection::FrameLink(camera) => {
                if camera.address.trim().is_empty() {
                    return Err(bad("camera.address", "is empty".into()));
                }
            }
            CameraSection::PhantomFolder(camera) => {
                camera
                    .validate()
                    .map_err(|e| bad(&format!("camera.{}", e.field), e.message))?;
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LAB: &str = include_str!("../../../deploy/lab.toml");

    fn err(text: &str) -> String {
        RigConfig::from_toml(text, "test").unwrap_err().to_string()
    }

    #[test]
    fn the_example_configs_are_valid() {
        let lab = RigConfig::from_toml(LAB, "lab.toml").unwrap();
        assert!(matches!(lab.shaker, ShakerSection::ModbusTcp(_)));
        RigConfig::from_toml(
            include_str!("../../../deploy/lab-emulated.toml"),
            "emulated",
        )
        .unwrap();
    }

    #[test]
    fn an_unknown_driver_is_named() {
        let e = err(&LAB.replace("driver = \"keysight\"", "driver = \"tektronix\""));
        assert!(e.contains("tektronix") && e.contains("keysight"), "{e}");
    }

    #[test]
    fn a_missing_address_is_named() {
        let e = err(&LAB.replace("address = \"192.168.10.20:502\"\n", ""));
        assert!(e.contains("`shaker.address`"), "{e}");
        let e = err(&LAB.replace("address = \"192.168.10.30:5025\"\n", ""));
        assert!(e.contains("address"), "{e}");
    }

    #[test]
    fn an_rtu_controller_needs_its_serial_line() {
        let rtu = LAB.replace("driver = \"modbus-tcp\"", "driver = \"modbus-rtu\"");
        let e = err(&rtu.replace("address = \"192.168.10.20:502\"\n", ""));
        assert!(e.contains("`shaker.serial`"), "{e}");
        let ok = rtu.replace(
            "address = \"192.168.10.20:502\"",
            "serial = { path = \"/dev/ttyUSB0\" }",
        );
        let c = RigConfig::from_toml(&ok, "rtu").unwrap();
        assert!(matches!(c.shaker, ShakerSection::ModbusRtu(_)));
    }

    #[test]
    fn a_limit_above_the_rated_range_is_named() {
        let e = err(&LAB.replace("max_gamma = 20.0", "max_gamma = 30.0"));
        assert!(
            e.contains("`shaker.limits.max_gamma`") && e.contains("rated"),
            "{e}"
        );
        let e = err(&LAB.replace("max_frequency = 1000.0", "max_frequency = 9000.0"));
        assert!(e.contains("`shaker.limits.max_frequency`"), "{e}");
    }

    #[test]
    fn an_unknown_key_is_named() {
        let e = err(&LAB.replace("[rated]", "[rated]\nmax_force = 196.0"));
        assert!(e.contains("max_force"), "{e}");
    }
}
