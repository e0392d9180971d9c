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
//! least 16 blocks is taken, which covers the correlation between neighbouring cycles.

use super::{GRAVITY, MdError, MdSystem};
use serde::Serialize;

/// Samples per drive cycle, at phases (j + 1)/8 of the cycle.
pub const SAMPLES_PER_CYCLE: usize = 8;

/// A mean with its standard error.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub value: f64,
    pub stderr: f64,
}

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
    let est = |s: &[f64]| Estimate {
        value: mean(&s[d..]),
        stderr: block_stderr(&s[d..]),
    };
    let si = SiMoments {
        t: est(&t),
        tz: est(&tz),
        k: est(&k),
    };
    let unit = reduced_unit(sys.mass(), gamma, frequency);
    let scale = |e: Estimate| Estimate {
        value: e.value / unit,
        stderr: e.stderr / unit,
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

/// m (A omega)^2 with A omega = Gamma g / omega, J.
pub fn reduced_unit(mass: f64, gamma: f64, frequency: f64) -> f64 {
    let v = gamma * GRAVITY / (2.0 * std::f64::consts::PI * frequency);
    mass * v * v
}

pub(crate) fn mean(s: &[f64]) -> f64 {
    s.iter().sum::<f64>() / s.len() as f64
}

/// MSER truncation point: the leading count whose removal minimises the squared standard error
/// of the rest, searched over the first half.
pub fn mser(s: &[f64]) -> usize {
    let n = s.len();
    if n < 4 {
        return 0;
    }
    // Suffix sums give every candidate in O(n).
    let (mut sum, mut sum2) = (0.0, 0.0);
    let mut best = (f64::INFINITY, 0);
    let mut stats = vec![(0.0, 0.0); n + 1];
    for i in (0..n).rev() {
        sum += s[i];
        sum2 += s[i] * s[i];
        stats[i] = (sum, sum2);
    }
    for (d, &(sm, sm2)) in stats.iter().enumerate().take(n / 2 + 1) {
        let k = (n - d) as f64;
        let ss = (sm2 - sm * sm / k).max(0.0);
        let score = ss / (k * k);
        if score < best.0 {
            best = (score, d);
        }
    }
    best.1
}

/// Standard error of the mean of a correlated series by block averaging: the largest estimate
/// over the blocking levels that keep at least 16 blocks.
pub fn block_stderr(s: &[f64]) -> f64 {
    let mut level: Vec<f64> = s.to_vec();
    let mut best: f64 = 0.0;
    while level.len() >= 16 {
        let n = level.len() as f64;
        let m = mean(&level);
        let var = level.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1.0);
        best = best.max((var / n).sqrt());
        level = level.chunks_exact(2).map(|p| 0.5 * (p[0] + p[1])).collect();
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_distr::{Distribution, StandardNormal};

    fn ar1(n: usize, phi: f64, seed: u64) -> Vec<f64> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut x = 0.0;
        (0..n)
            .map(|_| {
                let e: f64 = StandardNormal.sample(&mut rng);
                x = phi * x + e;
                x
            })
            .collect()
    }

    /// An AR(1) series has var(mean) = sigma_x^2 (1 + phi) / ((1 - phi) n), with
    /// sigma_x^2 = 1/(1 - phi^2): the blocked error finds it, the naive one is far below.
    #[test]
    fn block_error_of_ar1_matches_theory() {
        let (n, phi) = (1 << 14, 0.8);
        let want = ((1.0 + phi) / ((1.0 - phi) * (1.0 - phi * phi) * n as f64)).sqrt();
        let mut ratios = Vec::new();
        for seed in 0..8 {
            let s = ar1(n, phi, seed);
            ratios.push(block_stderr(&s) / want);
        }
        let r = mean(&ratios);
        assert!((0.8..1.3).contains(&r), "blocked/theory = {r}");
    }

    /// A decaying transient on a stationary series is cut near its end, and nothing is cut
    /// from a stationary one.
    #[test]
    fn mser_cuts_the_transient() {
        let mut s = ar1(2000, 0.5, 1);
        assert!(mser(&s) < 100, "{}", mser(&s));
        for (i, v) in s.iter_mut().enumerate() {
            *v += 30.0 * (-(i as f64) / 40.0).exp();
        }
        let d = mser(&s);
        assert!((80..400).contains(&d), "cut {d}");
    }
}
