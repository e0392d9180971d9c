//! Adaptive ODE integrators for small systems, in plain arrays.
//!
//! Two methods share one driver (step-size controller, sample output, step guard):
//!
//! - [`Method::Rosenbrock`]: RODAS4P2, a stiffly accurate, L-stable Rosenbrock method of order 4
//!   with an embedded order-3 error estimate and an order-3 continuous extension. It is the
//!   default for the kinetic model, whose two relaxation rates can be 10⁵ apart: an explicit
//!   method is then held to steps of the fast scale for the whole slow relaxation.
//! - [`Method::DormandPrince`]: the explicit Dormand–Prince 5(4) pair with Shampine's order-4
//!   continuous extension, kept as an independent check and for the speed/error comparison in
//!   `BENCHMARKS.md`.
//!
//! The driver integrates one smooth *segment* `(t0, y0) → t_end`, calling back at requested
//! sample times from the method's own dense output, so step sizes are never cut to hit a sample.
//! Forcing that is only piecewise smooth (a shaker switched or ramped) is integrated segment by
//! segment; [`Outcome::step_hint`] carries the step size over so a new segment does not start
//! again from a tiny trial step.
//!
//! Public types use `[f64; N]`; the linear algebra lives in the crate's private `math` module.

mod dormand_prince;
mod driver;
mod rosenbrock;

use serde::{Deserialize, Serialize};
use thiserror::Error;

/// A system `y' = f(t, y)` of `N` equations.
pub trait OdeSystem<const N: usize> {
    /// The right-hand side `f(t, y)`.
    fn rhs(&self, t: f64, y: &[f64; N]) -> [f64; N];

    /// The Jacobian `J[i][j] = ∂f_i/∂y_j` (row-major). Rosenbrock methods need it exactly: their
    /// order conditions assume the true Jacobian, so an approximation costs order, not only
    /// efficiency. Explicit methods never call it.
    fn jacobian(&self, t: f64, y: &[f64; N]) -> [[f64; N]; N];

    /// The explicit time derivative `∂f/∂t`. Rosenbrock methods need it for non-autonomous
    /// systems to keep their order; the default suits autonomous ones.
    fn dfdt(&self, _t: f64, _y: &[f64; N]) -> [f64; N] {
        [0.0; N]
    }
}

/// Which integrator to use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// RODAS4P2 (stiff, L-stable, linearly implicit).
    #[default]
    Rosenbrock,
    /// Dormand–Prince 5(4) (explicit).
    DormandPrince,
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Method::Rosenbrock => "Rosenbrock (RODAS4P2)",
            Method::DormandPrince => "Dormand-Prince 5(4)",
        })
    }
}

/// Error tolerances: a step is accepted when the RMS over components of
/// `err_i / (atol_i + rtol · max(|y_i(t)|, |y_i(t + h)|))` is at most 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tolerances<const N: usize> {
    /// Relative tolerance.
    pub rtol: f64,
    /// Absolute tolerance per component, in the component's own units: the floor below which
    /// a component's relative accuracy is not pursued.
    pub atol: [f64; N],
}

impl<const N: usize> Tolerances<N> {
    /// The same absolute tolerance for every component.
    pub fn uniform(rtol: f64, atol: f64) -> Self {
        Self {
            rtol,
            atol: [atol; N],
        }
    }

    fn validate(&self) -> Result<(), OdeError> {
        let finite_non_negative = |v: f64| v.is_finite() && v >= 0.0;
        if !finite_non_negative(self.rtol) || !self.atol.iter().all(|&a| finite_non_negative(a)) {
            return Err(OdeError::InvalidTolerance(
                "tolerances must be finite and non-negative",
            ));
        }
        if self.atol.iter().any(|&a| a + self.rtol <= 0.0) {
            return Err(OdeError::InvalidTolerance(
                "each component needs rtol > 0 or atol > 0",
            ));
        }
        Ok(())
    }
}

/// Work counters, for benchmarks and for spotting a problem that went stiff.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize)]
pub struct SolverStats {
    /// Accepted steps.
    pub steps: u64,
    /// Rejected step attempts (error too large, or a singular iteration matrix).
    pub rejected: u64,
    /// Evaluations of the right-hand side (including those for the initial step guess).
    pub rhs_evals: u64,
    /// Evaluations of the Jacobian (with `∂f/∂t`); zero for explicit methods.
    pub jacobian_evals: u64,
    /// LU factorisations of the iteration matrix; zero for explicit methods.
    pub lu_decompositions: u64,
}

