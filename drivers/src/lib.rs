//! The lab's instrument drivers behind the traits of `kovacs-rig`: the Keysight scope over
//! SCPI, the Modbus shaker controller and DAQ, the serial trigger box, the lab rig built from
//! them, and protocol-level emulators of each instrument.
//!
//! The traits, units and errors of `kovacs-rig` and the .cine files of `kovacs-cine` are
//! re-exported here under their old paths, so that a driver reads `crate::units::Gamma` as it
//! always has.

pub use kovacs_cine as cine;
pub use kovacs_rig::*;

pub mod keysight;
pub mod lab;
pub mod modbus;
pub mod retry;
mod secs;
pub mod trigger_box;
