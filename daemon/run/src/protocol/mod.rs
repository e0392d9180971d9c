//! The Kovacs protocol of Appendix C, generic over the rig.
//!
//! - [`config`]: the protocol file.
//! - [`measure`]: what one realization does on one rig (prepare a steady state, record a run
//!   with its switches, locate them in the scope trace).
//! - [`sequencer`]: the five steps, realizations in parallel on independent rigs where the
//!   rig pool allows, averaged and analysed.
//! - [`kinds`]: which experiment a protocol file describes (`kind = ...`).
//! - [`family`]: a family of relaxations from several Gamma_0 to one Gamma_s, the experiment
//!   behind [`stepdown`] (the time-shift collapse of Fig. 4a) and [`manifold`] (the universal
//!   Tz(T) of Fig. 4b).

pub mod config;
pub mod family;
pub mod frames;
pub mod kinds;
pub mod manifold;
pub mod measure;
pub mod progress;
pub mod sequencer;
pub mod stepdown;

pub use config::{Protocol, ProtocolError};
pub use progress::{LiveState, Progress, ProgressEvent};
pub use sequencer::SteadyStates;
pub use sequencer::{Ctx, RunError, run_kovacs};
