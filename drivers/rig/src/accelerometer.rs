//! The plate accelerometer.

use crate::error::Result;
use crate::units::{Gamma, Hertz, RigTime};
use serde::Serialize;
use std::future::Future;

/// One acquisition of the plate's acceleration.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct AccelReading {
    /// The end of the acquisition window.
    pub at: RigTime,
    /// Vertical amplitude at the drive frequency, in units of g.
    pub gamma: Gamma,
    /// Horizontal amplitudes (x, y) at the drive frequency, in units of g: zero for a level
    /// plate, so they serve to level it.
    pub horizontal: [f64; 2],
}

/// Measures the drive the plates actually receive.
pub trait Accelerometer: Send {
    /// Acquires for `cycles` whole periods of `frequency` starting now and returns the
    /// amplitude at that frequency (a sine fit over whole cycles). Returns at the end of the
    /// window: rig time advances by `cycles / frequency`. Reading has no effect on the rig.
    fn read(
        &mut self,
        frequency: Hertz,
        cycles: u32,
    ) -> impl Future<Output = Result<AccelReading>> + Send;
}
