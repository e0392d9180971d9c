//! The step-down collapse of Fig. 4a: relaxations from several Gamma_0 to one Gamma_s fall
//! onto one master curve once each is shifted in time by t_Gamma.
//!
//! # Method
//!
//! Every curve is read as u(t) = ln(T(t)/T_s - 1), from `collapse.skip` seconds after its
//! quench (the kinetic transient is left out: no shift collapses it) for as long as
//! T/T_s - 1 stays above both `collapse.floor` and `collapse.noise_z` standard errors (of the
//! curve and of T_s together); a curve's first fall below that ends it, so a noisy tail
//! never re-enters the fit. The curve from the highest Gamma_0 is the master: it passes
//! through every temperature the others start from. Each other curve i gets the shift
//! t_Gamma,i that minimises the mean of (u_i(t) - u_master(t + t_Gamma,i))^2 over its
//! points that the master covers after the shift, found by a scan on the frame grid and a
//! golden-section refinement. The collapse quality is the rms of those differences after
//! the shift, against the rms with no shift.
//!
//! In the linear regime of the kinetic model every curve is c_i e^{lambda_1 s} once the fast
//! mode has died out, so the shifts are exactly ln(c_master/c_i)/(|lambda_1| ds/dt); the tests
//! hold the fit to that.

use super::family::{CollapseCriteria, FamilyCurve, FamilyData, FamilyProtocol};
use crate::analysis::AveragedCurve;
use crate::series::SteadyValue;
use serde::Serialize;

/// The shift of one curve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, serde::Deserialize)]
pub struct CurveShift {
    pub gamma_0: f64,
    /// Seconds added to the curve's time to put it on the master.
    pub t_gamma: f64,
    /// Points fitted.
    pub points: usize,
    /// rms of ln(T/T_s - 1) about the master with no shift, and after it.
    pub rms_before: f64,
    pub rms_after: f64,
}

/// The whole collapse.
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct Collapse {
    pub reference_gamma_0: f64,
    /// In the order of the curves given, the master's own (t_gamma = 0) included.
    pub shifts: Vec<CurveShift>,
    /// Pooled over every point of every curve but the master.
    pub rms_before: f64,
    pub rms_after: f64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum CollapseError {
    #[error("fewer than two curves to collapse")]
    TooFew,
    #[error("the curve from Gamma_0 = {0} has fewer than 3 points above the noise after the skip")]
    NoPoints(f64),
    #[error("the curve from Gamma_0 = {0} never overlaps the master curve in temperature")]
    NoOverlap(f64),
}

/// The fitted part of a curve: (t, u = ln(T/T_s - 1)).
fn fitted(curve: &AveragedCurve, t_s: f64, t_s_err: f64, c: &CollapseCriteria) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for i in 0..curve.t.len() {
        if curve.t[i] < c.skip {
            continue;
        }
        let y = curve.mean[i] / t_s - 1.0;
        let err = (curve.stderr[i].powi(2) + t_s_err.powi(2)).sqrt() / t_s;
        if y <= c.floor || y <= c.noise_z * err {
            break;
        }
        out.push((curve.t[i], y.ln()));
    }
    out
}

/// u of the master at `t`, linear between its points; `None` outside.
fn master_at(master: &[(f64, f64)], t: f64) -> Option<f64> {
    let n = master.len();
    if n < 2 || t < master[0].0 || t > master[n - 1].0 {
        return None;
    }
    let j = master.partition_point(|p| p.0 <= t).clamp(1, n - 1);
    let (a, b) = (master[j - 1], master[j]);
    let w = if b.0 > a.0 {
        (t - a.0) / (b.0 - a.0)
    } else {
        0.0
    };
    Some(a.1 + w * (b.1 - a.1))
}

/// (sum of squares, points) of `curve` against the master shifted by `tau`.
fn misfit(master: &[(f64, f64)], curve: &[(f64, f64)], tau: f64) -> (f64, usize) {
    let mut ss = 0.0;
    let mut n = 0;
    for &(t, u) in curve {
        if let Some(m) = master_at(master, t + tau) {
            ss += (u - m).powi(2);
            n += 1;
        }
    }
    (ss, n)
}

/// The mean square misfit, infinite where fewer than `min_points` overlap.
fn objective(master: &[(f64, f64)], curve: &[(f64, f64)], tau: f64, min_points: usize) -> f64 {
    let (ss, n) = misfit(master, curve, tau);
    if n < min_points.max(1) {
        f64::INFINITY
    } else {
        ss / n as f64
    }
}

