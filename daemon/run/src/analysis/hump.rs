//! Waiting times and the anomalous Kovacs hump.

use super::ensemble::AveragedCurve;
use serde::Serialize;

/// The first instant at or after `from` where `curve` falls to `level`, interpolated linearly
/// between the grid points that bracket the crossing. `None` if it never gets there.
pub fn crossing_time(curve: &AveragedCurve, level: f64, from: f64) -> Option<f64> {
    let (t, y) = (&curve.t, &curve.mean);
    (1..t.len()).find_map(|i| {
        if t[i] < from || t[i - 1] < from {
            return None;
        }
        let (y0, y1) = (y[i - 1], y[i]);
        if y0 >= level && y1 <= level && y0 > y1 {
            // The straight line's crossing, refined on the cubic through the neighbours (a
            // relaxation is convex: the line crosses late by dt^2 T'' / (8 |T'|)).
            let (ta, tb) = (t[i - 1], t[i]);
            let mut x = ta + (y0 - level) / (y0 - y1) * (tb - ta);
            if i >= 2 && i + 1 < t.len() {
                let (mut lo, mut hi) = (ta, tb);
                for _ in 0..60 {
                    let v = super::ensemble::interpolate(t, y, i - 1, x);
                    if v > level {
                        lo = x;
                    } else {
                        hi = x;
                    }
                    x = 0.5 * (lo + hi);
                }
            }
            Some(x)
        } else if y0 == level {
            Some(t[i - 1])
        } else {
            None
        }
    })
}

/// The minimum of H(t) = T(t)/T_s* - 1 after the switch.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Hump {
    /// H_min = T_min/T_s* - 1.
    pub h_min: f64,
    /// Its standard error across realizations.
    pub h_min_err: f64,
    /// Seconds from the switch to the minimum.
    pub t_min: f64,
}

/// The hump of a Kovacs curve `temperature` (time zeroed at the switch to Gamma_w) relative to
/// the steady temperature `t_star` at Gamma_w. The grid minimum is refined by the parabola
/// through it and its neighbours, which removes the grid's bias on t_min and H_min.
pub fn hump(temperature: &AveragedCurve, t_star: f64) -> Option<Hump> {
    let (t, y) = (&temperature.t, &temperature.mean);
    let first = t.partition_point(|&x| x < 0.0);
    let (i, _) = y
        .iter()
        .enumerate()
        .skip(first)
        .min_by(|a, b| a.1.total_cmp(b.1))?;
    let (mut t_min, mut y_min) = (t[i], y[i]);
    if i > first && i + 1 < y.len() {
        let (ya, yb, yc) = (y[i - 1], y[i], y[i + 1]);
        let denom = ya - 2.0 * yb + yc;
        if denom > 0.0 {
            let h = t[i + 1] - t[i];
            let shift = 0.5 * (ya - yc) / denom;
            t_min = t[i] + shift * h;
            y_min = yb - 0.25 * (ya - yc) * shift;
        }
    }
    Some(Hump {
        h_min: y_min / t_star - 1.0,
        h_min_err: temperature.stderr[i] / t_star,
        t_min,
    })
}

/// The kurtosis time t_m: the earliest instant after the switch from which on the averaged
/// kurtosis stays within `band` (relative) of its steady value. `None` if it never settles
/// within the record.
pub fn kurtosis_time(kurtosis: &AveragedCurve, steady: f64, band: f64) -> Option<f64> {
    let inside = |k: f64| (k - steady).abs() <= band * steady.abs();
    let first = kurtosis.t.partition_point(|&x| x < 0.0);
    let last_outside = (first..kurtosis.t.len())
        .rev()
        .find(|&i| !inside(kurtosis.mean[i]));
    match last_outside {
        None => kurtosis.t.get(first).copied(),
        Some(i) if i + 1 < kurtosis.t.len() => Some(kurtosis.t[i + 1]),
        Some(_) => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(t: Vec<f64>, f: impl Fn(f64) -> f64) -> AveragedCurve {
        let mean: Vec<f64> = t.iter().map(|&x| f(x)).collect();
        AveragedCurve {
            stderr: vec![0.0; t.len()],
            count: vec![1; t.len()],
            t,
            mean,
        }
    }

    fn grid(a: f64, b: f64, n: usize) -> Vec<f64> {
        (0..n)
            .map(|i| a + (b - a) * i as f64 / (n - 1) as f64)
            .collect()
    }

    #[test]
    fn crossing_of_an_exponential() {
        let c = curve(grid(-0.1, 3.0, 3101), |t| {
            if t < 0.0 { 4.0 } else { 1.0 + 3.0 * (-t).exp() }
        });
        // 1 + 3 exp(-t) = 2 at t = ln 3.
        let t = crossing_time(&c, 2.0, 0.0).unwrap();
        assert!((t - 3f64.ln()).abs() < 1e-6, "{t}");
        assert!(crossing_time(&c, 0.5, 0.0).is_none());
    }

    #[test]
    fn hump_of_the_linear_theory_shape() {
        // H(t) = A (exp(l1 t) - exp(l2 t)) / (l1 - l2): minimum at ln(l2/l1)/(l1 - l2).
        let (l1, l2, a) = (-2.0f64, -50.0f64, -0.3f64);
        let h = |t: f64| {
            if t < 0.0 {
                0.0
            } else {
                a * ((l1 * t).exp() - (l2 * t).exp()) / (l1 - l2)
            }
        };
        let c = curve(grid(-0.01, 2.0, 2011), |t| 2.0 * (1.0 + h(t)));
        let hump = hump(&c, 2.0).unwrap();
        let t_min = (l2 / l1).ln() / (l1 - l2);
        assert!((hump.t_min - t_min).abs() < 1e-5, "{hump:?} vs {t_min}");
        assert!((hump.h_min - h(t_min)).abs() < 1e-8, "{hump:?}");
        assert!(hump.h_min < 0.0);
    }

    #[test]
    fn kurtosis_settles() {
        let c = curve(grid(0.0, 1.0, 1001), |t| 2.0 + 0.5 * (-t / 0.1).exp());
        // 0.5 exp(-t/0.1) <= 0.02 * 2 at t = 0.1 ln(12.5).
        let t_m = kurtosis_time(&c, 2.0, 0.02).unwrap();
        assert!((t_m - 0.1 * 12.5f64.ln()).abs() < 2e-3, "{t_m}");
        let never = curve(grid(0.0, 1.0, 11), |_| 3.0);
        assert!(kurtosis_time(&never, 2.0, 0.02).is_none());
    }
}
