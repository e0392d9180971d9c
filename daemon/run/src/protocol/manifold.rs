//! The universal Tz(T) of Fig. 4b: relaxations from several Gamma_0, above Gamma_s (cooling)
//! and below it (heating), plotted as z = Tz/Tz_s against x = T/T_s, fall onto one curve once
//! the kinetic transient is over.
//!
//! # Method
//!
//! "After the transient" is `transient.skip` seconds after the quench, a few lifetimes of the
//! fast (kinetic) mode; the protocol file states it. The points of every curve after it are
//! binned in ln x (`transient.bins` equal bins over the range all curves cover); in each bin
//! the universal curve is the straight line in ln x fitted to the points of every curve
//! there (each curve weighted once), and a curve's deviation is the mean residual of its
//! points about that line. The spread is the rms of (curve's z - universal z) over every
//! (curve, bin) pair of bins that two curves or more share, and is compared with the same
//! number from every point after the quench, transient included, and with the spread the
//! curves' own standard errors alone would give.
//!
//! In the linear regime of the kinetic model the curves end on the slow eigenvector of the
//! linearisation, z - 1 = k (x - 1) with k = (lambda_1 + a)/(b r); the tests hold the
//! universal curve to that slope.

use super::family::{FamilyCurve, FamilyData, FamilyProtocol, TransientCriteria};
use crate::analysis::AveragedCurve;
use crate::series::SteadyValue;
use serde::Serialize;

/// The universal curve and the curves' spread about it.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Manifold {
    /// x = T/T_s at the bin centres (geometric) that two curves or more share.
    pub x: Vec<f64>,
    /// The universal z = Tz/Tz_s there.
    pub z: Vec<f64>,
    /// rms of z about the universal curve after the transient.
    pub spread_after: f64,
    /// The same from every point after the quench, transient included.
    pub spread_all: f64,
    /// The rms standard error of the per-curve bin means: the spread noise alone would give.
    pub noise: f64,
    /// (curve, bin) pairs in `spread_after`.
    pub pairs: usize,
    /// Per curve, in the order given: its rms about the universal curve after the transient.
    pub per_curve: Vec<f64>,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ManifoldError {
    #[error("no two curves share a range of T after the transient")]
    NoOverlap,
}

/// One curve's points in one bin: their count, sums of u = ln x, u^2, z, u z, and the
/// mean squared standard error of z.
#[derive(Debug, Clone, Copy, Default)]
struct Cell {
    n: usize,
    su: f64,
    suu: f64,
    sz: f64,
    suz: f64,
    se2: f64,
}

impl Cell {
    fn add(&mut self, o: &Cell) {
        self.n += o.n;
        self.su += o.su;
        self.suu += o.suu;
        self.sz += o.sz;
        self.suz += o.suz;
        self.se2 += o.se2;
    }
}

struct Binned {
    /// Per curve, per bin.
    cells: Vec<Vec<Cell>>,
    centres: Vec<f64>,
}

fn bin(
    curves: &[(&AveragedCurve, &AveragedCurve)],
    t_s: f64,
    tz_s: f64,
    from: f64,
    bins: usize,
) -> Option<Binned> {
    let points: Vec<Vec<(f64, f64, f64)>> = curves
        .iter()
        .map(|(t, tz)| {
            t.t.iter()
                .enumerate()
                .filter(|&(_, &ti)| ti >= from)
                .filter_map(|(i, &ti)| {
                    let z = tz.at(ti)?;
                    let j = tz.t.partition_point(|&x| x < ti).min(tz.t.len() - 1);
                    let x = t.mean[i] / t_s;
                    (x > 0.0).then_some((x.ln(), z / tz_s, tz.stderr[j] / tz_s))
                })
                .collect()
        })
        .collect();
    let all = points.iter().flatten().map(|p| p.0);
    let (lo, hi) = all.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if hi.is_nan() || lo.is_nan() || hi <= lo {
        return None;
    }
    let width = (hi - lo) / bins as f64;
    let centres: Vec<f64> = (0..bins).map(|k| lo + (k as f64 + 0.5) * width).collect();
    let cells = points
        .iter()
        .map(|pts| {
            let mut cells = vec![Cell::default(); bins];
            for &(lx, z, e) in pts {
                let k = (((lx - lo) / width) as usize).min(bins - 1);
                let u = lx - centres[k];
                let c = &mut cells[k];
                c.n += 1;
                c.su += u;
                c.suu += u * u;
                c.sz += z;
                c.suz += u * z;
                c.se2 += e * e;
            }
            cells
        })
        .collect();
    Some(Binned {
        cells,
        centres: centres.into_iter().map(f64::exp).collect(),
    })
}