impl std::ops::AddAssign for SolverStats {
    fn add_assign(&mut self, o: Self) {
        self.steps += o.steps;
        self.rejected += o.rejected;
        self.rhs_evals += o.rhs_evals;
        self.jacobian_evals += o.jacobian_evals;
        self.lu_decompositions += o.lu_decompositions;
    }
}

/// Why an integration stopped.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum OdeError {
    /// The step guard tripped: usually an explicit method on a stiff problem, or a tolerance far
    /// tighter than the problem needs.
    #[error("step limit of {max_steps} attempts reached at t = {t} (segment ends at {t_end})")]
    MaxSteps {
        /// The limit that was hit (accepted plus rejected attempts).
        max_steps: u64,
        /// Where the integration stood.
        t: f64,
        /// Where it was meant to end.
        t_end: f64,
    },
    /// The controller asked for a step that no longer changes `t`: a singularity, a non-finite
    /// right-hand side, or an unreachable tolerance.
    #[error("step size {h:e} underflowed at t = {t}")]
    StepSizeUnderflow {
        /// Where the integration stood.
        t: f64,
        /// The step it would have needed.
        h: f64,
    },
    /// `t_end` not after `t0`, or non-finite times.
    #[error("invalid time span: t0 = {t0}, t_end = {t_end} (need finite t0 < t_end)")]
    InvalidSpan {
        /// Start.
        t0: f64,
        /// End.
        t_end: f64,
    },
    /// Sample times not sorted or outside `(t0, t_end]`.
    #[error("sample times must be sorted and inside (t0, t_end]; offending sample {sample}")]
    InvalidSamples {
        /// The first sample found out of place.
        sample: f64,
    },
    /// Bad tolerances.
    #[error("invalid tolerance: {0}")]
    InvalidTolerance(&'static str),
    /// The initial state holds a NaN or an infinity.
    #[error("the initial state is not finite")]
    NonFiniteState,
}

/// Solver settings that outlive one segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Solver<const N: usize> {
    /// The integrator.
    pub method: Method,
    /// Accuracy asked of each step.
    pub tolerances: Tolerances<N>,
    /// Guard on step attempts (accepted plus rejected) per [`Solver::integrate`] call.
    pub max_steps: u64,
    /// Upper bound on the step size; `None` allows a whole segment in one step.
    pub max_step: Option<f64>,
}

/// One smooth piece of an integration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment<const N: usize> {
    /// Start time.
    pub t0: f64,
    /// State at `t0`.
    pub y0: [f64; N],
    /// End time (must be after `t0`: integration runs forward only).
    pub t_end: f64,
    /// Initial trial step, usually the previous segment's [`Outcome::step_hint`]; `None`
    /// estimates one from the right-hand side (Hairer's starting-step heuristic).
    pub step_hint: Option<f64>,
}

/// The result of a segment.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Outcome<const N: usize> {
    /// The state at `t_end`.
    pub y: [f64; N],
    /// The step size to try first on the next segment: the controller's proposal after the
    /// last step, not shrunk by the clipping of that step to land on `t_end`.
    pub step_hint: f64,
    /// Work done in this call.
    pub stats: SolverStats,
}

impl<const N: usize> Solver<N> {
    /// Integrates `segment`, calling `out(t, y)` at each of `samples` (sorted, inside
    /// `(t0, t_end]`) from the method's continuous extension; a sample at `t_end` gets the
    /// step's end point exactly.
    pub fn integrate<S: OdeSystem<N>>(
        &self,
        system: &S,
        segment: &Segment<N>,
        samples: &[f64],
        out: &mut dyn FnMut(f64, &[f64; N]),
    ) -> Result<Outcome<N>, OdeError> {
        match self.method {
            Method::Rosenbrock => driver::integrate(
                &mut rosenbrock::Rodas4P2::default(),
                system,
                self,
                segment,
                samples,
                out,
            ),
            Method::DormandPrince => driver::integrate(
                &mut dormand_prince::DormandPrince::default(),
                system,
                self,
                segment,
                samples,
                out,
            ),
        }
    }
}

#[cfg(test)]
mod tests;
