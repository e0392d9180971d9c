//! The rig as the protocols see it: one small async trait per instrument kind, the units they
//! speak, the clock every protocol waits on, and the error kinds protocols react to.
//!
//! Protocols are generic over a [`RigKind`]: the same code drives the lab rig and the simulated
//! one in `kovacs-sim`. Every trait method documents its physical contract: when it returns
//! relative to the physical effect, its units, and the safe state it leaves the rig in.
//!
//! The traits return `impl Future + Send` so that protocols stay spawnable on a multi-threaded
//! runtime without boxing; implementations may simply write `async fn`.

pub mod accelerometer;
pub mod camera;
pub mod cine;
pub mod clock;
pub mod edges;
pub mod error;
pub mod keysight;
pub mod lab;
pub mod modbus;
pub mod oscilloscope;
pub mod retry;
pub mod rig;
mod secs;
pub mod shaker;
pub mod trigger_box;
pub mod units;

pub use accelerometer::{AccelReading, Accelerometer};
pub use camera::{Camera, CameraImage, CameraTrigger, Clip, Frame, FrameData, Moments, Particles};
pub use clock::Clock;
pub use error::{DriverError, ErrorKind, Instrument};
pub use oscilloscope::{Oscilloscope, ScopeSignal, Trace};
pub use rig::{Rig, RigKind, RigPool};
pub use shaker::{Drive, Shaker, ShakerLimits, ShakerStatus};
pub use units::{G0, Gamma, Hertz, RigTime};
