//! Molecular dynamics of the vibrated layer (the paper's Appendix B): soft frictional spheres
//! between two plates that shake together, periodic in x and y. See docs/MD.md for the model,
//! the contact constants, the integrator and the measurement criteria.
//!
//! - [`params`]: the parameters and the analytic binary collision they imply;
//! - [`system`]: the engine ([`MdSystem`]): state, contact law, integrator, observables;
//! - [`steady`]: steady-state means with transient removal and block standard errors;
//! - [`branch`]: fresh steady states branched from one trajectory, and replicas in parallel;
//! - [`collide`]: the binary collision measured against the analytic e_n and t_c.

mod barrier;
pub mod branch;
pub mod collide;
mod error;
mod kernels;
mod neighbour;
pub mod params;
mod sieve;
pub mod steady;
pub mod system;

pub use error::MdError;
pub use params::{ContactConstants, GRAVITY, MdParams};
pub use system::{Energy, MdSystem, Observables, Storage};

#[cfg(test)]
mod tests;
