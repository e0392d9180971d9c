//! Means and their standard errors for autocorrelated series.

/// The mean of a window of samples and its standard error.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct WindowStats {
    pub mean: f64,
    pub stderr: f64,
    pub n: usize,
}

/// Batches per window for the batch-means error: successive frames of a relaxing layer are
/// correlated, so the naive sigma/sqrt(n) would underestimate the error; means of contiguous
/// batches are much less correlated.
const BATCHES: usize = 10;

impl WindowStats {
    /// Mean and batch-means standard error of `x`. Windows too short for batches fall back to
    /// the naive error.
    pub fn of(x: &[f64]) -> WindowStats {
        let n = x.len();
        if n == 0 {
            return WindowStats {
                mean: f64::NAN,
                stderr: f64::NAN,
                n,
            };
        }
        let mean = x.iter().sum::<f64>() / n as f64;
        let stderr = if n >= 2 * BATCHES {
            let size = n / BATCHES;
            let means: Vec<f64> = (0..BATCHES)
                .map(|b| x[b * size..(b + 1) * size].iter().sum::<f64>() / size as f64)
                .collect();
            let m = means.iter().sum::<f64>() / BATCHES as f64;
            let var = means.iter().map(|v| (v - m).powi(2)).sum::<f64>() / (BATCHES - 1) as f64;
            (var / BATCHES as f64).sqrt()
        } else if n >= 2 {
            let var = x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64;
            (var / n as f64).sqrt()
        } else {
            0.0
        };
        WindowStats { mean, stderr, n }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constant_series_has_zero_error() {
        let s = WindowStats::of(&[2.0; 100]);
        assert_eq!(s.mean, 2.0);
        assert_eq!(s.stderr, 0.0);
    }

    #[test]
    fn alternating_series_error_matches_batches() {
        // +-1 alternating: every batch of even size has mean exactly zero.
        let x: Vec<f64> = (0..200)
            .map(|i| if i % 2 == 0 { 1.0 } else { -1.0 })
            .collect();
        let s = WindowStats::of(&x);
        assert_eq!(s.mean, 0.0);
        assert!(s.stderr.abs() < 1e-15);
        // A linear trend: batch means 0.5*size*(2b+1)-ish spread gives a large error.
        let y: Vec<f64> = (0..200).map(f64::from).collect();
        let t = WindowStats::of(&y);
        assert!((t.mean - 99.5).abs() < 1e-12);
        // Batch means are 9.5 + 20 b: their std is 20 sqrt(110/12)/... compute exactly.
        let means: Vec<f64> = (0..10).map(|b| 9.5 + 20.0 * f64::from(b)).collect();
        let var = means.iter().map(|m| (m - 99.5).powi(2)).sum::<f64>() / 9.0;
        assert!((t.stderr - (var / 10.0).sqrt()).abs() < 1e-12);
    }
}
