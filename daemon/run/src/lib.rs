//! The run core of the Kovacs rig: protocol files and kinds, what one realization measures on
//! one rig, the scheduler of realizations, the executor that carries every protocol kind from
//! its inputs to its files, the analysis of Appendix C, `results.json` and the MCAP recorder.
//!
//! The command line and the HTTP service (`kovacsd`) both call the one executor; nothing here
//! knows about either.

pub mod analysis;
pub mod family_run;
pub mod protocol;
pub mod recorder;
pub mod results;
pub mod runner;
pub mod scaleout;
