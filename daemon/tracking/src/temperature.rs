//! Per-frame T and K of a clip of located frames, corrected for the localisation noise.
//!
//! A sphere located with an error e (rms s per axis, independent between frames) moves by
//! d = Δ + e₁ − e₀ between two frames, so the mean squared displacement over k frames is
//! MSD(k) = N + <|Δ_k|²> with the same noise floor N = 4s² at every lag. At 0.1–0.3 px per
//! frame (the slow states of the layer) N is several per cent of MSD(1), and T from raw
//! frame differences runs high by N/<|Δ₁|²>. The motion itself grows with the lag: ballistic
//! between collisions, <|Δ_k|²> = a k² (1 − k/(3τ) + …) with a = <v²>Δt² and τ the velocity's
//! correlation time in frames. So the floor is taken from trajectories linked over several
//! frames of the clip itself:
//!
//! * [`NoiseCorrection::Ballistic`] with 2 lags: MSD(k) = N + a k², so
//!   N = (4 M₁ − M₂)/3. Collisions within two frames make M₂ short of 4a, and N comes out
//!   too high by 1/3 of that shortfall.
//! * [`NoiseCorrection::Cubic`]: MSD(k) = N + a k² + b k³ (the cubic term is the
//!   collisions' first correction), unbiased by collisions to that order, at the price of a
//!   noisier N. On the MD twin's frames it read 2–4 % higher than the two-lag fit, and more
//!   lags did worse either way (docs/TRACKING.md): the noise there is not independent
//!   between frames.
//! * [`NoiseCorrection::Adaptive`] (the default): the two-lag fit's a / N decides. Where the
//!   motion over a frame is at least [`ADAPTIVE_SNR`] times the floor (the fast states, where
//!   collisions within two frames bias the two-lag floor high and T low, by 3 % at
//!   Gamma = 12.5, and the cubic term is well determined), the cubic fit over 3 lags; below
//!   (the slow states, where the floor is a large part of MSD(1) and the cubic term fits its
//!   noise), the two-lag fit. The threshold sits between the protocol's slowest state
//!   (Gamma = 5, a / N ≈ 7 on the MD twin's frames) and the slower ones outside it
//!   (Gamma = 3, ≈ 2.4), so one estimator serves a whole relaxation curve Gamma_0 → Gamma_s.
//!
//! Each frame's moments then come from its own displacements with N taken off: for d = Δ + η,
//! η isotropic Gaussian with <|η|²> = N, <|d|²> = <|Δ|²> + N and
//! <|d|⁴> = <|Δ|⁴> + 4N<|Δ|²> + 2N², so <|Δ|⁴> = <|d|⁴> − 4N<|Δ|²> − 2N².
//!
//! Spheres at different heights in the gap overlap in a top view, and a centroid may shift
//! by a fraction of a pixel for a few frames as two blobs merge and part. Such a shift adds
//! more to MSD(2) than white noise does and no floor takes it off, so features whose second
//! difference along the trajectory is an outlier are left out first
//! ([`TemperatureParams::jump_sd`]); optionally, so are features with another closer than
//! `exclusion_px` in their frame.

use super::link::{LinkParams, link_frames};
use super::velocity::Calibration;
use kovacs_rig::Moments;

/// How the noise floor is estimated: a least-squares fit of the mean squared displacement
/// at lags 1..=`lags` frames over the trajectories that last them all.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseCorrection {
    /// Raw frame differences: T is high by the noise floor.
    None,
    /// MSD(k) = N + a k² (at least 2 lags).
    Ballistic { lags: usize },
    /// MSD(k) = N + a k² + b k³ (at least 3 lags).
    Cubic { lags: usize },
    /// `Cubic { lags: 3 }` where the two-lag fit's a / N is at least [`ADAPTIVE_SNR`], else
    /// `Ballistic { lags: 2 }`.
    #[default]
    Adaptive,
}

