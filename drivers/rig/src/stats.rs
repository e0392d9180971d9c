//! Means of correlated series and their honest errors: the frames of one vibrated layer are
//! correlated over hundreds of drive cycles, so sigma/sqrt(n) understates the error of their
//! mean many times over. Shared by the MD engine's steady states and the run core's steady
//! values, lab frames included.
//!
//! - [`mser`]: White's marginal standard error rule, the transient to cut.
//! - [`block_stderr`]: Flyvbjerg-Petersen blocking, the largest estimate over the levels with
//!   at least 16 blocks.
//! - [`integrated_autocorrelation`]: tau_int by Sokal's self-consistent window.
//! - [`batch_means_stderr`]: the scatter of a few long batches, which sees wandering slower
//!   than both of the above reach.
//! - [`estimate`]: the mean with the largest of the three errors, tau and the span in tau.

use serde::Serialize;

/// A mean with its standard error, and the correlation that error accounts for.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Estimate {
    pub value: f64,
    pub stderr: f64,
    /// The integrated autocorrelation time of the series, in drive cycles (Sokal's window):
    /// the mean of n cycles carries n / (2 tau) independent samples' worth of information.
    pub tau: f64,
    /// Kept cycles per correlation time, n / tau: under [`MIN_SPAN_TAU`], the error itself is
    /// uncertain (the series has not sampled its own wandering often enough).
    pub span_tau: f64,
}

/// Fewer correlation times than this in the kept series and the run is too short for its
/// error to be trusted: the report says so.
pub const MIN_SPAN_TAU: f64 = 50.0;

/// Sokal's window constant: the autocorrelation is summed up to the first lag M with
/// M >= C tau(M), which keeps the bias (the tail beyond M) and the noise (lags past the
/// correlation) both small for a near-exponential decay.
const SOKAL_C: f64 = 6.0;

