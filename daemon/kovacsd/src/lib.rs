//! `kovacsd`: the command line's subcommands that are more than a call into the run core, the
//! HTTP service and its panel, the figures of a run, and the emulated lab rig.

pub mod emulate;
pub mod md_cli;
pub mod plot;
pub mod serve;
pub mod track_cli;
