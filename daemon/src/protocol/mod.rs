//! The Kovacs protocol of Appendix C, generic over the rig.
//!
//! - [`config`]: the protocol file.
//! - [`measure`]: what one realization does on one rig (prepare a steady state, record a run
//!   with its switches, locate them in the scope trace).
//! - [`sequencer`]: the five steps, realizations in parallel on independent rigs where the
//!   rig pool allows, averaged and analysed.

pub mod config;
pub mod frames;
pub mod measure;
pub mod progress;
pub mod sequencer;

pub use config::{Protocol, ProtocolError};
pub use progress::{LiveState, Progress, ProgressEvent};
pub use sequencer::{Ctx, RunError, run_kovacs};
