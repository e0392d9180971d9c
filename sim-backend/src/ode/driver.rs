//! The adaptive loop shared by both methods: step-size control, sample output, guards.
//!
//! Sharing it means the speed/error comparison between the methods measures the methods, not
//! two different controllers.

use super::{OdeError, OdeSystem, Outcome, Segment, Solver, SolverStats, Tolerances};

/// A one-step method with an embedded error estimate and a continuous extension.
pub(super) trait Scheme<const N: usize> {
    /// The continuous extension of one accepted step.
    type Dense: Dense<N>;

    /// Order of the method, used for the starting-step guess.
    const ORDER: i32;

    /// Power of `h` in the local error estimate (order of the embedded solution plus one); the
    /// controller's exponent is its inverse.
    const ERROR_EXPONENT: i32;

    /// Prepares steps from a new point `(t, y)`: everything an attempt can share with the
    /// retries after a rejection (`f(t, y)`, and for Rosenbrock the Jacobian).
    fn begin<S: OdeSystem<N>>(&mut self, system: &S, t: f64, y: &[f64; N], stats: &mut SolverStats);

    /// `f(t, y)` at the point given to the last [`Scheme::begin`].
    fn derivative(&self) -> [f64; N];

    /// Tries one step of size `h`; `None` when the step cannot even be formed (a singular
    /// iteration matrix), which the driver handles like a rejection.
    fn attempt<S: OdeSystem<N>>(
        &mut self,
        system: &S,
        t: f64,
        y: &[f64; N],
        h: f64,
        stats: &mut SolverStats,
    ) -> Option<Trial<N, Self::Dense>>;

    /// Called when `trial` is accepted, before the `begin` at its end point (lets an FSAL method
    /// keep its last stage).
    fn accept(&mut self, trial: &Trial<N, Self::Dense>);
}

/// A continuous extension on `θ ∈ [0, 1]` across one step.
pub(super) trait Dense<const N: usize> {
    /// The interpolated state at `t + θ h`.
    fn eval(&self, theta: f64) -> [f64; N];
}

/// The product of one step attempt.
pub(super) struct Trial<const N: usize, D> {
    /// The new state.
    pub y: [f64; N],
    /// The local error estimate (difference of the embedded pair).
    pub err: [f64; N],
    /// The continuous extension across the step.
    pub dense: D,
    /// The derivative at the end point, where the method has it for free (FSAL).
    pub f_end: Option<[f64; N]>,
}

/// Step-size factors (Hairer & Wanner's defaults, slightly more cautious on growth).
const SAFETY: f64 = 0.9;
const FAC_MIN: f64 = 0.2;
const FAC_MAX: f64 = 5.0;
/// PI-control weight of the previous error (Hairer's DOPRI5 value): damps the step-size
/// oscillation that a pure elementary controller shows when stability, not accuracy, limits h.
const BETA: f64 = 0.04;

struct Controller {
    expo: f64,
    err_prev: f64,
    last_rejected: bool,
}

impl Controller {
    fn new(error_exponent: i32) -> Self {
        Self {
            expo: 1.0 / f64::from(error_exponent),
            err_prev: 1e-4,
            last_rejected: false,
        }
    }

    /// Judges a scaled error; returns whether to accept and the factor for the next step.
    fn judge(&mut self, err: f64) -> (bool, f64) {
        if err.is_finite() && err <= 1.0 {
            let mut fac = SAFETY
                * err.max(1e-300).powf(-(self.expo - 0.75 * BETA))
                * self.err_prev.powf(BETA);
            fac = fac.clamp(FAC_MIN, FAC_MAX);
            if self.last_rejected {
                // Right after a rejection, growing again at once tends to be rejected again.
                fac = fac.min(1.0);
            }
            self.err_prev = err.max(1e-4);
            self.last_rejected = false;
            (true, fac)
        } else {
            let fac = if err.is_finite() {
                (SAFETY * err.powf(-self.expo)).clamp(FAC_MIN, 1.0)
            } else {
                FAC_MIN
            };
            self.last_rejected = true;
            (false, fac)
        }
    }