/// Collapses `curves` (T against t from the quench, with their Gamma_0) onto the one from the
/// highest Gamma_0. `t_s` and `t_s_err`: the steady T at Gamma_s and its standard error.
pub fn collapse(
    curves: &[(f64, &AveragedCurve)],
    t_s: f64,
    t_s_err: f64,
    criteria: &CollapseCriteria,
) -> Result<Collapse, CollapseError> {
    if curves.len() < 2 {
        return Err(CollapseError::TooFew);
    }
    let reference = curves
        .iter()
        .enumerate()
        .max_by(|a, b| a.1.0.total_cmp(&b.1.0))
        .map(|(i, _)| i)
        .expect("two curves at least");
    let parts: Vec<Vec<(f64, f64)>> = curves
        .iter()
        .map(|(_, c)| fitted(c, t_s, t_s_err, criteria))
        .collect();
    for (k, p) in parts.iter().enumerate() {
        if p.len() < 3 {
            return Err(CollapseError::NoPoints(curves[k].0));
        }
    }
    let master = &parts[reference];
    let span = master[master.len() - 1].0 - master[0].0;
    let dt = (master[1].0 - master[0].0).max(1e-12);
    let mut shifts = Vec::with_capacity(curves.len());
    let (mut ss_before, mut n_before, mut ss_after, mut n_after) = (0.0, 0usize, 0.0, 0usize);
    for (k, part) in parts.iter().enumerate() {
        let gamma_0 = curves[k].0;
        if k == reference {
            shifts.push(CurveShift {
                gamma_0,
                t_gamma: 0.0,
                points: part.len(),
                rms_before: 0.0,
                rms_after: 0.0,
            });
            continue;
        }
        // A shift counts only where a quarter of the curve (3 points at least) lies on the
        // master: a shift that slides the curve off the master's end must not win by
        // fitting a few points.
        let min_points = (part.len() / 4).max(3);
        let steps = (2.0 * span / dt).ceil() as i64;
        let (mut best, mut best_tau) = (f64::INFINITY, 0.0);
        for s in -steps / 2..=steps {
            let tau = s as f64 * dt;
            let f = objective(master, part, tau, min_points);
            if f < best {
                best = f;
                best_tau = tau;
            }
        }
        if !best.is_finite() {
            return Err(CollapseError::NoOverlap(gamma_0));
        }
        // Golden section within one grid step either side.
        let (mut a, mut b) = (best_tau - dt, best_tau + dt);
        let g = (5f64.sqrt() - 1.0) / 2.0;
        for _ in 0..40 {
            let (x1, x2) = (b - g * (b - a), a + g * (b - a));
            if objective(master, part, x1, min_points) <= objective(master, part, x2, min_points) {
                b = x2;
            } else {
                a = x1;
            }
        }
        let mid = 0.5 * (a + b);
        let tau = if objective(master, part, mid, min_points) <= best {
            mid
        } else {
            best_tau
        };
        let (ssa, na) = misfit(master, part, tau);
        let (ssb, nb) = misfit(master, part, 0.0);
        ss_after += ssa;
        n_after += na;
        ss_before += ssb;
        n_before += nb;
        shifts.push(CurveShift {
            gamma_0,
            t_gamma: tau,
            points: na,
            rms_before: if nb > 0 {
                (ssb / nb as f64).sqrt()
            } else {
                f64::NAN
            },
            rms_after: (ssa / na.max(1) as f64).sqrt(),
        });
    }
    Ok(Collapse {
        reference_gamma_0: curves[reference].0,
        shifts,
        rms_before: if n_before > 0 {
            (ss_before / n_before as f64).sqrt()
        } else {
            f64::NAN
        },
        rms_after: (ss_after / n_after.max(1) as f64).sqrt(),
    })
}

/// `results.json` of a step-down run.
#[derive(Debug, Clone, Serialize, serde::Deserialize)]
pub struct StepDownResults {
    /// Always "step-down".
    pub kind: String,
    pub run_id: String,
    pub mcap: String,
    pub protocol: String,
    pub scene: String,
    pub software_version: String,
    pub frequency: f64,
    pub gamma_s: f64,
    pub realizations: u32,
    pub criteria: CollapseCriteria,
    pub steady_s: SteadyValue,
    pub collapse: Collapse,
    pub curves: Vec<FamilyCurve>,
}