/// The motion-to-noise ratio a / N of the two-lag fit from which
/// [`NoiseCorrection::Adaptive`] takes the cubic fit. Measured on the MD twin's frames
/// (docs/TRACKING.md): a / N ≈ 17 at Gamma = 12.5, 7.3 at 5, 2.4 at 3 and 1.4 at 2; the cubic
/// fit is within 1 % of the exact T down to Gamma = 5 and the two-lag fit the better below.
pub const ADAPTIVE_SNR: f64 = 4.0;

impl NoiseCorrection {
    /// Lags the fit uses (0: none), at least as many as the model has terms.
    fn lags(self) -> usize {
        match self {
            NoiseCorrection::None => 0,
            NoiseCorrection::Ballistic { lags } => lags.max(2),
            NoiseCorrection::Cubic { lags } => lags.max(3),
            NoiseCorrection::Adaptive => 3,
        }
    }
}

/// How a clip's temperatures are estimated. Lengths in pixels.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TemperatureParams {
    pub link: LinkParams,
    /// Features with another within this distance in their own frame are left out; `None`
    /// keeps all.
    pub exclusion_px: Option<f64>,
    pub noise: NoiseCorrection,
    /// A feature whose second difference along its trajectory (r₊ − 2r + r₋) exceeds this
    /// many robust standard deviations of the clip's is left out, with both its links: a
    /// centroid that jumps between two overlapping spheres. `None` keeps all.
    pub jump_sd: Option<f64>,
}

impl Default for TemperatureParams {
    fn default() -> Self {
        TemperatureParams {
            link: LinkParams::default(),
            exclusion_px: None,
            noise: NoiseCorrection::default(),
            // Measured on the MD twin's frames (docs/TRACKING.md): 5 sd drops the jumps
            // that made the slowest states' T two to five times too high.
            jump_sd: Some(5.0),
        }
    }
}

/// A clip's noise floor and the fit it came from.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct NoiseFloor {
    /// N: what the localisation noise adds to a displacement's squared length, px²
    /// (4 s² for an rms error s per axis).
    pub n_px2: f64,
    /// a: the noise-free lag-1 displacement's squared length extrapolated to short times,
    /// px² (<v²> Δt²).
    pub a_px2: f64,
    /// b: the cubic (collision) term, px²; 0 for the two-lag model.
    pub b_px2: f64,
    /// The model the floor came from: for `Adaptive`, the one it chose.
    pub model: NoiseCorrection,
    /// Mean squared displacement at lag 1 over the trajectories used, px².
    pub lag1_px2: f64,
    /// Trajectories (starting points) the MSDs average over.
    pub samples: usize,
}

/// One frame interval's estimate.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameTemperature {
    /// The interval's earlier frame, as an index into the clip's frames.
    pub frame: usize,
    /// Displacements used.
    pub links: usize,
    /// <|d|²> of those displacements, px², before the correction.
    pub raw_m2_px2: f64,
    /// T and K after the correction; `None` without displacements.
    pub moments: Option<Moments>,
    /// The corrected <|Δ|²> was not positive (the noise floor exceeds the motion): T is
    /// set to 0 and K to `None`.
    pub clamped: bool,
}

/// The estimates of one clip.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct ClipTemperature {
    /// One per pair of consecutive frames, in order.
    pub frames: Vec<FrameTemperature>,
    /// `None` where no correction was asked for, or the clip has too few trajectories over
    /// the model's lags: the frames' moments are then uncorrected.
    pub noise: Option<NoiseFloor>,
}

