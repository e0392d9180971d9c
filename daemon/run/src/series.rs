//! What a realization yields: a steady value or a per-frame series. Plain data, shared by the
//! measurement that makes it, the analysis that reads it and the results that report it.

use serde::{Deserialize, Serialize};

/// A steady state as measured on one rig.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SteadyValue {
    pub gamma: f64,
    /// Horizontal temperature T, J, and its standard error.
    pub temperature: f64,
    pub temperature_err: f64,
    /// Vertical temperature Tz, J, where frames carry it.
    pub tz: Option<f64>,
    /// Kurtosis K, where frames carry it.
    pub kurtosis: Option<f64>,
    /// Rig seconds from the drive command to detection.
    pub detected_after: f64,
    /// Test windows it took.
    pub windows: u32,
}

/// The per-frame series of one realization, the time axis zeroed at its last switch as
/// located in the scope trace.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Series {
    pub t: Vec<f64>,
    pub temperature: Vec<f64>,
    /// Empty when the frames lack Tz (or K).
    pub tz: Vec<f64>,
    pub kurtosis: Vec<f64>,
    /// The located switch instants, seconds after the located trigger edge.
    pub switches: Vec<f64>,
    /// Durations of the located changes, s.
    pub ramps: Vec<f64>,
}

impl Series {
    /// Seconds between the first and the last located switch (the realized t_w).
    pub fn span_between_switches(&self) -> Option<f64> {
        match self.switches.as_slice() {
            [first, .., last] => Some(last - first),
            _ => None,
        }
    }
}
