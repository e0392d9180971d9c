//! The simulated Kovacs rig: a digital twin of the vibrated layer that stands in for the lab in
//! tests and for planning.
//!
//! A [`scene`] says what is modelled: the physics engine (the kinetic two-temperature model of
//! the paper's Theory section, or particles) and each instrument's fidelity. The simulated
//! instruments implement the `kovacs-drivers` traits over one shared [`world`], whose clock
//! moves only when a protocol waits.

pub mod kinetic;
mod math;
pub mod ode;
