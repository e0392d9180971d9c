//! The analysis of Appendix C, as pure functions of recorded data: steady-state detection,
//! ensemble averages on a common time axis, waiting-time crossings, and the Kovacs hump.
//! Nothing here touches a rig, so all of it is tested on synthetic curves with known answers.

pub mod bootstrap;
pub mod ensemble;
pub mod hump;
pub mod stats;
pub mod steady;

pub use ensemble::{AveragedCurve, Ensemble};
pub use hump::{Hump, crossing_time, hump, kurtosis_time};
pub use stats::WindowStats;
pub use steady::{SteadyDetector, SteadyVerdict};