/// (rms spread, rms noise, pairs, universal curve, per-curve rms) of binned curves.
type Spread = (f64, f64, usize, Vec<(f64, f64)>, Vec<f64>);

/// In every bin two curves or more share, the universal curve is the straight line in u
/// fitted to the pooled points (so that curves whose points sit at different places within
/// the bin are not told apart by the slope alone), weighted so that every curve counts
/// once; a curve's deviation is the mean of its points' residuals about that line.
fn spread(b: &Binned) -> Spread {
    let (mut ss, mut se, mut n) = (0.0, 0.0, 0usize);
    let mut universal = Vec::new();
    let mut per: Vec<(f64, usize)> = vec![(0.0, 0); b.cells.len()];
    for k in 0..b.centres.len() {
        let present: Vec<(usize, Cell)> = b
            .cells
            .iter()
            .enumerate()
            .filter(|(_, cells)| cells[k].n > 0)
            .map(|(c, cells)| (c, cells[k]))
            .collect();
        if present.len() < 2 {
            continue;
        }
        // Each curve's sums scaled to unit weight.
        let mut pooled = Cell::default();
        for (_, c) in &present {
            let w = 1.0 / c.n as f64;
            pooled.add(&Cell {
                n: 1,
                su: c.su * w,
                suu: c.suu * w,
                sz: c.sz * w,
                suz: c.suz * w,
                se2: 0.0,
            });
        }
        let m = pooled.n as f64;
        let (mu, mz) = (pooled.su / m, pooled.sz / m);
        let var_u = pooled.suu / m - mu * mu;
        let slope = if var_u > 1e-12 * (1.0 + mu * mu) {
            (pooled.suz / m - mu * mz) / var_u
        } else {
            0.0
        };
        let at_centre = mz - slope * mu;
        universal.push((b.centres[k], at_centre));
        for &(c, cell) in &present {
            let nf = cell.n as f64;
            let dev = cell.sz / nf - (at_centre + slope * cell.su / nf);
            ss += dev * dev;
            // Frames within a bin are correlated: their errors are not divided down.
            se += cell.se2 / nf;
            n += 1;
            per[c].0 += dev * dev;
            per[c].1 += 1;
        }
    }
    let rms = |s: f64, n: usize| {
        if n > 0 {
            (s / n as f64).sqrt()
        } else {
            f64::NAN
        }
    };
    (
        rms(ss, n),
        rms(se, n),
        n,
        universal,
        per.iter().map(|&(s, n)| rms(s, n)).collect(),
    )
}

/// The universal curve of `curves` ((T, Tz) against t from the quench) and their spread
/// about it, with `t_s` and `tz_s` the steady values at Gamma_s.
pub fn manifold(
    curves: &[(&AveragedCurve, &AveragedCurve)],
    t_s: f64,
    tz_s: f64,
    criteria: &TransientCriteria,
) -> Result<Manifold, ManifoldError> {
    let bins = criteria.bins.max(2) as usize;
    let after = bin(curves, t_s, tz_s, criteria.skip, bins).ok_or(ManifoldError::NoOverlap)?;
    let (spread_after, noise, pairs, universal, per_curve) = spread(&after);
    if pairs == 0 {
        return Err(ManifoldError::NoOverlap);
    }
    let spread_all = bin(curves, t_s, tz_s, 0.0, bins)
        .map(|b| spread(&b).0)
        .unwrap_or(f64::NAN);
    Ok(Manifold {
        x: universal.iter().map(|p| p.0).collect(),
        z: universal.iter().map(|p| p.1).collect(),
        spread_after,
        spread_all,
        noise,
        pairs,
        per_curve,
    })
}

/// `results.json` of a manifold run.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct ManifoldResults {
    /// Always "manifold".
    pub kind: String,
    pub run_id: String,
    pub mcap: String,
    pub protocol: String,
    pub scene: String,
    pub software_version: String,
    pub frequency: f64,
    pub gamma_s: f64,
    pub realizations: u32,
    pub criteria: TransientCriteria,
    pub steady_s: SteadyValue,
    pub manifold: Manifold,
    pub curves: Vec<FamilyCurve>,
}

