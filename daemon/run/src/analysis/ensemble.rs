//! Ensemble averages of realizations on a common time axis.
//!
//! Every realization is sampled at its own frame instants, offset from its located switch
//! instant by a fraction of a frame that differs from one realization to the next. Each is
//! interpolated onto one grid t_k = t_start + k dt before averaging, so that the average never
//! mixes samples taken at different times after the switch. The interpolation is the cubic
//! through the four frames around each grid point (linear at a series' ends): a relaxation
//! is convex, and the straight line between frames a millisecond apart would lift it by
//! dt^2 T''/8, which moves a crossing by dt^2/(8 tau), about 10 us on the paper's layer, and the
//! Kovacs hump, which is a small difference of temperatures, by tenths of a percent.

use serde::Serialize;

/// Accumulates realizations of several channels (T, Tz, K...) on a fixed grid.
#[derive(Debug, Clone)]
pub struct Ensemble {
    t_start: f64,
    dt: f64,
    len: usize,
    channels: usize,
    /// Running mean and sum of squared deviations per point (Welford), which stay exact for
    /// nearly equal realizations where sum-of-squares arithmetic would cancel.
    mean: Vec<f64>,
    m2: Vec<f64>,
    count: Vec<u32>,
    realizations: u32,
}

/// The value at `tk` in [t[j], t[j + 1]]: the cubic through t[j - 1 ..= j + 2] where those
/// four exist and are finite, else the straight line between t[j] and t[j + 1].
pub(crate) fn interpolate(t: &[f64], v: &[f64], j: usize, tk: f64) -> f64 {
    if j >= 1 && j + 2 < t.len() && v[j - 1..=j + 2].iter().all(|x| x.is_finite()) {
        return extrapolate(&t[j - 1..=j + 2], &v[j - 1..=j + 2], tk);
    }
    let (t0, t1) = (t[j], t[j + 1]);
    let w = if t1 > t0 { (tk - t0) / (t1 - t0) } else { 0.0 };
    v[j] + w * (v[j + 1] - v[j])
}

/// The Lagrange polynomial through the points (`ts`, `vs`), at `x`.
pub(crate) fn extrapolate(ts: &[f64], vs: &[f64], x: f64) -> f64 {
    let mut sum = 0.0;
    for a in 0..ts.len() {
        let mut w = 1.0;
        for b in 0..ts.len() {
            if a != b {
                w *= (x - ts[b]) / (ts[a] - ts[b]);
            }
        }
        sum += w * vs[a];
    }
    sum
}

/// The averaged curve of one channel.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct AveragedCurve {
    pub t: Vec<f64>,
    pub mean: Vec<f64>,
    /// Standard error of the mean across realizations (0 with one realization).
    pub stderr: Vec<f64>,
    /// Realizations that cover each grid point.
    pub count: Vec<u32>,
}

impl Ensemble {
    pub fn new(t_start: f64, dt: f64, len: usize, channels: usize) -> Self {
        Ensemble {
            t_start,
            dt,
            len,
            channels,
            mean: vec![0.0; len * channels],
            m2: vec![0.0; len * channels],
            count: vec![0; len * channels],
            realizations: 0,
        }
    }

    pub fn realizations(&self) -> u32 {
        self.realizations
    }

    /// Adds one realization: sample times `t` (increasing) and, per channel, the values at
    /// those times (`None` for a channel the realization lacks, or a non-finite value).
    pub fn add(&mut self, t: &[f64], values: &[&[f64]]) {
        assert_eq!(values.len(), self.channels, "one slice per channel");
        self.realizations += 1;
        if t.len() < 2 {
            return;
        }
        let mut j = 0;
        for k in 0..self.len {
            let tk = self.t_start + k as f64 * self.dt;
            if tk < t[0] || tk > t[t.len() - 1] {
                continue;
            }
            while j + 2 < t.len() && t[j + 1] < tk {
                j += 1;
            }
            for (c, v) in values.iter().enumerate() {
                if v.is_empty() {
                    continue;
                }
                let x = interpolate(t, v, j, tk);
                if x.is_finite() {
                    let i = c * self.len + k;
                    self.count[i] += 1;
                    let delta = x - self.mean[i];
                    self.mean[i] += delta / f64::from(self.count[i]);
                    self.m2[i] += delta * (x - self.mean[i]);
                }
            }
        }
    }

    /// The averaged curve of `channel`, on the grid points that at least one realization
    /// covers.
    pub fn curve(&self, channel: usize) -> AveragedCurve {
        let mut out = AveragedCurve {
            t: Vec::new(),
            mean: Vec::new(),
            stderr: Vec::new(),
            count: Vec::new(),
        };
        for k in 0..self.len {
            let i = channel * self.len + k;
            let n = self.count[i];
            if n == 0 {
                continue;
            }
            let nf = f64::from(n);
            let mean = self.mean[i];
            let var = if n > 1 { self.m2[i] / (nf - 1.0) } else { 0.0 };
            out.t.push(self.t_start + k as f64 * self.dt);
            out.mean.push(mean);
            out.stderr.push((var / nf).sqrt());
            out.count.push(n);
        }
        out
    }
}

impl AveragedCurve {
    /// The mean at `t`, linearly interpolated; `None` outside the curve.
    pub fn at(&self, t: f64) -> Option<f64> {
        let n = self.t.len();
        if n == 0 || t < self.t[0] || t > self.t[n - 1] {
            return None;
        }
        let j = self.t.partition_point(|&x| x <= t).clamp(1, n - 1);
        let (t0, t1) = (self.t[j - 1], self.t[j]);
        let w = if t1 > t0 { (t - t0) / (t1 - t0) } else { 0.0 };
        Some(self.mean[j - 1] + w * (self.mean[j] - self.mean[j - 1]))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shifted_samplings_of_one_line_average_to_the_line() {
        let mut e = Ensemble::new(0.0, 0.01, 50, 1);
        for r in 0..7 {
            let offset = 0.001 * f64::from(r);
            let t: Vec<f64> = (0..80)
                .map(|i| -0.1 + offset + 0.01 * f64::from(i))
                .collect();
            let v: Vec<f64> = t.iter().map(|&x| 3.0 * x + 1.0).collect();
            e.add(&t, &[&v]);
        }
        let c = e.curve(0);
        assert_eq!(c.t.len(), 50);
        for (t, m) in c.t.iter().zip(&c.mean) {
            assert!((m - (3.0 * t + 1.0)).abs() < 1e-12);
        }
        assert!(c.stderr.iter().all(|&s| s < 1e-9));
        assert!((c.at(0.125).unwrap() - 1.375).abs() < 1e-12);
        assert!(c.at(5.0).is_none());
    }

    #[test]
    fn stderr_of_two_offsets() {
        let mut e = Ensemble::new(0.0, 1.0, 3, 2);
        let t = [0.0, 1.0, 2.0];
        e.add(&t, &[&[1.0, 1.0, 1.0], &[]]);
        e.add(&t, &[&[3.0, 3.0, 3.0], &[]]);
        let c = e.curve(0);
        assert_eq!(c.mean, vec![2.0; 3]);
        // Sample std sqrt(2), stderr sqrt(2)/sqrt(2) = 1.
        assert!(c.stderr.iter().all(|&s| (s - 1.0).abs() < 1e-12));
        assert!(e.curve(1).t.is_empty());
    }
}
