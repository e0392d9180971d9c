//! Steady-state means of T, Tz and K with their standard errors.
//!
//! The layer is sampled `SAMPLES_PER_CYCLE` times per drive cycle at evenly spaced phases, and
//! each cycle's samples are averaged, so that the within-cycle oscillation of the moments does
//! not enter the statistics. The transient is the initial stretch that MSER (White's marginal
//! standard error rule) removes: the number of leading cycles d that minimises
//! sum_{i>=d} (x_i - mean_d)^2 / (n - d)^2, the squared standard error of what is kept, searched
//! over d <= n/2 and taken as the largest of the d found for T, Tz and K. The standard error
//! of each kept series is from block averaging (Flyvbjerg-Petersen): the series is halved into
//! block means repeatedly, and the largest standard-error estimate over the levels with at
//! least 16 blocks is taken, which covers the correlation between neighbouring cycles; so is
//! the error from the integrated autocorrelation time (Sokal's window), and the larger of the
//! two is reported with that time, in cycles (see [`estimate`]). At Gamma = 5 the layer's T
//! wanders over hundreds of cycles: a run shorter than [`MIN_SPAN_TAU`] correlation times is
//! reported with a warning that its error is itself uncertain.

use super::{GRAVITY, MdError, MdParams, MdSystem};
pub use kovacs_rig::stats::{
    Estimate, MIN_SPAN_TAU, block_stderr, chi2_per_dof, combine, estimate,
    integrated_autocorrelation, mean, mser, variance,
};
use serde::Serialize;

/// Samples per drive cycle, at phases (j + 1)/8 of the cycle.
pub const SAMPLES_PER_CYCLE: usize = 8;

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SiMoments {
    #[serde(rename = "T")]
    pub t: Estimate,
    #[serde(rename = "Tz")]
    pub tz: Estimate,
    #[serde(rename = "K")]
    pub k: Estimate,
}

/// Temperatures in units of m (A omega)^2, the plates' peak kinetic energy scale.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ReducedMoments {
    #[serde(rename = "T")]
    pub t: Estimate,
    #[serde(rename = "Tz")]
    pub tz: Estimate,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct SteadyReport {
    pub gamma: f64,
    pub frequency: f64,
    pub n: usize,
    pub cycles: usize,
    pub discarded_cycles: usize,
    pub si: SiMoments,
    pub reduced: ReducedMoments,
}

/// The per-cycle means of T, Tz and K over `cycles` cycles at the drive (gamma, frequency),
/// set from the system's current step on.
pub fn sample_cycles(
    sys: &mut MdSystem,
    gamma: f64,
    frequency: f64,
    cycles: usize,
) -> Result<[Vec<f64>; 3], MdError> {
    sample_cycles_observed(sys, gamma, frequency, cycles, &mut |_| {})
}

/// [`sample_cycles`], telling `on_cycle` each cycle done (a progress bar's count).
pub fn sample_cycles_observed(
    sys: &mut MdSystem,
    gamma: f64,
    frequency: f64,
    cycles: usize,
    on_cycle: &mut dyn FnMut(usize),
) -> Result<[Vec<f64>; 3], MdError> {
    sys.set_drive(gamma, frequency)?;
    let t0 = sys.step_count();
    let per_cycle = 1.0 / (frequency * sys.dt());
    let mut out = [Vec::new(), Vec::new(), Vec::new()];
    for c in 0..cycles {
        let mut acc = [0.0; 3];
        for j in 0..SAMPLES_PER_CYCLE {
            let phase = c as f64 + (j + 1) as f64 / SAMPLES_PER_CYCLE as f64;
            let target = t0 + (phase * per_cycle).round() as u64;
            sys.run_steps(target - sys.step_count())?;
            let o = sys.observables();
            acc[0] += o.t;
            acc[1] += o.tz;
            acc[2] += o.k;
        }
        for (series, a) in out.iter_mut().zip(acc) {
            series.push(a / SAMPLES_PER_CYCLE as f64);
        }
        on_cycle(c + 1);
    }
    Ok(out)
}

/// Runs `cycles` cycles at Gamma and returns the steady means and standard errors.
pub fn measure_steady(
    sys: &mut MdSystem,
    gamma: f64,
    frequency: f64,
    cycles: usize,
) -> Result<SteadyReport, MdError> {
    measure_steady_observed(sys, gamma, frequency, cycles, &mut |_| {})
}

