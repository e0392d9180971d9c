//! The simulated Kovacs rig: a digital twin of the vibrated layer that stands in for the lab in
//! tests and for planning.
//!
//! A [`scene`] says what is modelled: the physics engine (the kinetic two-temperature model of
//! the paper's Theory section) and each instrument's fidelity. The simulated instruments of
//! [`rig`] implement the `kovacs-drivers` traits over one shared world per rig, whose clock
//! moves only when a protocol waits.

pub mod kinetic;
mod math;
pub mod md;
mod md_world;
pub mod ode;
pub mod prepared;
pub mod render;
pub mod rig;
pub mod scene;
pub mod world;

pub use rig::{Sim, SimPool, build_rig};
pub use scene::Scene;
