//! Fresh steady states cheaply: realizations branched from one long steady trajectory, and
//! independent replicas in parallel.
//!
//! Branching criterion: after the transient (MSER, as in [`super::steady`]), the integrated
//! autocorrelation time tau of the per-cycle horizontal temperature is estimated from a pilot
//! stretch of the trajectory (Sokal's self-consistent window: tau = 1/2 + sum_{t=1}^{W} rho(t)
//! with W the first lag at least 6 tau), and a copy of the state is taken every ceil(k tau)
//! cycles. With k = 4 the correlation between successive branches, e^{-k} for an exponential
//! decay, is below the statistical error of any ensemble of fewer than a few thousand
//! realizations.

use super::steady::{integrated_autocorrelation, mser, sample_cycles};
use super::{MdError, MdParams, MdSystem};
use rayon::prelude::*;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BranchConfig {
    pub gamma: f64,
    pub frequency: f64,
    /// Cycles of the pilot run from which the transient and tau are measured.
    pub pilot_cycles: usize,
    /// Branches are ceil(spacing_factor tau) cycles apart.
    pub spacing_factor: f64,
    pub count: usize,
}

#[derive(Debug, Clone)]
pub struct Branches {
    pub states: Vec<MdSystem>,
    /// Integrated autocorrelation time of T, cycles.
    pub tau_cycles: f64,
    pub spacing_cycles: usize,
    pub discarded_cycles: usize,
}

/// Drives `sys`, finds its steady state and decorrelation time, and returns `count` copies
/// taken from the trajectory at decorrelated times.
pub fn branch_states(mut sys: MdSystem, cfg: &BranchConfig) -> Result<Branches, MdError> {
    if cfg.pilot_cycles < 64
        || cfg.count == 0
        || cfg.spacing_factor.is_nan()
        || cfg.spacing_factor < 1.0
    {
        return Err(MdError::Measurement(
            "branching needs pilot_cycles >= 64, count >= 1 and spacing_factor >= 1",
        ));
    }
    let [t, _, _] = sample_cycles(&mut sys, cfg.gamma, cfg.frequency, cfg.pilot_cycles)?;
    let d = mser(&t);
    let tau = integrated_autocorrelation(&t[d..]);
    let spacing = (cfg.spacing_factor * tau).ceil().max(1.0) as usize;
    let per_cycle = 1.0 / (cfg.frequency * sys.dt());
    let mut states = Vec::with_capacity(cfg.count);
    let start = sys.step_count();
    for b in 1..=cfg.count {
        let target = start + ((b * spacing) as f64 * per_cycle).round() as u64;
        sys.run_steps(target - sys.step_count())?;
        states.push(sys.clone());
    }
    Ok(Branches {
        states,
        tau_cycles: tau,
        spacing_cycles: spacing,
        discarded_cycles: d,
    })
}

/// Runs `f` on one fresh system per seed, the replicas in parallel on the global rayon pool;
/// each result depends on its seed alone.
pub fn run_replicas<T, F>(params: &MdParams, seeds: &[u64], f: F) -> Vec<Result<T, MdError>>
where
    T: Send,
    F: Fn(MdSystem) -> Result<T, MdError> + Sync,
{
    seeds
        .par_iter()
        .map(|&seed| MdSystem::new(params, seed).and_then(&f))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    #[test]
    fn tau_of_ar1() {
        let phi: f64 = 0.9;
        let want = (1.0 + phi) / (2.0 * (1.0 - phi));
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let mut x = 0.0;
        let s: Vec<f64> = (0..200_000)
            .map(|_| {
                let e: f64 = StandardNormal.sample(&mut rng);
                x = phi * x + e;
                x
            })
            .collect();
        let tau = integrated_autocorrelation(&s);
        assert!((tau / want - 1.0).abs() < 0.1, "tau {tau} want {want}");
    }
}