/// [`measure_steady`], telling `on_cycle` each cycle done.
pub fn measure_steady_observed(
    sys: &mut MdSystem,
    gamma: f64,
    frequency: f64,
    cycles: usize,
    on_cycle: &mut dyn FnMut(usize),
) -> Result<SteadyReport, MdError> {
    if cycles < 64 {
        return Err(MdError::Measurement(
            "a steady measurement needs at least 64 cycles (32 kept, 16 blocks of 2)",
        ));
    }
    let [t, tz, k] = sample_cycles_observed(sys, gamma, frequency, cycles, on_cycle)?;
    if k.iter().any(|v| !v.is_finite()) {
        return Err(MdError::Measurement(
            "the layer is at rest horizontally, K is undefined (is Gamma below 1?)",
        ));
    }
    let d = mser(&t).max(mser(&tz)).max(mser(&k));
    if d >= cycles / 2 {
        tracing::warn!(
            gamma,
            cycles,
            discarded = d,
            "the transient filled the search window (half the run): the layer may not have \
             reached its steady state; run more cycles"
        );
    }
    let est = |s: &[f64]| estimate(&s[d..]);
    let si = SiMoments {
        t: est(&t),
        tz: est(&tz),
        k: est(&k),
    };
    for (name, e) in [("T", si.t), ("Tz", si.tz), ("K", si.k)] {
        if e.span_tau < MIN_SPAN_TAU {
            tracing::warn!(
                gamma,
                observable = name,
                tau_cycles = e.tau,
                kept = cycles - d,
                "the kept series spans {:.0} correlation times, under {MIN_SPAN_TAU}: its \
                 standard error is itself uncertain; run more cycles",
                e.span_tau
            );
        }
    }
    let unit = reduced_unit(sys.mass(), gamma, frequency);
    let scale = |e: Estimate| Estimate {
        value: e.value / unit,
        stderr: e.stderr / unit,
        ..e
    };
    Ok(SteadyReport {
        gamma,
        frequency,
        n: sys.n(),
        cycles,
        discarded_cycles: d,
        si,
        reduced: ReducedMoments {
            t: scale(si.t),
            tz: scale(si.tz),
        },
    })
}

/// Independently prepared steady states of one scene at one Gamma, and their ensemble value.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EnsembleReport {
    pub gamma: f64,
    pub frequency: f64,
    pub n: usize,
    pub cycles: usize,
    pub seeds: Vec<u64>,
    /// One report per seed, in the order of `seeds`.
    pub members: Vec<SteadyReport>,
    /// The ensemble values (see [`combine`]).
    pub si: SiMoments,
    pub reduced: ReducedMoments,
    /// chi^2 per degree of freedom of the members about their weighted mean, per observable:
    /// well above 1, the single runs' errors miss a wandering slower than they resolve, and
    /// only the ensemble's error holds it.
    pub chi2_per_dof: Chi2,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Chi2 {
    #[serde(rename = "T")]
    pub t: Option<f64>,
    #[serde(rename = "Tz")]
    pub tz: Option<f64>,
    #[serde(rename = "K")]
    pub k: Option<f64>,
}

/// [`measure_steady`] for each of `seeds`, `threads` of them at a time (one thread each),
/// and their ensemble; `on_cycle` hears the cycles done over all members.
pub fn measure_ensemble(
    params: &MdParams,
    seeds: &[u64],
    gamma: f64,
    frequency: f64,
    cycles: usize,
    threads: usize,
    on_cycle: &(dyn Fn(usize) + Sync),
) -> Result<EnsembleReport, MdError> {
    use std::sync::atomic::{AtomicUsize, Ordering};
    if seeds.is_empty() {
        return Err(MdError::Measurement("an ensemble needs one seed at least"));
    }
    let done = AtomicUsize::new(0);
    let mut members = Vec::with_capacity(seeds.len());
    for batch in seeds.chunks(threads.max(1)) {
        let reports: Vec<Result<SteadyReport, MdError>> = std::thread::scope(|s| {
            let handles: Vec<_> = batch
                .iter()
                .map(|&seed| {
                    let done = &done;
                    s.spawn(move || {
                        let mut sys = MdSystem::new(params, seed)?;
                        sys.set_threads(1)?;
                        measure_steady_observed(&mut sys, gamma, frequency, cycles, &mut |_| {
                            on_cycle(done.fetch_add(1, Ordering::Relaxed) + 1)
                        })
                    })
                })
                .collect();
            handles
                .into_iter()
                .map(|h| {
                    h.join()
                        .unwrap_or(Err(MdError::Measurement("a member's thread panicked")))
                })
                .collect()
        });
        for r in reports {
            members.push(r?);
        }
    }
    let of = |f: &dyn Fn(&SteadyReport) -> Estimate| -> (Estimate, Option<f64>) {
        let e: Vec<Estimate> = members.iter().map(f).collect();
        (combine(&e).expect("one member at least"), chi2_per_dof(&e))
    };
    let (t, chi_t) = of(&|r| r.si.t);
    let (tz, chi_tz) = of(&|r| r.si.tz);
    let (k, chi_k) = of(&|r| r.si.k);
    let (rt, _) = of(&|r| r.reduced.t);
    let (rtz, _) = of(&|r| r.reduced.tz);
    Ok(EnsembleReport {
        gamma,
        frequency,
        n: members[0].n,
        cycles,
        seeds: seeds.to_vec(),
        si: SiMoments { t, tz, k },
        reduced: ReducedMoments { t: rt, tz: rtz },
        chi2_per_dof: Chi2 {
            t: chi_t,
            tz: chi_tz,
            k: chi_k,
        },
        members,
    })
}

/// m (A omega)^2 with A omega = Gamma g / omega, J.
pub fn reduced_unit(mass: f64, gamma: f64, frequency: f64) -> f64 {
    let v = gamma * GRAVITY / (2.0 * std::f64::consts::PI * frequency);
    mass * v * v
}