/// The arithmetic mean (NaN for an empty series).
pub fn mean(s: &[f64]) -> f64 {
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

/// Batches whose scatter floors the error in [`estimate`]. Blocking stops at blocks of n/16
/// and Sokal's window at a few tau, so a mode slower than n/16 (the vibrated layer at
/// Gamma = 5 has one, docs/MD.md) shows in neither; four batches of n/4 see it, at the price
/// of an error known to three degrees of freedom, which is why it is a floor and not the
/// estimate.
pub const FLOOR_BATCHES: usize = 4;

/// The mean of a correlated series with its standard error: the largest of the blocking
/// estimate, sqrt(2 tau var / n) from the integrated autocorrelation time, and the scatter of
/// [`FLOOR_BATCHES`] batch means. All three estimate the same variance and each falls short
/// in its own way on a series only a few tens of correlation times long (blocking when no
/// level with 16 blocks reaches the plateau, Sokal's sum when the window cuts a slow tail,
/// the batches by chance, having few degrees of freedom); the largest is the honest one to
/// sign.
pub fn estimate(s: &[f64]) -> Estimate {
    let n = s.len() as f64;
    let tau = integrated_autocorrelation(s);
    let var = variance(s);
    let sokal = (2.0 * tau * var / n).sqrt();
    Estimate {
        value: mean(s),
        stderr: block_stderr(s)
            .max(sokal)
            .max(batch_means_stderr(s, FLOOR_BATCHES)),
        tau,
        span_tau: n / tau,
    }
}

/// Standard error of the mean from `batches` contiguous batches of equal length (the
/// remainder, fewer than `batches` samples, is left out of the batches): the standard deviation
/// of the batch means over sqrt(batches). 0 for fewer than two batches or a series shorter
/// than them.
pub fn batch_means_stderr(s: &[f64], batches: usize) -> f64 {
    if batches < 2 || s.len() < batches {
        return 0.0;
    }
    let len = s.len() / batches;
    let means: Vec<f64> = s.chunks_exact(len).take(batches).map(mean).collect();
    (variance(&means) / batches as f64).sqrt()
}

/// The sample variance (divisor n - 1; 0 for fewer than two values).
pub fn variance(s: &[f64]) -> f64 {
    let n = s.len();
    if n < 2 {
        return 0.0;
    }
    let m = mean(s);
    s.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (n - 1) as f64
}

/// The integrated autocorrelation time tau = 1/2 + sum_{t>=1} rho(t), in samples, summed up
/// to Sokal's self-consistent window (the first M with M >= 6 tau(M)). At least 1/2 (white
/// noise); a series too short for the window to close gets the sum over all of it.
pub fn integrated_autocorrelation(s: &[f64]) -> f64 {
    let n = s.len();
    if n < 4 {
        return 0.5;
    }
    let m = mean(s);
    let d: Vec<f64> = s.iter().map(|v| v - m).collect();
    let c0 = d.iter().map(|v| v * v).sum::<f64>() / n as f64;
    if c0 <= 0.0 {
        return 0.5;
    }
    // Direct sums, stopped at the window: O(n M), with M a few tau.
    let mut tau = 0.5;
    for lag in 1..n / 2 {
        let c = d[..n - lag]
            .iter()
            .zip(&d[lag..])
            .map(|(a, b)| a * b)
            .sum::<f64>()
            / n as f64;
        tau += c / c0;
        if lag as f64 >= SOKAL_C * tau {
            break;
        }
    }
    tau.max(0.5)
}

/// The ensemble value of independent estimates of one quantity (independently prepared
/// states): their mean, with the larger of the members' errors combined and their scatter
/// over sqrt(k). The scatter holds what no single record resolves: a drift between
/// preparations, or a mode slower than the records. tau and the span are the members' means.
/// `None` for no members.
pub fn combine(members: &[Estimate]) -> Option<Estimate> {
    let first = *members.first()?;
    if members.len() == 1 {
        return Some(first);
    }
    let k = members.len() as f64;
    let values: Vec<f64> = members.iter().map(|m| m.value).collect();
    let within = members.iter().map(|m| m.stderr.powi(2)).sum::<f64>().sqrt() / k;
    Some(Estimate {
        value: mean(&values),
        stderr: within.max((variance(&values) / k).sqrt()),
        tau: members.iter().map(|m| m.tau).sum::<f64>() / k,
        span_tau: members.iter().map(|m| m.span_tau).sum::<f64>() / k,
    })
}

/// How the members scatter about their weighted mean in units of their own errors: chi^2
/// per degree of freedom, near 1 when their errors are honest (for k = 6 its 5-95 % range
/// is about 0.2 to 2.2). `None` for fewer than two members or a zero error.
pub fn chi2_per_dof(members: &[Estimate]) -> Option<f64> {
    if members.len() < 2 || members.iter().any(|m| m.stderr.is_nan() || m.stderr <= 0.0) {
        return None;
    }
    let w: Vec<f64> = members.iter().map(|m| m.stderr.powi(-2)).collect();
    let centre = members
        .iter()
        .zip(&w)
        .map(|(m, w)| m.value * w)
        .sum::<f64>()
        / w.iter().sum::<f64>();
    Some(
        members
            .iter()
            .map(|m| ((m.value - centre) / m.stderr).powi(2))
            .sum::<f64>()
            / (members.len() - 1) as f64,
    )
}

/// Standard error of the mean of a correlated series by block averaging: the largest estimate
/// over the blocking levels that keep at least 16 blocks.
pub fn block_stderr(s: &[f64]) -> f64 {
    let mut level: Vec<f64> = s.to_vec();
    let mut best: f64 = 0.0;
    while level.len() >= 16 {
        best = best.max((variance(&level) / level.len() as f64).sqrt());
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

    /// For AR(1), tau = (1 + phi) / (2 (1 - phi)); the window's estimate finds it, and the
    /// error from it matches the exact variance of the mean, at a phi whose correlation
    /// spans tens of samples.
    #[test]
    fn integrated_autocorrelation_of_ar1_matches_theory() {
        for phi in [0.0, 0.5, 0.9, 0.97] {
            let want_tau = (1.0 + phi) / (2.0 * (1.0 - phi));
            let n = 1 << 15;
            let want_err = ((1.0 + phi) / ((1.0 - phi) * (1.0 - phi * phi) * n as f64)).sqrt();
            let (mut taus, mut errs) = (Vec::new(), Vec::new());
            for seed in 0..8 {
                let s = ar1(n, phi, 100 + seed);
                let e = estimate(&s);
                taus.push(e.tau / want_tau);
                errs.push(e.stderr / want_err);
                assert!((e.span_tau - n as f64 / e.tau).abs() < 1e-9);
            }
            let (t, e) = (mean(&taus), mean(&errs));
            assert!((0.85..1.15).contains(&t), "phi {phi}: tau/theory = {t}");
            assert!((0.85..1.3).contains(&e), "phi {phi}: stderr/theory = {e}");
        }
    }

    /// The errors are calibrated: over many independent AR(1) series the scatter of the
    /// means about the true 0 matches the stated errors (chi^2 per series near 1), where the
    /// naive sigma/sqrt(n) gives a chi^2 many times larger.
    #[test]
    fn stated_errors_are_calibrated_on_correlated_series() {
        let (n, phi, series) = (20_000, 0.95, 64);
        let (mut chi2, mut naive) = (0.0, 0.0);
        for seed in 0..series {
            let s = ar1(n, phi, 1000 + seed);
            let e = estimate(&s);
            chi2 += (e.value / e.stderr).powi(2);
            naive += e.value.powi(2) / (variance(&s) / n as f64);
        }
        let (chi2, naive) = (chi2 / series as f64, naive / series as f64);
        assert!((0.5..1.6).contains(&chi2), "chi^2/dof = {chi2}");
        assert!(naive > 10.0, "the naive chi^2/dof = {naive}");
    }

    /// A fast mode with a weak mode ten times slower than blocking's largest blocks (the
    /// layer at Gamma = 5): blocking and Sokal's window alone state errors that the means'
    /// scatter exceeds; with the batch-means floor the stated errors hold.
    #[test]
    fn the_batch_floor_holds_a_mode_slower_than_the_blocks() {
        let (n, series) = (1 << 14, 64);
        let (mut with_floor, mut without) = (0.0, 0.0);
        for seed in 0..series {
            let fast = ar1(n, 0.9, 5000 + seed);
            let slow = ar1(n, 1.0 - 1.0 / 1500.0, 9000 + seed);
            let s: Vec<f64> = fast.iter().zip(&slow).map(|(f, w)| f + 0.015 * w).collect();
            let e = estimate(&s);
            let tau = integrated_autocorrelation(&s);
            let bare = block_stderr(&s).max((2.0 * tau * variance(&s) / n as f64).sqrt());
            with_floor += (e.value / e.stderr).powi(2);
            without += (e.value / bare).powi(2);
        }
        let (with_floor, without) = (with_floor / series as f64, without / series as f64);
        eprintln!("chi^2 with floor {with_floor}, without {without}");
        assert!(
            (0.5..1.8).contains(&with_floor),
            "with the floor: {with_floor}"
        );
        assert!(
            without > 1.2 * with_floor,
            "without: {without}, with: {with_floor}"
        );
    }

    #[test]
    fn batch_means_of_a_step_are_its_halves() {
        // Four batches of 0, 0, 1, 1 (the remainder 9 left out): means' sd 1/sqrt(3), / 2.
        let s = [0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 9.0];
        let want = (1.0f64 / 3.0).sqrt() / 2.0;
        assert!((batch_means_stderr(&s[..8], 4) - want).abs() < 1e-12);
        assert!((batch_means_stderr(&s, 4) - want).abs() < 1e-12);
        assert_eq!(batch_means_stderr(&s, 1), 0.0);
        assert_eq!(batch_means_stderr(&s[..3], 4), 0.0);
    }

    /// Members that scatter beyond their errors get the scatter's error and a large chi^2;
    /// members that agree get their combined errors.
    #[test]
    fn an_ensemble_takes_the_larger_of_scatter_and_members_errors() {
        let e = |value: f64, stderr: f64| Estimate {
            value,
            stderr,
            tau: 10.0,
            span_tau: 100.0,
        };
        let scattered = [e(1.0, 0.01), e(1.2, 0.01), e(1.4, 0.01)];
        let c = combine(&scattered).unwrap();
        assert!((c.value - 1.2).abs() < 1e-12);
        assert!((c.stderr - 0.2 / 3f64.sqrt()).abs() < 1e-12);
        assert!((chi2_per_dof(&scattered).unwrap() - 400.0).abs() < 1e-6);
        let agreeing = [e(1.0, 0.1), e(1.001, 0.1)];
        assert!((combine(&agreeing).unwrap().stderr - 0.1 / 2f64.sqrt()).abs() < 1e-12);
        assert!(chi2_per_dof(&agreeing).unwrap() < 1e-3);
        assert_eq!(combine(&[e(1.0, 0.1)]), Some(e(1.0, 0.1)));
        assert_eq!(combine(&[]), None);
        assert_eq!(chi2_per_dof(&[e(1.0, 0.1)]), None);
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
