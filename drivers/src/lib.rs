//! The lab's instrument drivers behind the traits of `kovacs-rig`: the Keysight scope over
//! SCPI, the Modbus shaker controller and DAQ, the serial trigger box, the Phantom's .cine
//! files, the lab rig built from them, and protocol-level emulators of each instrument.
//!
//! The traits, units and errors are re-exported here under their old paths, so that a driver
//! reads `crate::units::Gamma` as it always has.

pub use kovacs_rig::{
    accelerometer, camera, clock, edges, error, oscilloscope, rig, shaker, units,
};

pub mod cine;
pub mod keysight;
pub mod lab;
pub mod modbus;
pub mod retry;
mod secs;
pub mod trigger_box;

pub use accelerometer::{AccelReading, Accelerometer};
pub use camera::{Camera, CameraImage, CameraTrigger, Clip, Frame, FrameData, Moments, Particles};
pub use clock::Clock;
pub use error::{DriverError, ErrorKind, Instrument};
pub use oscilloscope::{Oscilloscope, ScopeSignal, Trace};
pub use rig::{Rig, RigKind, RigPool};
pub use shaker::{Drive, Shaker, ShakerLimits, ShakerStatus};
pub use units::{G0, Gamma, Hertz, RigTime};