impl StepDownResults {
    pub fn of(
        p: &FamilyProtocol,
        scene: &str,
        data: FamilyData,
    ) -> Result<StepDownResults, CollapseError> {
        let t_curves: Vec<(f64, &AveragedCurve)> = data
            .curves
            .iter()
            .filter_map(|c| c.curves.get("T").map(|t| (c.gamma_0, t)))
            .collect();
        let collapse = collapse(
            &t_curves,
            data.steady_s.temperature,
            data.steady_s.temperature_err,
            &p.collapse,
        )?;
        Ok(StepDownResults {
            kind: "step-down".into(),
            run_id: String::new(),
            mcap: String::new(),
            protocol: p.name.clone(),
            scene: scene.to_string(),
            software_version: env!("CARGO_PKG_VERSION").to_string(),
            frequency: p.frequency.value(),
            gamma_s: p.gamma_s.value(),
            realizations: p.realizations,
            criteria: p.collapse,
            steady_s: data.steady_s,
            collapse,
            curves: data.curves,
        })
    }

    pub fn table(&self) -> String {
        let mut s = format!(
            "Step-down collapse: protocol {}, scene {}, {} realizations per curve, Gamma_s = {}, \
             T_s = {:.4e} J\n  Gamma_0   t_Gamma (s)  t_Gamma*nu   points   rms before   rms after\n",
            self.protocol, self.scene, self.realizations, self.gamma_s, self.steady_s.temperature
        );
        for c in &self.collapse.shifts {
            s.push_str(&format!(
                "  {:>7.2}  {:>11.5}  {:>10.1}  {:>7}  {:>11.4}  {:>10.4}\n",
                c.gamma_0,
                c.t_gamma,
                c.t_gamma * self.frequency,
                c.points,
                c.rms_before,
                c.rms_after
            ));
        }
        s.push_str(&format!(
            "  all: rms of ln(T/T_s - 1) about the master {:.4} before the shifts, {:.4} after\n",
            self.collapse.rms_before, self.collapse.rms_after
        ));
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn two_mode(t: &[f64], c1: f64, c2: f64, l1: f64, l2: f64) -> AveragedCurve {
        AveragedCurve {
            t: t.to_vec(),
            mean: t
                .iter()
                .map(|&x| 1.0 + c1 * (-l1 * x).exp() + c2 * (-l2 * x).exp())
                .collect(),
            stderr: vec![0.0; t.len()],
            count: vec![1; t.len()],
        }
    }

    #[test]
    fn pure_exponentials_collapse_with_the_log_ratio_shift() {
        let t: Vec<f64> = (0..3000).map(|k| k as f64 * 1e-3).collect();
        let (l1, l2) = (2.0, 50.0);
        // Amplitudes of the slow mode 10, 3 and 0.5; a fast mode proportional to it.
        let a = two_mode(&t, 10.0, 5.0, l1, l2);
        let b = two_mode(&t, 3.0, 1.5, l1, l2);
        let c = two_mode(&t, 0.5, 0.25, l1, l2);
        let crit = CollapseCriteria {
            skip: 0.2,
            floor: 1e-3,
            noise_z: 3.0,
        };
        let r = collapse(&[(12.5, &a), (9.5, &b), (6.5, &c)], 1.0, 0.0, &crit).unwrap();
        assert_eq!(r.reference_gamma_0, 12.5);
        let want_b = (10.0f64 / 3.0).ln() / l1;
        let want_c = (10.0f64 / 0.5).ln() / l1;
        assert!((r.shifts[1].t_gamma - want_b).abs() < 1e-4, "{r:?}");
        assert!((r.shifts[2].t_gamma - want_c).abs() < 1e-4, "{r:?}");
        assert!(r.rms_after < 1e-4 && r.rms_before > 0.5, "{r:?}");
    }

    #[test]
    fn curves_that_never_meet_are_refused() {
        let t: Vec<f64> = (0..100).map(|k| k as f64 * 1e-3).collect();
        let flat = two_mode(&t, 0.0, 0.0, 1.0, 1.0);
        let a = two_mode(&t, 1.0, 0.0, 1.0, 1.0);
        let crit = CollapseCriteria::default();
        assert_eq!(
            collapse(&[(12.5, &a), (9.5, &flat)], 1.0, 0.0, &crit),
            Err(CollapseError::NoPoints(9.5))
        );
        assert_eq!(
            collapse(&[(12.5, &a)], 1.0, 0.0, &crit),
            Err(CollapseError::TooFew)
        );
    }
}
