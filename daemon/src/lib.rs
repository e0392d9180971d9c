//! The Kovacs rig daemon: protocols generic over the rig, their analysis, and the MCAP
//! recorder that logs every run.

pub mod analysis;
pub mod emulate;
pub mod family_run;
pub mod md_cli;
pub mod plot;
pub mod protocol;
pub mod recorder;
pub mod results;
pub mod runner;
pub mod scaleout;
pub mod serve;
pub mod tracking;