    fn singular(&mut self) -> f64 {
        self.last_rejected = true;
        0.25
    }
}

/// RMS norm of `err` scaled by `atol + rtol · max(|y0|, |y1|)`.
fn error_norm<const N: usize>(
    err: &[f64; N],
    y0: &[f64; N],
    y1: &[f64; N],
    tol: &Tolerances<N>,
) -> f64 {
    let sum: f64 = (0..N)
        .map(|i| {
            let sc = tol.atol[i] + tol.rtol * y0[i].abs().max(y1[i].abs());
            (err[i] / sc).powi(2)
        })
        .sum();
    (sum / N as f64).sqrt()
}

/// Hairer & Wanner's starting-step heuristic (HINIT in DOPRI5): a step whose explicit Euler
/// increment is 1% of the state, refined by a second-derivative estimate.
fn initial_step<const N: usize, M: Scheme<N>, S: OdeSystem<N>>(
    system: &S,
    t0: f64,
    y0: &[f64; N],
    f0: &[f64; N],
    tol: &Tolerances<N>,
    h_max: f64,
    stats: &mut SolverStats,
) -> f64 {
    let sk: [f64; N] = std::array::from_fn(|i| tol.atol[i] + tol.rtol * y0[i].abs());
    let dnf: f64 = (0..N).map(|i| (f0[i] / sk[i]).powi(2)).sum();
    let dny: f64 = (0..N).map(|i| (y0[i] / sk[i]).powi(2)).sum();
    let mut h = if dnf <= 1e-10 || dny <= 1e-10 {
        1e-6
    } else {
        (dny / dnf).sqrt() * 0.01
    };
    h = h.min(h_max);
    let y1: [f64; N] = std::array::from_fn(|i| y0[i] + h * f0[i]);
    let f1 = system.rhs(t0 + h, &y1);
    stats.rhs_evals += 1;
    let der2 = (0..N)
        .map(|i| ((f1[i] - f0[i]) / sk[i]).powi(2))
        .sum::<f64>()
        .sqrt()
        / h;
    let der12 = der2.max(dnf.sqrt());
    let h1 = if !der12.is_finite() {
        h * 1e-3
    } else if der12 <= 1e-15 {
        (h * 1e-3).max(1e-6)
    } else {
        (0.01 / der12).powf(1.0 / f64::from(M::ORDER))
    };
    (100.0 * h).min(h1).min(h_max)
}

fn validate<const N: usize>(
    solver: &Solver<N>,
    segment: &Segment<N>,
    samples: &[f64],
) -> Result<(), OdeError> {
    let (t0, t_end) = (segment.t0, segment.t_end);
    if !(t0.is_finite() && t_end.is_finite() && t0 < t_end) {
        return Err(OdeError::InvalidSpan { t0, t_end });
    }
    if segment.y0.iter().any(|v| !v.is_finite()) {
        return Err(OdeError::NonFiniteState);
    }
    solver.tolerances.validate()?;
    if let Some(m) = solver.max_step
        && !(m.is_finite() && m > 0.0)
    {
        return Err(OdeError::InvalidTolerance(
            "max_step must be finite and positive",
        ));
    }
    let mut prev = t0;
    for &s in samples {
        // `!(s > prev)` also catches NaN.
        if !(s >= prev && s > t0 && s <= t_end) {
            return Err(OdeError::InvalidSamples { sample: s });
        }
        prev = s;
    }
    Ok(())
}

