//! The vibration controller and its shaker.

use crate::error::Result;
use crate::units::{Gamma, Hertz, RigTime};
use serde::{Deserialize, Serialize};
use std::future::Future;

/// A sinusoidal drive of the plates, z = A sin(omega t), set by its frequency and level.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Drive {
    pub frequency: Hertz,
    pub gamma: Gamma,
}

/// What the controller reports about itself.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ShakerStatus {
    /// Whether the plates are being driven. `false` is the safe state.
    pub running: bool,
    /// The drive last accepted, if running.
    pub setpoint: Option<Drive>,
    /// Whether the level is still moving towards the setpoint (ramping).
    pub ramping: bool,
    /// Alarm conditions the controller raises (over-level, over-travel, overheating ...).
    pub alarms: Vec<String>,
}

/// Limits checked before any command reaches the controller.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ShakerLimits {
    /// The highest level the rig may be driven at.
    pub max_gamma: Gamma,
    /// Frequencies the shaker may be driven at, in Hz (inclusive).
    pub min_frequency: Hertz,
    pub max_frequency: Hertz,
}

impl ShakerLimits {
    /// Refuses a drive outside the limits with an [`crate::ErrorKind::OutOfRange`] error that
    /// names the offending quantity.
    pub fn check(&self, drive: &Drive) -> Result<()> {
        use crate::error::{DriverError, ErrorKind, Instrument};
        if drive.gamma > self.max_gamma {
            return Err(DriverError::new(
                Instrument::Shaker,
                ErrorKind::OutOfRange,
                format!(
                    "Gamma {} is above the rig limit {}",
                    drive.gamma.value(),
                    self.max_gamma.value()
                ),
            ));
        }
        if drive.frequency < self.min_frequency || drive.frequency > self.max_frequency {
            return Err(DriverError::new(
                Instrument::Shaker,
                ErrorKind::OutOfRange,
                format!(
                    "frequency {} Hz is outside [{}, {}] Hz",
                    drive.frequency.value(),
                    self.min_frequency.value(),
                    self.max_frequency.value()
                ),
            ));
        }
        Ok(())
    }
}

/// The closed-loop vibration controller.
///
/// Safe state: not driven (`stop`). Every protocol path ends there, and a link loss to a real
/// controller must end there too (its watchdog).
pub trait Shaker: Send {
    /// The limits this shaker enforces before writing anything.
    fn limits(&self) -> ShakerLimits;

    /// Commands a new drive. Returns the rig time at which the controller accepted it; the
    /// plate level then moves to the new setpoint at once or at the controller's ramp rate, so
    /// the physical change starts at or after the returned instant and is located afterwards
    /// from the oscilloscope trace. Refused with `OutOfRange` when it breaks [`Self::limits`].
    fn set_drive(&mut self, drive: Drive) -> impl Future<Output = Result<RigTime>> + Send;

    /// Stops driving. Safe in any state and repeatable: stopping a stopped shaker succeeds.
    /// Returns once the controller has accepted the stop (the plate coasts down afterwards).
    fn stop(&mut self) -> impl Future<Output = Result<()>> + Send;

    /// The controller's current state.
    fn status(&mut self) -> impl Future<Output = Result<ShakerStatus>> + Send;
}
