//! The oscilloscope that times the drive changes against the camera trigger.

use crate::error::Result;
use crate::units::RigTime;
use serde::{Deserialize, Serialize};
use std::future::Future;
use std::time::Duration;

/// The signals the rig wires to the scope, by role; a driver maps roles to its channels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScopeSignal {
    /// The controller's drive-amplitude signal, in volts proportional to the level.
    Drive,
    /// The camera's TTL trigger line.
    Trigger,
}

/// A captured waveform: sample `i` was taken at `t0 + i * dt`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Trace {
    pub signal: ScopeSignal,
    pub t0: RigTime,
    /// Sample interval, in seconds.
    pub dt: f64,
    pub volts: Vec<f32>,
}

impl Trace {
    /// The instant of sample `i`.
    pub fn time_of(&self, i: f64) -> RigTime {
        self.t0 + i * self.dt
    }

    /// The instant just after the last sample.
    pub fn end(&self) -> RigTime {
        self.time_of(self.volts.len() as f64)
    }
}

/// A digital storage oscilloscope used in single-capture mode.
pub trait Oscilloscope: Send {
    /// Arms a single capture of every role's channel that starts when this returns and lasts
    /// `span` of rig time. Re-arming discards a previous capture.
    fn arm(&mut self, span: Duration) -> impl Future<Output = Result<()>> + Send;

    /// The captured trace of `signal`. Waits (in rig time) until the capture is complete;
    /// fails with `State` when nothing was armed.
    fn fetch(&mut self, signal: ScopeSignal) -> impl Future<Output = Result<Trace>> + Send;
}
