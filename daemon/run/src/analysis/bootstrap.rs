//! Bootstrap error bars over realizations.
//!
//! The hump H_min, its instant t_min and the kurtosis time t_m are functionals of the averaged
//! curve (a minimum, a last exit from a band), not means, so their errors do not follow from
//! the curve's standard error. Resampling the realizations with replacement and redoing the
//! whole estimate on each resample gives their spread directly: the bootstrap standard error is
//! the sample standard deviation of the B resampled estimates, and the 68 % interval runs from
//! their 16th to their 84th percentile.
//!
//! Resample b of group g draws its realizations from a SplitMix64 stream seeded from the
//! protocol seed, g and b only, so that the error bars are the same whatever the number of
//! threads, and the same on one machine and after merging partial runs.

use serde::{Deserialize, Serialize};

/// The bootstrap settings of a protocol (`[bootstrap]`).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct BootstrapSpec {
    /// Resamples B; 0 turns the bootstrap off.
    #[serde(default = "default_resamples")]
    pub resamples: u32,
}

fn default_resamples() -> u32 {
    200
}

impl Default for BootstrapSpec {
    fn default() -> Self {
        BootstrapSpec {
            resamples: default_resamples(),
        }
    }
}

/// The bootstrap spread of one estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct Spread {
    /// Standard deviation of the resampled estimates.
    pub stderr: f64,
    /// 16th and 84th percentiles of the resampled estimates (the 68 % percentile interval).
    pub lo68: f64,
    pub hi68: f64,
    /// Resamples where the estimate exists (all of them, except for t_m, which a resample may
    /// never reach).
    pub defined: u32,
}

impl Spread {
    /// The spread of `values` (the estimates that exist); `None` for fewer than two.
    pub fn of(values: &mut [f64]) -> Option<Spread> {
        let n = values.len();
        if n < 2 {
            return None;
        }
        values.sort_by(f64::total_cmp);
        // Two-pass mean and variance: the estimates are nearly equal, and order is fixed.
        let mean = values.iter().sum::<f64>() / n as f64;
        let var = values.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / (n - 1) as f64;
        Some(Spread {
            stderr: var.sqrt(),
            lo68: percentile(values, 0.16),
            hi68: percentile(values, 0.84),
            defined: n as u32,
        })
    }
}

/// The `q` quantile of sorted `v`, linear between order statistics (Hyndman-Fan type 7).
pub fn percentile(v: &[f64], q: f64) -> f64 {
    let h = (v.len() - 1) as f64 * q;
    let (i, f) = (h.floor() as usize, h - h.floor());
    match v.get(i + 1) {
        Some(&next) => v[i] + f * (next - v[i]),
        None => v[i],
    }
}

/// SplitMix64: a tiny, well-mixed generator whose stream is fixed by its seed forever.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in 0..n (multiply-shift; the bias, n / 2^64, is far below anything measured).
    pub fn below(&mut self, n: usize) -> usize {
        ((u128::from(self.next_u64()) * n as u128) >> 64) as usize
    }
}

/// The indices of one resample of `n` realizations.
pub fn resample(seed: u64, n: usize) -> Vec<usize> {
    let mut rng = SplitMix64::new(seed);
    (0..n).map(|_| rng.below(n)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_of_a_ramp() {
        let v: Vec<f64> = (0..=100).map(f64::from).collect();
        assert_eq!(percentile(&v, 0.16), 16.0);
        assert_eq!(percentile(&v, 0.84), 84.0);
        assert_eq!(percentile(&[1.0, 2.0], 0.5), 1.5);
    }

    #[test]
    fn bootstrap_of_the_mean_matches_sigma_over_root_n() {
        // Gaussian-free check: a sample of n values with known sample variance s^2; the
        // bootstrap standard error of the mean tends to s sqrt((n-1)/n) / sqrt(n).
        let n = 50;
        let x: Vec<f64> = (0..n).map(|i| f64::from(i % 10)).collect();
        let mean = x.iter().sum::<f64>() / n as f64;
        let s2 = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
        let expect = (s2 * (n - 1) as f64 / n as f64 / n as f64).sqrt();
        let mut means: Vec<f64> = (0..4000u64)
            .map(|b| {
                let idx = resample(b.wrapping_mul(0x1234_5678_9ABC_DEF1), n as usize);
                idx.iter().map(|&i| x[i]).sum::<f64>() / n as f64
            })
            .collect();
        let s = Spread::of(&mut means).unwrap();
        assert!(
            (s.stderr / expect - 1.0).abs() < 0.05,
            "{} vs {expect}",
            s.stderr
        );
        // A near-normal statistic: the 68 % interval spans about two standard errors.
        assert!(
            ((s.hi68 - s.lo68) / (2.0 * expect) - 1.0).abs() < 0.08,
            "{s:?}"
        );
        assert_eq!(s.defined, 4000);
    }

    #[test]
    fn resamples_are_uniform_and_fixed_by_the_seed() {
        assert_eq!(resample(7, 10), resample(7, 10));
        assert_ne!(resample(7, 10), resample(8, 10));
        let mut hits = [0u32; 4];
        for i in resample(3, 40_000) {
            hits[i % 4] += 1;
        }
        assert!(
            hits.iter().all(|&h| (9_500..10_500).contains(&h)),
            "{hits:?}"
        );
    }

    #[test]
    fn too_few_estimates_have_no_spread() {
        assert!(Spread::of(&mut [1.0]).is_none());
    }
}
