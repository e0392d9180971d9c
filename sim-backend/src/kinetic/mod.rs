//! The two-temperature kinetic model of the paper's *Theory* section (Maynar et al. 2019): a
//! confined layer of inelastic hard spheres whose horizontal temperature `T` and vertical
//! temperature `T_z` obey, to leading order in `ε = (h − σ)/σ`,
//!
//! ```text
//! dT/dt  = √(πT/m) (1+α) ε n σ² [ −(1−α) T + ε² ( −(5α−1)/12 T + (3α+1)/12 T_z ) ]
//! dT_z/dt = (2/3) √(πT/m) (1+α) ε³ n σ² ( (1+α)/2 T − T_z ) + (2 v₀ / (ε σ)) T_z
//! ```
//!
//! The wall (mean velocity `v₀`) heats only `T_z`; collisions pass energy to `T` and dissipate
//! it. `v₀` does not appear in `dT/dt`, so after a switch of the drive `T` keeps its slope and
//! only the anomalous Kovacs hump can occur.
//!
//! - [`params`]: physical parameters ([`KineticParams`]) and the stationary state.
//! - [`theory`]: the closed forms in dimensionless variables ([`LinearTheory`]): stationary
//!   ratio, linearisation, eigenvalues, the hump `H(s)`.
//! - `model`: the right-hand side and its Jacobian, physical and in the integrator's variables.
//! - [`engine`]: [`KineticEngine`], the state integrated through a piecewise-linear drive.

pub mod engine;
mod model;
pub mod params;
pub mod theory;

pub use crate::ode::{Method, SolverStats};
pub use engine::{KineticEngine, SolverConfig};
pub use params::{GRAVITY, KineticParams};
pub use theory::LinearTheory;

use crate::ode::OdeError;
use thiserror::Error;

/// What can go wrong in the kinetic model.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum KineticError {
    /// A model parameter out of its domain; `field` is the parameter's name in
    /// [`KineticParams`] (and in the scene file).
    #[error("kinetic parameter `{field}` = {value}: {reason}")]
    InvalidParameter {
        /// The offending field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The constraint it breaks.
        reason: &'static str,
    },
    /// The linear theory does not apply at these parameters.
    #[error("no linear-theory hump for alpha = {alpha}, eps = {eps}: {reason}")]
    NoLinearTheory {
        /// Coefficient of restitution.
        alpha: f64,
        /// Reduced gap.
        eps: f64,
        /// Why.
        reason: &'static str,
    },
    /// A solver setting out of range; `field` is its name in [`SolverConfig`].
    #[error("solver setting `{field}` = {value}: {reason}")]
    InvalidSolver {
        /// The offending field.
        field: &'static str,
        /// Its value.
        value: f64,
        /// The constraint it breaks.
        reason: &'static str,
    },
    /// A temperature, time or wall velocity handed to the engine that it cannot use.
    #[error("invalid {what} = {value}: {reason}")]
    InvalidInput {
        /// Which input.
        what: &'static str,
        /// Its value.
        value: f64,
        /// The constraint it breaks.
        reason: &'static str,
    },
    /// The integrator gave up (step guard, step-size underflow, bad sample times).
    #[error("kinetic integration failed: {0}")]
    Integration(#[from] OdeError),
}
