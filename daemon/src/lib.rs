//! The Kovacs rig daemon: protocols generic over the rig, their analysis, and the MCAP
//! recorder that logs every run.

pub mod analysis;
pub mod emulate;
pub mod md_cli;
pub mod protocol;
pub mod recorder;
pub mod results;
pub mod tracking;
pub mod runner;
pub mod serve;
