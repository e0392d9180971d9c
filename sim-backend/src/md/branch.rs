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
pub fn branch_states(sys: MdSystem, cfg: &BranchConfig) -> Result<Branches, MdError> {
    if cfg.count == 0 || cfg.spacing_factor.is_nan() || cfg.spacing_factor < 1.0 {
        return Err(MdError::Measurement(
            "branching needs pilot_cycles >= 64, count >= 1 and spacing_factor >= 1",
        ));
    }
    let mut chain = BranchChain::start(
        sys,
        cfg.gamma,
        cfg.frequency,
        cfg.pilot_cycles,
        cfg.spacing_factor,
    )?;
    let states = (0..cfg.count)
        .map(|_| chain.next_state())
        .collect::<Result<_, _>>()?;
    Ok(Branches {
        states,
        tau_cycles: chain.tau_cycles,
        spacing_cycles: chain.spacing_cycles,
        discarded_cycles: chain.discarded_cycles,
    })
}

/// Pilots a chain runs at most while its layer's transient lasts (at Gamma = 2.5 the N = 1000
/// layer cools for about 5000 cycles after its start); a layer that needs more is no source of
/// steady states.
const MAX_PILOTS: usize = 16;

/// One long steady trajectory that hands out copies of itself one at a time, each
/// `spacing_cycles` after the previous one: branches made as they are asked for, so that a
/// consumer pays for the trajectory only as far as it takes branches.
#[derive(Debug, Clone)]
pub struct BranchChain {
    sys: MdSystem,
    per_cycle: f64,
    /// Where the trajectory stood after the pilot, and how many branches it has given.
    start: u64,
    given: usize,
    /// Integrated autocorrelation time of T after the pilot's transient, cycles.
    pub tau_cycles: f64,
    pub spacing_cycles: usize,
    pub discarded_cycles: usize,
}

impl BranchChain {
    /// Drives `sys` at `gamma` for `pilot_cycles` (more, a pilot at a time, while the
    /// transient lasts beyond the first third), measures the transient (MSER) and tau of the
    /// per-cycle T after it, and sets the spacing to ceil(`spacing_factor` tau) cycles; a
    /// factor of 0 gives branches from one instant, which only a perturbation of each copy
    /// ([`MdSystem::perturb_velocities`]) sets apart.
    pub fn start(
        sys: MdSystem,
        gamma: f64,
        frequency: f64,
        pilot_cycles: usize,
        spacing_factor: f64,
    ) -> Result<BranchChain, MdError> {
        Self::start_watched(sys, gamma, frequency, pilot_cycles, spacing_factor, &|| {
            true
        })
    }

    /// [`Self::start`], asking `keep_going` before each pilot: a pilot run for a realization
    /// nobody waits for any more ([`MdError::Abandoned`]) must not hold up the end of a run.
    pub fn start_watched(
        mut sys: MdSystem,
        gamma: f64,
        frequency: f64,
        pilot_cycles: usize,
        spacing_factor: f64,
        keep_going: &dyn Fn() -> bool,
    ) -> Result<BranchChain, MdError> {
        if pilot_cycles < 64 || !(spacing_factor.is_finite() && spacing_factor >= 0.0) {
            return Err(MdError::Measurement(
                "a branch chain needs pilot_cycles >= 64 and a finite spacing_factor >= 0",
            ));
        }
        // A pilot too short for the transient (a layer cooling slowly after its start at low
        // Gamma) is extended, pilot by pilot, until MSER cuts within its first third.
        let mut t = Vec::new();
        let d = loop {
            if !keep_going() {
                return Err(MdError::Abandoned);
            }
            let [more, _, _] = sample_cycles(&mut sys, gamma, frequency, pilot_cycles)?;
            t.extend(more);
            let d = mser(&t);
            if d <= t.len() / 3 {
                break d;
            }
            if t.len() >= MAX_PILOTS * pilot_cycles {
                return Err(MdError::NotSteady { cycles: t.len() });
            }
        };
        let tau = integrated_autocorrelation(&t[d..]);
        let spacing = (spacing_factor * tau).ceil() as usize;
        Ok(BranchChain {
            per_cycle: 1.0 / (frequency * sys.dt()),
            start: sys.step_count(),
            given: 0,
            sys,
            tau_cycles: tau,
            spacing_cycles: spacing,
            discarded_cycles: d,
        })
    }

    /// The next branch: the trajectory `spacing_cycles` on from the last one.
    pub fn next_state(&mut self) -> Result<MdSystem, MdError> {
        self.given += 1;
        let target = self.start
            + ((self.given * self.spacing_cycles) as f64 * self.per_cycle).round() as u64;
        self.sys.run_steps(target - self.sys.step_count())?;
        Ok(self.sys.clone())
    }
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
