//! End-to-end tests: the daemon's protocol against the simulated rig, and what it records.
//! One binary, modules by purpose.

mod abort;
mod common;
mod exact;
mod exact_family;
mod family_kinetic;
mod jobs;
mod mcap_file;
mod md_protocol;
mod merge;
mod protocol;
mod switch_location;