/// For each feature of a frame, whether it stands clear of every other by `r` px.
pub fn isolated(points: &[[f64; 2]], r: f64) -> Vec<bool> {
    let mut keep = vec![true; points.len()];
    if r.is_nan() || r <= 0.0 || points.len() < 2 {
        return keep;
    }
    let (mut x0, mut y0) = (f64::MAX, f64::MAX);
    let (mut x1, mut y1) = (f64::MIN, f64::MIN);
    for p in points {
        x0 = x0.min(p[0]);
        y0 = y0.min(p[1]);
        x1 = x1.max(p[0]);
        y1 = y1.max(p[1]);
    }
    if !(x0.is_finite() && y0.is_finite() && x1.is_finite() && y1.is_finite()) {
        return keep;
    }
    let nx = (((x1 - x0) / r).floor() as usize + 1).clamp(1, 1 << 12);
    let ny = (((y1 - y0) / r).floor() as usize + 1).clamp(1, 1 << 12);
    let cell = |p: &[f64; 2]| {
        (
            (((p[0] - x0) / r) as usize).min(nx - 1),
            (((p[1] - y0) / r) as usize).min(ny - 1),
        )
    };
    let mut cells: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
    for (i, p) in points.iter().enumerate() {
        let (cx, cy) = cell(p);
        cells[cy * nx + cx].push(i as u32);
    }
    let r2 = r * r;
    for (i, p) in points.iter().enumerate() {
        let (cx, cy) = cell(p);
        'cells: for gy in cy.saturating_sub(1)..=(cy + 1).min(ny - 1) {
            for gx in cx.saturating_sub(1)..=(cx + 1).min(nx - 1) {
                for &j in &cells[gy * nx + gx] {
                    let q = points[j as usize];
                    if j as usize != i && (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) < r2 {
                        keep[i] = false;
                        break 'cells;
                    }
                }
            }
        }
    }
    keep
}

/// The model [`NoiseCorrection::Adaptive`] stands for, from the two-lag fit of `msd`
/// (lags 1, 2, …); any other model is itself. `None` when the two-lag fit fails.
fn choose(noise: NoiseCorrection, msd: &[f64]) -> Option<NoiseCorrection> {
    if noise != NoiseCorrection::Adaptive {
        return Some(noise);
    }
    let (n, a, _) = fit(NoiseCorrection::Ballistic { lags: 2 }, msd.get(..2)?)?;
    Some(if a >= ADAPTIVE_SNR * n {
        NoiseCorrection::Cubic { lags: 3 }
    } else {
        NoiseCorrection::Ballistic { lags: 2 }
    })
}

/// The model's least-squares fit to the MSDs at lags 1, 2, … (`msd[k - 1]`): (N, a, b).
fn fit(noise: NoiseCorrection, msd: &[f64]) -> Option<(f64, f64, f64)> {
    let terms = match noise {
        NoiseCorrection::None => return None,
        NoiseCorrection::Ballistic { .. } => 2,
        NoiseCorrection::Cubic { .. } => 3,
        // Resolved to one of the others by `choose` first.
        NoiseCorrection::Adaptive => return None,
    };
    if msd.len() < terms {
        return None;
    }
    // Normal equations of M_k = N + a k² (+ b k³).
    let mut m = [[0.0f64; 4]; 3];
    for (k, &y) in msd.iter().enumerate() {
        let k = (k + 1) as f64;
        let row = [1.0, k * k, k * k * k];
        for i in 0..terms {
            for j in 0..terms {
                m[i][j] += row[i] * row[j];
            }
            m[i][3] += row[i] * y;
        }
    }
    // Gauss-Jordan on a small, well-posed system (lags are distinct).
    for c in 0..terms {
        let p = m[c][c];
        if p == 0.0 || p.is_nan() {
            return None;
        }
        m[c].iter_mut().skip(c).for_each(|v| *v /= p);
        let pivot = m[c];
        for (r, row) in m.iter_mut().enumerate().take(terms) {
            if r != c {
                let f = row[c];
                for (v, q) in row.iter_mut().zip(pivot).skip(c) {
                    *v -= f * q;
                }
            }
        }
    }
    let b = if terms == 3 { m[2][3] } else { 0.0 };
    Some((m[0][3], m[1][3], b))
}

