//! Protocol files: what a run does, for every kind of experiment, read and validated before
//! anything runs.
//!
//! - [`config`]: the Kovacs protocol of Appendix C.
//! - [`family`]: a family of relaxations from several Gamma_0 to one Gamma_s, the experiment
//!   behind [`stepdown`] (the time-shift collapse of Fig. 4a) and [`manifold`] (the universal
//!   Tz(T) of Fig. 4b), with those two analyses.
//! - [`sections`]: what every kind has in common, and the checks of its numbers.
//! - [`limits`]: the documented range of every number, which the checks read.
//! - [`kinds`]: which experiment a file describes (`kind = ...`), and a protocol of any kind.

pub mod config;
pub mod family;
pub mod kinds;
pub mod limits;
pub mod manifold;
pub mod sections;
pub mod stepdown;

pub use config::{Protocol, ProtocolError};
pub use family::FamilyProtocol;
pub use kinds::{AnyProtocol, ProtocolKind};
pub use sections::Acquisition;