/// Integrates one segment with `scheme`; see [`Solver::integrate`].
pub(super) fn integrate<const N: usize, M: Scheme<N>, S: OdeSystem<N>>(
    scheme: &mut M,
    system: &S,
    solver: &Solver<N>,
    segment: &Segment<N>,
    samples: &[f64],
    out: &mut dyn FnMut(f64, &[f64; N]),
) -> Result<Outcome<N>, OdeError> {
    validate(solver, segment, samples)?;
    let tol = &solver.tolerances;
    let t_end = segment.t_end;
    let span = t_end - segment.t0;
    let h_max = solver.max_step.map_or(span, |m| m.min(span));

    let mut stats = SolverStats::default();
    let mut t = segment.t0;
    let mut y = segment.y0;
    scheme.begin(system, t, &y, &mut stats);
    let mut h = match segment.step_hint {
        Some(h) if h.is_finite() && h > 0.0 => h.min(h_max),
        _ => initial_step::<N, M, S>(system, t, &y, &scheme.derivative(), tol, h_max, &mut stats),
    };
    let mut controller = Controller::new(M::ERROR_EXPONENT);
    let mut next_sample = 0;
    let mut attempts = 0_u64;

    loop {
        if attempts >= solver.max_steps {
            return Err(OdeError::MaxSteps {
                max_steps: solver.max_steps,
                t,
                t_end,
            });
        }
        attempts += 1;

        let remaining = t_end - t;
        // Stretch a step by up to 1% rather than leave a sliver for a tiny last step.
        let last = 1.01 * h >= remaining;
        let h_step = if last { remaining } else { h };
        if !last && h_step <= 10.0 * f64::EPSILON * t.abs().max(t_end.abs()) {
            return Err(OdeError::StepSizeUnderflow { t, h: h_step });
        }

        let Some(trial) = scheme.attempt(system, t, &y, h_step, &mut stats) else {
            stats.rejected += 1;
            h = h_step * controller.singular();
            continue;
        };
        let err = error_norm(&trial.err, &y, &trial.y, tol);
        let (accepted, fac) = controller.judge(err);
        if !accepted {
            stats.rejected += 1;
            h = h_step * fac;
            continue;
        }

        stats.steps += 1;
        let t_new = if last { t_end } else { t + h_step };
        while let Some(&s) = samples.get(next_sample) {
            if s > t_new {
                break;
            }
            let ys = if s == t_new {
                trial.y
            } else {
                trial.dense.eval(((s - t) / h_step).clamp(0.0, 1.0))
            };
            out(s, &ys);
            next_sample += 1;
        }

        let proposal = h_step * fac;
        if last {
            // The clipped last step says little about the step the problem allows; keep the
            // unclipped proposal if it is larger.
            let step_hint = if h_step < h {
                h.max(proposal)
            } else {
                proposal
            };
            return Ok(Outcome {
                y: trial.y,
                step_hint,
                stats,
            });
        }
        scheme.accept(&trial);
        t = t_new;
        y = trial.y;
        scheme.begin(system, t, &y, &mut stats);
        h = proposal.min(h_max);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn controller_grows_on_small_error_and_shrinks_on_large() {
        let mut c = Controller::new(5);
        let (ok, fac) = c.judge(1e-6);
        assert!(ok && fac > 1.0 && fac <= FAC_MAX);
        let (ok, fac) = c.judge(10.0);
        assert!(!ok && (FAC_MIN..1.0).contains(&fac));
        // No growth right after a rejection.
        let (ok, fac) = c.judge(1e-6);
        assert!(ok && fac <= 1.0);
        let (ok, fac) = c.judge(f64::NAN);
        assert!(!ok && fac == FAC_MIN);
    }

    #[test]
    fn error_norm_is_rms_of_scaled_components() {
        let tol = Tolerances {
            rtol: 0.0,
            atol: [1.0, 2.0],
        };
        let e = error_norm(&[3.0, 8.0], &[0.0; 2], &[0.0; 2], &tol);
        assert!((e - ((9.0 + 16.0) / 2.0_f64).sqrt()).abs() < 1e-15);
    }
}