/// T and K of one interval from Σ|d|², Σ|d|⁴ over `n` displacements, with the noise floor
/// `noise` (px²) taken off.
fn corrected(s2: f64, s4: f64, n: usize, noise: f64, cal: &Calibration) -> (Moments, bool) {
    let n = n as f64;
    let (d2, d4) = (s2 / n, s4 / n);
    let m2 = d2 - noise;
    let m4 = d4 - 4.0 * noise * m2 - 2.0 * noise * noise;
    let k = cal.pixel_size_m / cal.frame_interval_s;
    if m2.is_nan() || m2 <= 0.0 {
        let m = Moments {
            temperature: 0.0,
            tz: None,
            kurtosis: None,
        };
        return (m, true);
    }
    let m = Moments {
        temperature: 0.5 * cal.mass_kg * m2 * k * k,
        tz: None,
        kurtosis: (m4 > 0.0).then(|| m4 / (m2 * m2)),
    };
    (m, false)
}

/// Second differences below this many rms displacements are taken for collisions.
const MOTION_LIMIT: f64 = 3.0;

/// Unlinks features whose second difference is an outlier (see
/// [`TemperatureParams::jump_sd`]).
fn drop_jumps(frames: &[Vec<[f64; 2]>], next: &mut [Vec<Option<u32>>], c: f64) {
    // prev[k][j]: the feature of frame k - 1 that feature j of frame k came from.
    let mut prev: Vec<Vec<Option<u32>>> = frames.iter().map(|f| vec![None; f.len()]).collect();
    for (k, to) in next.iter().enumerate() {
        for (i, j) in to.iter().enumerate() {
            if let Some(j) = j {
                prev[k + 1][*j as usize] = Some(i as u32);
            }
        }
    }
    let mut acc = Vec::new();
    for k in 1..frames.len().saturating_sub(1) {
        for (j, r) in frames[k].iter().enumerate() {
            if let (Some(a), Some(b)) = (prev[k][j], next[k][j]) {
                let (a, b) = (frames[k - 1][a as usize], frames[k + 1][b as usize]);
                let q = [b[0] - 2.0 * r[0] + a[0], b[1] - 2.0 * r[1] + a[1]];
                acc.push((k, j, (q[0] * q[0] + q[1] * q[1]).sqrt()));
            }
        }
    }
    if acc.len() < 8 {
        return;
    }
    let mut m: Vec<f64> = acc.iter().map(|a| a.2).collect();
    let mid = m.len() / 2;
    let median = *m.select_nth_unstable_by(mid, f64::total_cmp).1;
    // |q| of an isotropic Gaussian with sd s per axis has its median at s sqrt(2 ln 2).
    let noise_limit = c * median / (2.0 * std::f64::consts::LN_2).sqrt();
    // Collisions change a sphere's velocity by up to about its speed: second differences up to
    // a few rms displacements are motion, not jumps, and are kept however fast the layer.
    let (mut s2, mut n) = (0.0, 0usize);
    for (k, to) in next.iter().enumerate() {
        for (i, j) in to.iter().enumerate() {
            if let Some(j) = j {
                let (a, b) = (frames[k][i], frames[k + 1][*j as usize]);
                s2 += (b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2);
                n += 1;
            }
        }
    }
    let limit = noise_limit.max(MOTION_LIMIT * (s2 / n.max(1) as f64).sqrt());
    for &(k, j, q) in &acc {
        if q > limit {
            if let Some(a) = prev[k][j] {
                next[k - 1][a as usize] = None;
            }
            next[k][j] = None;
        }
    }
}

