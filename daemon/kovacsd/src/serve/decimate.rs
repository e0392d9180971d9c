//! Curves cut down to what a plot can show, on the server: a relaxation of 10^5 frames goes
//! to the browser as a thousand points that still draw the same envelope.
//!
//! Min/max decimation: the samples are split into equal runs of consecutive indices, and each
//! run keeps its smallest and its largest value (in their original order), plus the very
//! first and last samples. Unlike taking every k-th sample, no peak can fall between the
//! samples kept, so a hump's minimum and a noise spike both survive.

/// The indices to keep of `y` so that at most `points` remain (`points` >= 2). Indices come
/// back increasing, so the same selection applies to `t`, `stderr` and any other column.
/// NaN samples are never chosen as extremes unless a run holds nothing else.
pub fn min_max_indices(y: &[f64], points: usize) -> Vec<usize> {
    let n = y.len();
    let points = points.max(2);
    if n <= points {
        return (0..n).collect();
    }
    // Two per bucket, and room for the first and last samples.
    let buckets = ((points - 2) / 2).max(1);
    let mut keep = Vec::with_capacity(2 * buckets + 2);
    keep.push(0);
    for b in 0..buckets {
        let (start, end) = (b * n / buckets, (b + 1) * n / buckets);
        let (mut lo, mut hi) = (None::<usize>, None::<usize>);
        for i in start..end {
            let v = y[i];
            if v.is_nan() {
                continue;
            }
            if lo.is_none_or(|j| v < y[j]) {
                lo = Some(i);
            }
            if hi.is_none_or(|j| v > y[j]) {
                hi = Some(i);
            }
        }
        let (lo, hi) = match (lo, hi) {
            (Some(lo), Some(hi)) => (lo, hi),
            _ => (start, start),
        };
        keep.push(lo.min(hi));
        keep.push(lo.max(hi));
    }
    keep.push(n - 1);
    keep.dedup();
    keep
}

/// Picks `indices` out of `column`.
pub fn pick(column: &[f64], indices: &[usize]) -> Vec<f64> {
    indices.iter().map(|&i| column[i]).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn short_curves_pass_whole() {
        let y = [3.0, 1.0, 2.0];
        assert_eq!(min_max_indices(&y, 10), vec![0, 1, 2]);
    }

    #[test]
    fn peaks_survive_and_the_budget_holds() {
        let n = 100_000;
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 1e-3).collect();
        let mut y: Vec<f64> = t.iter().map(|t| (t * 0.7).sin()).collect();
        // One-sample spikes where every-k-th sampling would miss them.
        y[12_345] = 5.0;
        y[67_891] = -4.0;
        for points in [10, 1000, 4097] {
            let keep = min_max_indices(&y, points);
            assert!(keep.len() <= points, "{} > {points}", keep.len());
            assert!(keep.windows(2).all(|w| w[0] < w[1]), "indices increase");
            assert_eq!(keep[0], 0);
            assert_eq!(*keep.last().unwrap(), n - 1);
            assert!(keep.contains(&12_345) && keep.contains(&67_891));
            let ty = pick(&t, &keep);
            assert!(ty.windows(2).all(|w| w[0] < w[1]));
        }
        // Within every bucket the envelope is exact: the sine's own extremes +-1 are kept.
        let keep = min_max_indices(&y, 1000);
        let kept = pick(&y, &keep);
        let near = |target: f64| kept.iter().filter(|v| (*v - target).abs() < 1e-6).count();
        // 100 s of sin(0.7 t) has 11 maxima and 11 minima; each lies in some bucket.
        assert!(near(1.0) >= 11 && near(-1.0) >= 11);
    }

    #[test]
    fn nan_samples_are_not_extremes() {
        let mut y = vec![f64::NAN; 100];
        y[50] = 1.0;
        y[70] = -1.0;
        let keep = min_max_indices(&y, 6);
        assert!(keep.contains(&50) && keep.contains(&70), "{keep:?}");
    }
}