#[derive(Debug, thiserror::Error)]
pub enum ManifoldRunError {
    #[error("the frames carry no Tz: a manifold needs the vertical temperature")]
    NoTz,
    #[error(transparent)]
    Manifold(#[from] ManifoldError),
}

impl ManifoldResults {
    pub fn of(
        p: &FamilyProtocol,
        scene: &str,
        data: FamilyData,
    ) -> Result<ManifoldResults, ManifoldRunError> {
        let tz_s = data.steady_s.tz.ok_or(ManifoldRunError::NoTz)?;
        let mut pairs = Vec::new();
        for c in &data.curves {
            match (c.curves.get("T"), c.curves.get("Tz")) {
                (Some(t), Some(tz)) => pairs.push((t, tz)),
                _ => return Err(ManifoldRunError::NoTz),
            }
        }
        let manifold = manifold(&pairs, data.steady_s.temperature, tz_s, &p.transient)?;
        Ok(ManifoldResults {
            kind: "manifold".into(),
            run_id: String::new(),
            mcap: String::new(),
            protocol: p.name.clone(),
            scene: scene.to_string(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
            frequency: p.frequency.value(),
            gamma_s: p.gamma_s.value(),
            realizations: p.realizations,
            criteria: p.transient,
            steady_s: data.steady_s,
            manifold,
            curves: data.curves,
        })
    }

    pub fn table(&self) -> String {
        let m = &self.manifold;
        let mut s = format!(
            "Tz(T) manifold: protocol {}, scene {}, {} realizations per curve, Gamma_s = {}\n  \
             Gamma_0   T_0/T_s   rms about the universal curve after {} s\n",
            self.protocol, self.scene, self.realizations, self.gamma_s, self.criteria.skip
        );
        for (c, r) in self.curves.iter().zip(&m.per_curve) {
            s.push_str(&format!(
                "  {:>7.2}  {:>8.3}  {:>10.4}\n",
                c.gamma_0,
                c.t_0 / self.steady_s.temperature,
                r
            ));
        }
        s.push_str(&format!(
            "  spread of Tz/Tz_s: {:.4} after the transient ({} curve-bins), {:.4} with it; \
             noise alone {:.4}\n",
            m.spread_after, m.pairs, m.spread_all, m.noise
        ));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(t: &[f64], f: impl Fn(f64) -> f64) -> AveragedCurve {
        AveragedCurve {
            t: t.to_vec(),
            mean: t.iter().map(|&x| f(x)).collect(),
            stderr: vec![0.0; t.len()],
            count: vec![1; t.len()],
        }
    }

    #[test]
    fn curves_slaved_to_one_function_have_no_spread_after_the_transient() {
        // x relaxes exponentially from different starts; z = g(x) plus a fast transient.
        let t: Vec<f64> = (0..2000).map(|k| k as f64 * 1e-3).collect();
        let g = |x: f64| x.powf(0.8);
        let mut pairs = Vec::new();
        for &(x0, kick) in &[(5.0, 0.8), (2.0, -0.3), (0.3, 0.5), (0.6, -0.2)] {
            let x = move |s: f64| 1.0 + (x0 - 1.0) * (-2.0 * s).exp();
            let tc = curve(&t, x);
            let zc = curve(&t, move |s| g(x(s)) + kick * (-60.0 * s).exp());
            pairs.push((tc, zc));
        }
        let refs: Vec<(&AveragedCurve, &AveragedCurve)> =
            pairs.iter().map(|(a, b)| (a, b)).collect();
        let crit = TransientCriteria {
            skip: 0.25,
            bins: 30,
        };
        let m = manifold(&refs, 1.0, 1.0, &crit).unwrap();
        // Within a bin of width ~0.06 in ln x, two curves' point sets differ by at most a
        // fraction of the bin: the spread is the bin's slope error, well below the kick.
        assert!(m.spread_after < 5e-3, "{m:?}");
        assert!(m.spread_all > 5.0 * m.spread_after, "{m:?}");
        for (x, z) in m.x.iter().zip(&m.z) {
            assert!((z - g(*x)).abs() < 0.02, "x {x}: z {z} vs {}", g(*x));
        }
    }
}
