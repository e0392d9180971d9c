//! Keysight InfiniiVision 2000 X-Series oscilloscopes (the rig's DSOX2024A) over SCPI on raw
//! TCP, in layers:
//!
//! - [`transport`]: newline-framed TCP with per-exchange timeouts, IEEE 488.2 blocks, and
//!   reconnection on demand;
//! - [`scpi`]: commands, queries, the common commands and the error queue;
//! - [`device`]: [`KeysightScope`], the rig's [`crate::Oscilloscope`];
//! - [`emulator`]: [`ScopeEmulator`], the same scope at the SCPI level in front of any
//!   `Oscilloscope`, with fault injection.

mod capture;
pub mod config;
pub mod device;
pub mod emulator;
pub mod error;
mod link;
pub mod scpi;
pub mod transport;
pub mod waveform;

pub use config::{AcquisitionMode, ChannelConfig, EdgeTrigger, KeysightConfig, Slope};
pub use device::{KeysightScope, Waveform};
pub use emulator::{EmulatorHandle, EmulatorOptions, Fault, Faults, Query, ScopeEmulator};
pub use error::{QueueEntry, ScpiError};
pub use scpi::{Identity, Scpi};
pub use transport::Transport;
pub use waveform::{Preamble, WaveFormat};
