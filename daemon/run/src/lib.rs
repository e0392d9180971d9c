//! The run core of the Kovacs rig: protocol files and kinds, what one realization measures on
//! one rig, the scheduler of realizations, the one executor that carries every protocol kind
//! from its inputs to its files, the analysis of Appendix C, `results.json` and the MCAP
//! recorder.
//!
//! The command line and the HTTP service (`kovacsd`) both call [`executor::execute`]; nothing
//! here knows about either. The modules depend on each other in one direction (a test checks
//! it): `analysis`, `series`, `error` and `recorder` at the bottom; `protocol` and `results`
//! on them; `progress`, `context`, `measure` and `scheduler` above; the `experiment`s, the
//! split run's phases (`scaleout`) and the `executor` at the top; `admission` (what a run will
//! cost, and whether the daemon takes it) beside `measure`, under `target`.

pub mod admission;
pub mod analysis;
pub mod context;
pub mod error;
pub mod eta;
pub mod executor;
pub mod experiment;
pub mod files;
pub mod measure;
pub mod positions;
pub mod progress;
pub mod protocol;
pub mod recorder;
pub mod results;
pub mod scaleout;
pub mod scheduler;
pub mod series;
pub mod target;
#[cfg(test)]
mod testing;

pub use context::Ctx;
pub use error::RunError;
pub use executor::{Experiment, Outcome, RunReport, RunRequest, RunnerError, execute};
pub use experiment::AnyResults;
pub use protocol::{AnyProtocol, Protocol, ProtocolKind};
pub use target::{RigSpec, Target};