/// T and K for every interval of a clip of located frames (centres in px, in order, one
/// frame interval apart as `cal` says), the noise floor estimated from the clip itself.
pub fn clip_temperature(
    frames: &[Vec<[f64; 2]>],
    cal: &Calibration,
    p: &TemperatureParams,
) -> ClipTemperature {
    if frames.len() < 2 {
        return ClipTemperature::default();
    }
    let usable: Vec<Vec<bool>> = frames
        .iter()
        .map(|f| match p.exclusion_px {
            Some(r) => isolated(f, r),
            None => vec![true; f.len()],
        })
        .collect();
    // next[k][i]: the feature of frame k + 1 that feature i of frame k became, where both
    // are usable.
    let next: Vec<Vec<Option<u32>>> = frames
        .windows(2)
        .enumerate()
        .map(|(k, w)| {
            let mut to = vec![None; w[0].len()];
            for (i, j) in link_frames(&w[0], &w[1], &p.link).pairs {
                if usable[k][i] && usable[k + 1][j] {
                    to[i] = Some(j as u32);
                }
            }
            to
        })
        .collect();
    let mut next = next;
    if let Some(c) = p.jump_sd {
        drop_jumps(frames, &mut next, c);
    }
    let lags = p.noise.lags();
    let mut noise = None;
    if lags > 0 && frames.len() > lags {
        // Only trajectories that last all the lags, so that every lag averages the same
        // spheres.
        let mut sum = vec![0.0f64; lags];
        let mut d = vec![0.0f64; lags];
        let mut samples = 0usize;
        for k in 0..frames.len() - lags {
            for (i, r0) in frames[k].iter().enumerate() {
                let mut at = i;
                let mut whole = true;
                for (l, dl) in d.iter_mut().enumerate().take(lags) {
                    let Some(j) = next[k + l][at] else {
                        whole = false;
                        break;
                    };
                    at = j as usize;
                    let r = frames[k + l + 1][at];
                    *dl = (r[0] - r0[0]).powi(2) + (r[1] - r0[1]).powi(2);
                }
                if whole {
                    samples += 1;
                    for l in 0..lags {
                        sum[l] += d[l];
                    }
                }
            }
        }
        if samples > 0 {
            let msd: Vec<f64> = sum.iter().map(|s| s / samples as f64).collect();
            if let Some(model) = choose(p.noise, &msd)
                && let Some((n, a, b)) = fit(model, &msd[..model.lags().min(msd.len())])
                && n.is_finite()
            {
                noise = Some(NoiseFloor {
                    n_px2: n,
                    a_px2: a,
                    b_px2: b,
                    model,
                    lag1_px2: msd[0],
                    samples,
                });
            }
        }
    }
    // What the noise adds at lag 1 by the fit: N itself where the model is solved exactly,
    // and with more lags the part of M₁ the motion's fit does not explain.
    let floor = noise.map_or(0.0, |f| f.lag1_px2 - f.a_px2 - f.b_px2);
    let out = frames
        .windows(2)
        .enumerate()
        .map(|(k, w)| {
            let (mut s2, mut s4, mut n) = (0.0, 0.0, 0usize);
            for (i, to) in next[k].iter().enumerate() {
                if let Some(j) = to {
                    let (a, b) = (w[0][i], w[1][*j as usize]);
                    let d2 = (b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2);
                    s2 += d2;
                    s4 += d2 * d2;
                    n += 1;
                }
            }
            if n == 0 {
                return FrameTemperature {
                    frame: k,
                    links: 0,
                    raw_m2_px2: 0.0,
                    moments: None,
                    clamped: false,
                };
            }
            let (m, clamped) = corrected(s2, s4, n, floor, cal);
            FrameTemperature {
                frame: k,
                links: n,
                raw_m2_px2: s2 / n as f64,
                moments: Some(m),
                clamped,
            }
        })
        .collect();
    ClipTemperature { frames: out, noise }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    /// Unit calibration: T = <|d|²>/2 in px² per frame.
    fn unit() -> Calibration {
        Calibration {
            pixel_size_m: 1.0,
            frame_interval_s: 1.0,
            mass_kg: 1.0,
        }
    }

    /// `n` spheres on a 20 px lattice moving ballistically with the velocities `vel` gives,
    /// each velocity redrawn with probability `p` per frame (a collision), seen through a
    /// position error of rms `s` per axis. Returns the noisy frames and the noise-free
    /// per-interval <|Δ|²> and <|Δ|⁴>.
    fn clip(
        n: usize,
        frames: usize,
        s: f64,
        p: f64,
        seed: u64,
        mut vel: impl FnMut(&mut ChaCha8Rng) -> [f64; 2],
    ) -> (Vec<Vec<[f64; 2]>>, f64, f64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let noise = Normal::new(0.0, s).unwrap();
        let side = (n as f64).sqrt().ceil() as usize;
        let mut r: Vec<[f64; 2]> = (0..n)
            .map(|i| [20.0 * (i % side) as f64, 20.0 * (i / side) as f64])
            .collect();
        let mut v: Vec<[f64; 2]> = (0..n).map(|_| vel(&mut rng)).collect();
        let (mut d2, mut d4) = (0.0, 0.0);
        let mut out = Vec::new();
        for k in 0..frames {
            if k > 0 {
                for (ri, vi) in r.iter_mut().zip(&mut v) {
                    if rng.random::<f64>() < p {
                        *vi = vel(&mut rng);
                    }
                    ri[0] += vi[0];
                    ri[1] += vi[1];
                    let q = vi[0] * vi[0] + vi[1] * vi[1];
                    d2 += q;
                    d4 += q * q;
                }
            }
            out.push(
                r.iter()
                    .map(|q| [q[0] + noise.sample(&mut rng), q[1] + noise.sample(&mut rng)])
                    .collect(),
            );
        }
        let m = (n * (frames - 1)) as f64;
        (out, d2 / m, d4 / m)
    }

    fn gaussian(sd: f64) -> impl FnMut(&mut ChaCha8Rng) -> [f64; 2] {
        let g = Normal::new(0.0, sd).unwrap();
        move |rng| [g.sample(rng), g.sample(rng)]
    }

    /// Mean over the clip's intervals of T (per link, as the frames weigh alike here).
    fn mean_t(c: &ClipTemperature) -> f64 {
        let t: Vec<f64> = c
            .frames
            .iter()
            .filter_map(|f| f.moments.map(|m| m.temperature))
            .collect();
        t.iter().sum::<f64>() / t.len() as f64
    }

    fn params(noise: NoiseCorrection) -> TemperatureParams {
        TemperatureParams {
            noise,
            ..TemperatureParams::default()
        }
    }

    #[test]
    fn the_noise_floor_is_taken_off_slow_ballistic_motion() {
        // 0.1 px rms per axis per frame seen through 0.02 px of noise: the raw T is high by
        // 4 s² / <|Δ|²> = 8 %. Over 400 spheres x 60 frames the two- and three-lag floors
        // scatter by 0.1-0.3 % of T (measured over seeds), so 1 % is a wide margin.
        let (frames, d2, _) = clip(400, 60, 0.02, 0.0, 1, gaussian(0.1));
        let truth = 0.5 * d2;
        let raw = mean_t(&clip_temperature(
            &frames,
            &unit(),
            &params(NoiseCorrection::None),
        ));
        assert!((raw / truth - 1.08).abs() < 0.01, "raw {}", raw / truth);
        for noise in [
            NoiseCorrection::Ballistic { lags: 2 },
            NoiseCorrection::Cubic { lags: 3 },
        ] {
            let c = clip_temperature(&frames, &unit(), &params(noise));
            let t = mean_t(&c);
            assert!((t / truth - 1.0).abs() < 0.01, "{noise:?}: {}", t / truth);
            let f = c.noise.unwrap();
            assert!(
                (f.n_px2 / (4.0 * 0.02f64.powi(2)) - 1.0).abs() < 0.15,
                "{f:?}"
            );
            assert!(c.frames.iter().all(|f| !f.clamped));
        }
    }

    #[test]
    fn collisions_bias_the_two_lag_floor_and_not_the_three_lag_one() {
        // Velocities redrawn with probability 0.05 per frame: M₂ falls short of 4 M₁ by
        // about 5 %, which the two-lag model reads as noise (T about 1.5 % low); the cubic
        // term of the three-lag model absorbs it. The three-lag estimate scatters by about
        // 0.5 % over seeds here.
        let (frames, d2, _) = clip(900, 80, 0.02, 0.05, 2, gaussian(0.15));
        let truth = 0.5 * d2;
        let two = mean_t(&clip_temperature(
            &frames,
            &unit(),
            &params(NoiseCorrection::Ballistic { lags: 2 }),
        ));
        let three = mean_t(&clip_temperature(
            &frames,
            &unit(),
            &params(NoiseCorrection::Cubic { lags: 3 }),
        ));
        assert!(two / truth - 1.0 < -0.007, "two-lag {}", two / truth);
        assert!(
            (three / truth - 1.0).abs() < 0.015,
            "three-lag {}",
            three / truth
        );
    }

    #[test]
    fn adaptive_takes_the_cubic_fit_only_where_the_motion_stands_well_above_the_floor() {
        // Fast, colliding motion (a / N ≈ 28): the cubic fit, unbiased by the collisions
        // where the two-lag one reads T low (the test above).
        let (frames, d2, _) = clip(900, 80, 0.02, 0.05, 2, gaussian(0.15));
        let c = clip_temperature(&frames, &unit(), &params(NoiseCorrection::Adaptive));
        let f = c.noise.unwrap();
        assert_eq!(f.model, NoiseCorrection::Cubic { lags: 3 }, "{f:?}");
        assert!(f.a_px2 > ADAPTIVE_SNR * f.n_px2, "{f:?}");
        let t = mean_t(&c) / (0.5 * d2);
        assert!((t - 1.0).abs() < 0.015, "fast: {t}");
        // Slow motion seen through as much noise (a / N ≈ 1.1): the two-lag fit, as stable
        // as the floor allows.
        let (frames, d2, _) = clip(900, 80, 0.02, 0.0, 3, gaussian(0.03));
        let c = clip_temperature(&frames, &unit(), &params(NoiseCorrection::Adaptive));
        let f = c.noise.unwrap();
        assert_eq!(f.model, NoiseCorrection::Ballistic { lags: 2 }, "{f:?}");
        assert!(f.a_px2 < ADAPTIVE_SNR * f.n_px2, "{f:?}");
        let t = mean_t(&c) / (0.5 * d2);
        assert!((t - 1.0).abs() < 0.03, "slow: {t}");
    }

    #[test]
    fn the_kurtosis_correction_recovers_that_of_the_motion() {
        // Every sphere at 0.1 px per frame in a random direction: K = 1 exactly. The noise
        // (<|η|²> = 4 s² = 9 % of <|Δ|²>) raises the raw K by about 2N/<|Δ|²> = 0.18 minus
        // the square of the T bias.
        let speed = |rng: &mut ChaCha8Rng| {
            let a = rng.random::<f64>() * std::f64::consts::TAU;
            [0.1 * a.cos(), 0.1 * a.sin()]
        };
        let (frames, d2, d4) = clip(400, 60, 0.015, 0.0, 3, speed);
        let k_true = d4 / (d2 * d2);
        assert!((k_true - 1.0).abs() < 1e-9);
        let k_of = |c: &ClipTemperature| {
            let k: Vec<f64> = c
                .frames
                .iter()
                .filter_map(|f| f.moments?.kurtosis)
                .collect();
            k.iter().sum::<f64>() / k.len() as f64
        };
        let raw = k_of(&clip_temperature(
            &frames,
            &unit(),
            &params(NoiseCorrection::None),
        ));
        let cor = k_of(&clip_temperature(
            &frames,
            &unit(),
            &params(NoiseCorrection::Ballistic { lags: 2 }),
        ));
        assert!(raw - k_true > 0.1, "raw K {raw}");
        assert!((cor - k_true).abs() < 0.02, "corrected K {cor}");
        // Gaussian velocities: K = 2 for a 2D Gaussian, with or without noise once corrected.
        let (frames, d2, d4) = clip(400, 60, 0.015, 0.0, 4, gaussian(0.07));
        let k_true = d4 / (d2 * d2);
        let cor = k_of(&clip_temperature(
            &frames,
            &unit(),
            &params(NoiseCorrection::Ballistic { lags: 2 }),
        ));
        assert!(
            (cor - k_true).abs() < 0.05,
            "corrected K {cor} against {k_true}"
        );
    }

    #[test]
    fn degenerate_clips_give_no_nan_and_no_panic() {
        let p = params(NoiseCorrection::Cubic { lags: 3 });
        assert_eq!(
            clip_temperature(&[], &unit(), &p),
            ClipTemperature::default()
        );
        let one = vec![vec![[1.0, 1.0]]];
        assert!(clip_temperature(&one, &unit(), &p).frames.is_empty());
        // Two frames: no lag 2 or 3, so no floor; the one interval is uncorrected.
        let two = vec![vec![[1.0, 1.0]], vec![[1.5, 1.0]]];
        let c = clip_temperature(&two, &unit(), &p);
        assert!(c.noise.is_none());
        assert_eq!(c.frames.len(), 1);
        assert!((c.frames[0].moments.unwrap().temperature - 0.125).abs() < 1e-12);
        // Frames with nothing in them, or nothing within the search range.
        let empty = vec![vec![], vec![[1.0, 1.0]], vec![[50.0, 50.0]], vec![]];
        let c = clip_temperature(&empty, &unit(), &p);
        assert_eq!(c.frames.len(), 3);
        assert!(c.frames.iter().all(|f| f.moments.is_none() && f.links == 0));
        assert!(c.noise.is_none());
        // Spheres at rest seen through noise: the floor is all there is, and the corrected
        // T of some frames is not positive; those are clamped to 0, never NaN.
        let (frames, _, _) = clip(50, 10, 0.02, 0.0, 5, |_| [0.0, 0.0]);
        for noise in [
            NoiseCorrection::Ballistic { lags: 2 },
            NoiseCorrection::Cubic { lags: 3 },
        ] {
            let c = clip_temperature(&frames, &unit(), &params(noise));
            assert!(c.frames.iter().any(|f| f.clamped));
            for f in &c.frames {
                let m = f.moments.unwrap();
                assert!(m.temperature.is_finite() && m.temperature >= 0.0, "{f:?}");
                assert!(m.kurtosis.is_none_or(f64::is_finite));
                assert_eq!(f.clamped, m.temperature == 0.0);
            }
        }
    }

    #[test]
    fn centroids_that_jump_are_left_out() {
        // 0.02 px rms per axis per frame, and at every frame one centroid in 100 displaced
        // by 0.3 px for three frames (a blob taken for its overlapping neighbour while they
        // overlap). A blip of one frame is white noise, which the floor takes off; a shift
        // that lasts adds 2 J² to the lag-1 MSD and 4 J² to the lag-2 one, which the fit
        // partly reads as motion: T about 1.8 times too high with the floor taken off. The
        // shifts' second differences are 0.3 px against 0.05 px of noise and motion.
        let (mut frames, d2, _) = clip(400, 60, 0.01, 0.0, 6, gaussian(0.02));
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        for k in 0..frames.len() {
            for i in 0..frames[k].len() {
                if rng.random::<f64>() < 0.01 {
                    for f in frames.iter_mut().skip(k).take(3) {
                        f[i][0] += 0.3;
                    }
                }
            }
        }
        let truth = 0.5 * d2;
        let kept = TemperatureParams {
            jump_sd: None,
            ..TemperatureParams::default()
        };
        let with = mean_t(&clip_temperature(&frames, &unit(), &kept));
        assert!(with / truth > 1.3, "jumps kept: {}", with / truth);
        let t = mean_t(&clip_temperature(
            &frames,
            &unit(),
            &TemperatureParams::default(),
        ));
        assert!(
            (t / truth - 1.0).abs() < 0.03,
            "jumps left out: {}",
            t / truth
        );
    }

    #[test]
    fn features_closer_than_the_exclusion_are_left_out() {
        let pts = [[0.0, 0.0], [3.0, 0.0], [20.0, 0.0], [20.0, 9.0]];
        assert_eq!(isolated(&pts, 5.0), vec![false, false, true, true]);
        assert_eq!(isolated(&pts, 10.0), vec![false, false, false, false]);
        assert_eq!(isolated(&pts, 0.0), vec![true; 4]);
        assert_eq!(isolated(&[[f64::NAN, 0.0], [1.0, 1.0]], 5.0), vec![true; 2]);
    }
}
