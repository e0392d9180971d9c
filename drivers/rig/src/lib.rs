//! The rig as the protocols see it: one small async trait per instrument kind, the units they
//! speak, the clock every protocol waits on, the error kinds protocols react to, and the
//! location of edges in scope traces.
//!
//! Protocols are generic over a [`RigKind`]: the same code drives the lab rig (the drivers of
//! `kovacs-drivers`) and the simulated one (`kovacs-sim`). This crate is theirs in common and
//! depends on no serial, Modbus or network stack, so the simulator and the run core compile
//! without them. Every trait method documents its physical contract: when it returns relative
//! to the physical effect, its units, and the safe state it leaves the rig in.
//!
//! The traits return `impl Future + Send` so that protocols stay spawnable on a multi-threaded
//! runtime without boxing; implementations may simply write `async fn`.

pub mod accelerometer;
pub mod camera;
pub mod clock;
pub mod edges;
pub mod error;
pub mod oscilloscope;
pub mod rig;
pub mod shaker;
pub mod stats;
pub mod units;

pub use accelerometer::{AccelReading, Accelerometer};
pub use camera::{
    Camera, CameraImage, CameraTrigger, Clip, ClipSource, Frame, FrameData, Located, Moments,
    Particles,
};
pub use clock::Clock;
pub use error::{DriverError, ErrorKind, Instrument};
pub use oscilloscope::{Oscilloscope, ScopeSignal, Trace};
pub use rig::{Rig, RigKind, RigPool, SteadyStart};
pub use shaker::{Drive, Shaker, ShakerLimits, ShakerStatus};
pub use units::{G0, Gamma, Hertz, RigTime};
