//! [`KineticEngine`]: the model's state carried through a piecewise-linear drive.

use serde::{Deserialize, Serialize};

use super::KineticError;
use super::model::LogSystem;
use super::params::KineticParams;
use crate::ode::{Method, Segment, Solver, SolverStats, Tolerances};

/// How the engine integrates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SolverConfig {
    /// The integrator; RODAS4P2 by default, since the model is stiff (see [`crate::ode`]).
    pub method: Method,
    /// Local error tolerance per step on `ln T` and `ln T_z`, i.e. relative to the
    /// temperatures themselves, at every magnitude (no absolute floor is needed). Sampled
    /// curves then stay within a few `rtol` of a converged run (`BENCHMARKS.md`): 1e-7 is the
    /// loosest setting that keeps them within 1e-6 in all benchmarked cases, and the default
    /// 1e-8 buys a 20× margin for under twice the steps (about 100 µs per Kovacs protocol).
    pub rtol: f64,
    /// Guard on step attempts per [`KineticEngine::advance`] call.
    pub max_steps: u64,
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            method: Method::Rosenbrock,
            rtol: 1e-8,
            max_steps: 1_000_000,
        }
    }
}

impl SolverConfig {
    /// Checks the settings, naming the first one out of range.
    pub fn validate(&self) -> Result<(), KineticError> {
        // Below ~1e-14 the error estimate drowns in round-off and the step size collapses.
        if !(self.rtol >= 1e-14 && self.rtol <= 0.1) {
            return Err(KineticError::InvalidSolver {
                field: "rtol",
                value: self.rtol,
                reason: "must be in [1e-14, 0.1]",
            });
        }
        if self.max_steps == 0 {
            return Err(KineticError::InvalidSolver {
                field: "max_steps",
                value: 0.0,
                reason: "must be at least 1",
            });
        }
        Ok(())
    }
}

/// The two temperatures and the time, advanced on demand through segments of constant or
/// linearly ramped wall velocity.
///
/// Internally the state is `(ln(T/T_ref), ln(T_z/T_ref))` with `T_ref` the temperature given to
/// [`KineticEngine::new`] (see the `model` module for why); the tolerance is therefore relative
/// at every magnitude, and `T`, `T_z` stay positive and finite, down to a stopped shaker's
/// indefinite cooling.
#[derive(Debug, Clone)]
pub struct KineticEngine {
    params: KineticParams,
    config: SolverConfig,
    t: f64,
    u: [f64; 2],
    t_ref: f64,
    step_hint: Option<f64>,
    stats: SolverStats,
}

fn positive(what: &'static str, value: f64) -> Result<f64, KineticError> {
    if value.is_finite() && value > 0.0 {
        Ok(value)
    } else {
        Err(KineticError::InvalidInput {
            what,
            value,
            reason: "must be finite and positive",
        })
    }
}

fn wall_velocity(what: &'static str, value: f64) -> Result<f64, KineticError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(KineticError::InvalidInput {
            what,
            value,
            reason: "a wall velocity must be finite and non-negative",
        })
    }
}

impl KineticEngine {
    /// An engine at time `t0` (s) with horizontal and vertical temperatures `temperature` and
    /// `tz` (J, both positive: at exactly zero the model's `√T` leaves the gas frozen).
    pub fn new(
        params: KineticParams,
        solver: SolverConfig,
        t0: f64,
        temperature: f64,
        tz: f64,
    ) -> Result<Self, KineticError> {
        params.validate()?;
        solver.validate()?;
        if !t0.is_finite() {
            return Err(KineticError::InvalidInput {
                what: "t0",
                value: t0,
                reason: "must be finite",
            });
        }
        let t_ref = positive("temperature", temperature)?;
        positive("tz", tz)?;
        Ok(Self {
            params,
            config: solver,
            t: t0,
            u: [0.0, (tz / t_ref).ln()],
            t_ref,
            step_hint: None,
            stats: SolverStats::default(),
        })
    }

    /// Current time, s.
    pub fn time(&self) -> f64 {
        self.t
    }

    /// Current horizontal temperature `T`, J.
    pub fn temperature(&self) -> f64 {
        self.t_ref * self.u[0].exp()
    }

    /// Current vertical temperature `T_z`, J.
    pub fn tz(&self) -> f64 {
        self.t_ref * self.u[1].exp()
    }

    /// The parameters the engine runs with.
    pub fn params(&self) -> &KineticParams {
        &self.params
    }

    /// Solver work since construction.
    pub fn stats(&self) -> SolverStats {
        self.stats
    }

    /// Integrates to `t_end` with the wall velocity going linearly from `v0_start` (now) to
    /// `v0_end` (at `t_end`), calling `out(t, T, T_z)` at each of `samples` (sorted, inside
    /// `(time(), t_end]`).
    ///
    /// On error the state is left where it was (samples already delivered stay delivered).
    pub fn advance(
        &mut self,
        t_end: f64,
        v0_start: f64,
        v0_end: f64,
        samples: &[f64],
        out: &mut dyn FnMut(f64, f64, f64),
    ) -> Result<(), KineticError> {
        let v0_start = wall_velocity("v0_start", v0_start)?;
        let v0_end = wall_velocity("v0_end", v0_end)?;
        if !(t_end.is_finite() && t_end >= self.t) {
            return Err(KineticError::InvalidInput {
                what: "t_end",
                value: t_end,
                reason: "must be finite and not before the engine's time",
            });
        }
        if t_end == self.t {
            return match samples.first() {
                None => Ok(()),
                Some(&s) => Err(crate::ode::OdeError::InvalidSamples { sample: s }.into()),
            };
        }
        let system = LogSystem::new(
            &self.params,
            self.t_ref,
            (self.t, v0_start),
            (t_end, v0_end),
        );
        let solver = Solver {
            method: self.config.method,
            tolerances: Tolerances {
                rtol: 0.0,
                atol: [self.config.rtol; 2],
            },
            max_steps: self.config.max_steps,
            max_step: None,
        };
        let segment = Segment {
            t0: self.t,
            y0: self.u,
            t_end,
            step_hint: self.step_hint,
        };
        let t_ref = self.t_ref;
        let outcome = solver.integrate(&system, &segment, samples, &mut |t, u| {
            out(t, t_ref * u[0].exp(), t_ref * u[1].exp());
        })?;
        self.t = t_end;
        self.u = outcome.y;
        self.step_hint = Some(outcome.step_hint);
        self.stats += outcome.stats;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kinetic::LinearTheory;

    const FREQ: f64 = 643.217;

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    fn config(method: Method, rtol: f64) -> SolverConfig {
        SolverConfig {
            method,
            rtol,
            max_steps: 2_000_000,
        }
    }

    /// The minimum of equally spaced samples, refined by the parabola through the lowest
    /// sample and its neighbours.
    fn minimum(points: &[(f64, f64)]) -> (f64, f64) {
        let i = (1..points.len() - 1)
            .min_by(|&i, &j| points[i].1.total_cmp(&points[j].1))
            .unwrap();
        let ((x0, y0), (x1, y1), (_, y2)) = (points[i - 1], points[i], points[i + 1]);
        let curv = y0 - 2.0 * y1 + y2;
        (
            x1 + (x1 - x0) * (y0 - y2) / (2.0 * curv),
            y1 - (y0 - y2).powi(2) / (8.0 * curv),
        )
    }

    /// Starts at `(T, T_z) = (T_s, z0 · T_s)` for the drive `gamma` and returns the minimum of
    /// `H(s) = T/T_s − 1` over `s ∈ (0, s_end]` in collision-count time, with the stats.
    fn hump(
        params: KineticParams,
        solver: SolverConfig,
        gamma: f64,
        z0: f64,
        s_end: f64,
    ) -> ((f64, f64), SolverStats) {
        let v0 = params.wall_velocity(gamma, FREQ);
        let (t_s, _) = params.stationary(v0);
        let rate = params.s_rate(t_s);
        let mut e = KineticEngine::new(params, solver, 0.0, t_s, z0 * t_s).unwrap();
        let n = 4000;
        let times: Vec<f64> = (1..=n)
            .map(|i| f64::from(i) / f64::from(n) * s_end / rate)
            .collect();
        let mut pts = Vec::with_capacity(times.len());
        e.advance(s_end / rate, v0, v0, &times, &mut |t, temp, _| {
            pts.push((t * rate, temp / t_s - 1.0));
        })
        .unwrap();
        assert_eq!(pts.len(), times.len());
        (minimum(&pts), e.stats())
    }

    #[test]
    fn sampled_curves_track_a_tight_reference() {
        // The samples come from the continuous extension, not from steps: check them, over
        // the hump and over the whole slow relaxation, against a run at rtol 1e-13.
        let curve = |p: KineticParams, rtol: f64, s_end: f64| {
            let th = p.linear_theory().unwrap();
            let v0 = p.wall_velocity(5.0, FREQ);
            let (t_s, _) = p.stationary(v0);
            let rate = p.s_rate(t_s);
            let mut e = KineticEngine::new(
                p,
                config(Method::Rosenbrock, rtol),
                0.0,
                2.0 * t_s,
                1.3 * th.r * t_s,
            )
            .unwrap();
            let times: Vec<f64> = (1..=2000)
                .map(|i| f64::from(i) / 2000.0 * s_end / rate)
                .collect();
            let mut out = Vec::with_capacity(times.len());
            e.advance(*times.last().unwrap(), v0, v0, &times, &mut |_, t, tz| {
                out.push((t, tz))
            })
            .unwrap();
            out
        };
        for p in [KineticParams::default(), stiff_cases()[0], stiff_cases()[1]] {
            let th = p.linear_theory().unwrap();
            for s_end in [5.0 * th.s_min, 5.0 / -th.lambda1] {
                let reference = curve(p, 1e-13, s_end);
                let got = curve(p, 1e-8, s_end);
                let worst = got
                    .iter()
                    .zip(&reference)
                    .map(|(a, b)| rel(a.0, b.0).max(rel(a.1, b.1)))
                    .fold(0.0, f64::max);
                assert!(worst < 1e-7, "{p:?} s_end {s_end}: {worst:e}");
            }
        }
    }

    #[test]
    fn small_quench_follows_the_linear_theory() {
        let p = KineticParams::default();
        let th = p.linear_theory().unwrap();
        let z0 = th.r * (1.0 - 1e-5);
        let ((s_min, h_min), _) = hump(
            p,
            config(Method::Rosenbrock, 1e-12),
            5.0,
            z0,
            3.0 * th.s_min,
        );
        let want = th.hump_min(th.initial_slope(z0));
        assert!(want < 0.0);
        assert!(rel(h_min, want) < 1e-4, "H_min {h_min:e} vs {want:e}");
        assert!(rel(s_min, th.s_min) < 1e-3, "s_min {s_min} vs {}", th.s_min);
    }

    #[test]
    fn both_methods_agree_on_a_large_quench() {
        // Nonlinear regime (T_z 40% low): no closed form, but two independent integrators.
        let p = KineticParams::default();
        let th = p.linear_theory().unwrap();
        let z0 = 0.6 * th.r;
        let s_end = 4.0 * th.s_min;
        let ((s_r, h_r), _) = hump(p, config(Method::Rosenbrock, 1e-11), 8.5, z0, s_end);
        let ((s_d, h_d), _) = hump(p, config(Method::DormandPrince, 1e-11), 8.5, z0, s_end);
        assert!(rel(h_r, h_d) < 1e-7, "{h_r} vs {h_d}");
        assert!(rel(s_r, s_d) < 1e-5);
        // T_z below its stationary ratio at T = T_s: an anomalous (negative) hump.
        assert!(h_r < 0.0);
    }

    #[test]
    fn long_integration_reaches_the_stationary_state() {
        let p = KineticParams::default();
        let th = p.linear_theory().unwrap();
        let v0 = p.wall_velocity(5.0, FREQ);
        let (t_s, tz_s) = p.stationary(v0);
        let mut e =
            KineticEngine::new(p, SolverConfig::default(), 0.0, 0.3 * t_s, 2.0 * tz_s).unwrap();
        let t_end = 40.0 / (-th.lambda1 * p.s_rate(t_s));
        e.advance(t_end, v0, v0, &[], &mut |_, _, _| {}).unwrap();
        assert!(
            rel(e.temperature(), t_s) < 1e-9,
            "{} vs {t_s}",
            e.temperature()
        );
        assert!(rel(e.tz(), tz_s) < 1e-9);
        assert_eq!(e.time(), t_end);
    }

    /// Relaxation after a 2× temperature quench (from the stationary state of a drive with
    /// √2 times the wall velocity), over 20 slow relaxation times.
    fn stiff_relaxation(p: KineticParams, solver: SolverConfig) -> (f64, SolverStats) {
        let th = p.linear_theory().unwrap();
        let v0 = p.wall_velocity(5.0, FREQ);
        let (t_s, tz_s) = p.stationary(v0);
        let mut e = KineticEngine::new(p, solver, 0.0, 2.0 * t_s, 2.0 * tz_s).unwrap();
        let t_end = 20.0 / (-th.lambda1 * p.s_rate(t_s));
        e.advance(t_end, v0, v0, &[], &mut |_, _, _| {}).unwrap();
        (rel(e.temperature(), t_s), e.stats())
    }

    fn stiff_cases() -> [KineticParams; 2] {
        [
            KineticParams {
                alpha: 0.99999,
                ..Default::default()
            },
            KineticParams {
                h_over_sigma: 1.001,
                ..Default::default()
            },
        ]
    }

    #[test]
    fn rosenbrock_stays_cheap_on_the_stiff_cases() {
        for p in stiff_cases() {
            let th = p.linear_theory().unwrap();
            assert!(th.lambda2 / th.lambda1 > 1e5, "{th:?}");
            let (err, stats) = stiff_relaxation(p, SolverConfig::default());
            // e^{-20} of the initial deviation remains, plus the integration error.
            assert!(err < 1e-7, "{p:?}: {err:e}");
            assert!(stats.steps < 5000, "{p:?}: {stats:?}");
        }
    }

    #[test]
    fn dormand_prince_is_stability_bound_on_the_stiff_cases() {
        for p in stiff_cases() {
            let (err, stats) = stiff_relaxation(p, config(Method::DormandPrince, 1e-8));
            assert!(err < 1e-7, "{p:?}: {err:e}");
            assert!(stats.steps > 100_000, "{p:?}: {stats:?}");
        }
    }

    #[test]
    fn stopped_shaker_cools_by_haffs_law() {
        // On the homogeneous cooling state T_z = ρ T, with ρ the positive root of
        // b ρ² + ((2/3)ε² − a) ρ − (2/3) ε² c = 0, the model reduces to dx/ds = −ζ x^{3/2},
        // ζ = a − b ρ: T(t) = T0 / (1 + ζ κ√T0 t / 2)².
        let p = KineticParams::default();
        let k = p.coefficients();
        let lin = 2.0 / 3.0 * k.eps2 - k.a;
        let rho = (-lin + (lin * lin + 4.0 * k.b * 2.0 / 3.0 * k.eps2 * k.c).sqrt()) / (2.0 * k.b);
        let zeta = k.a - k.b * rho;
        assert!(zeta > 0.0);
        let t0 = 2.6e-7;
        let rate0 = p.s_rate(t0);
        let mut e = KineticEngine::new(p, SolverConfig::default(), 0.0, t0, rho * t0).unwrap();
        let times: Vec<f64> = (1..=60)
            .map(|i| 10f64.powf(f64::from(i) / 10.0) / rate0)
            .collect();
        let mut worst = 0.0_f64;
        let mut last = (0.0, 0.0);
        e.advance(
            *times.last().unwrap(),
            0.0,
            0.0,
            &times,
            &mut |t, temp, tz| {
                let want = t0 / (1.0 + zeta * rate0 * t / 2.0).powi(2);
                worst = worst.max(rel(temp, want)).max(rel(tz, rho * want));
                last = (temp, tz);
            },
        )
        .unwrap();
        assert!(worst < 1e-6, "{worst:e}");
        // Cooled by ~10 decades, still positive and finite.
        assert!(last.0 > 0.0 && last.0 < 1e-8 * t0 && last.1.is_finite());
        assert!(e.stats().steps < 2000, "{:?}", e.stats());
    }

    #[test]
    fn ramps_agree_across_methods_and_segmentations() {
        // A Kovacs-style drive: from the stationary state of Γ = 12.5, ramp down to Γ = 5 in
        // 5 ms, hold, then jump to Γ = 8.5.
        let p = KineticParams::default();
        let v = |g| p.wall_velocity(g, FREQ);
        let (t0, tz0) = p.stationary(v(12.5));
        let samples: Vec<f64> = (1..=50).map(|i| f64::from(i) * 1e-3).collect();
        let run = |method, split: bool| {
            let mut e = KineticEngine::new(p, config(method, 1e-11), 0.0, t0, tz0).unwrap();
            let mut out = Vec::new();
            let mut rec = |t: f64, temp: f64, tz: f64| out.push((t, temp, tz));
            if split {
                // The same ramp in two pieces, meeting at the ramp's midpoint value.
                e.advance(2.5e-3, v(12.5), v(8.75), &samples[..2], &mut rec)
                    .unwrap();
                e.advance(5e-3, v(8.75), v(5.0), &samples[2..5], &mut rec)
                    .unwrap();
            } else {
                e.advance(5e-3, v(12.5), v(5.0), &samples[..5], &mut rec)
                    .unwrap();
            }
            e.advance(20e-3, v(5.0), v(5.0), &samples[5..20], &mut rec)
                .unwrap();
            e.advance(50e-3, v(8.5), v(8.5), &samples[20..], &mut rec)
                .unwrap();
            out
        };
        let reference = run(Method::Rosenbrock, false);
        assert_eq!(reference.len(), samples.len());
        for other in [
            run(Method::Rosenbrock, true),
            run(Method::DormandPrince, false),
        ] {
            for (a, b) in reference.iter().zip(&other) {
                assert_eq!(a.0, b.0);
                assert!(rel(b.1, a.1) < 1e-8 && rel(b.2, a.2) < 1e-8, "{a:?} {b:?}");
            }
        }
        // The ramp cools the gas.
        assert!(reference[19].1 < 0.9 * t0, "{:?}", reference[19]);
    }

    #[test]
    fn hump_amplitude_is_proportional_to_the_initial_slope() {
        // The linear theory's other prediction: H_min ∝ H'(0) and s_min independent of it.
        let p = KineticParams::default();
        let th: LinearTheory = p.linear_theory().unwrap();
        let s_end = 3.0 * th.s_min;
        let ((s1, h1), _) = hump(
            p,
            config(Method::Rosenbrock, 1e-12),
            5.0,
            th.r * (1.0 - 1e-5),
            s_end,
        );
        let ((s2, h2), _) = hump(
            p,
            config(Method::Rosenbrock, 1e-12),
            5.0,
            th.r * (1.0 - 2e-5),
            s_end,
        );
        assert!(rel(h2, 2.0 * h1) < 1e-4, "{h1:e} {h2:e}");
        assert!(rel(s1, s2) < 1e-3);
    }

    #[test]
    fn bad_inputs_are_refused_and_leave_the_state_alone() {
        let p = KineticParams::default();
        let cfg = SolverConfig::default();
        assert!(KineticEngine::new(p, cfg, 0.0, 0.0, 1e-7).is_err());
        assert!(KineticEngine::new(p, cfg, 0.0, 1e-7, -1.0).is_err());
        assert!(KineticEngine::new(p, cfg, f64::NAN, 1e-7, 1e-7).is_err());
        let bad_params = KineticParams { alpha: 1.0, ..p };
        assert!(matches!(
            KineticEngine::new(bad_params, cfg, 0.0, 1e-7, 1e-7),
            Err(KineticError::InvalidParameter { field: "alpha", .. })
        ));
        let bad_cfg = SolverConfig { rtol: 0.0, ..cfg };
        assert!(matches!(
            KineticEngine::new(p, bad_cfg, 0.0, 1e-7, 1e-7),
            Err(KineticError::InvalidSolver { field: "rtol", .. })
        ));

        let mut e = KineticEngine::new(p, cfg, 1.0, 1e-7, 1e-7).unwrap();
        let v0 = p.wall_velocity(5.0, FREQ);
        let mut nop = |_: f64, _: f64, _: f64| {};
        assert!(e.advance(0.5, v0, v0, &[], &mut nop).is_err());
        assert!(e.advance(2.0, -v0, v0, &[], &mut nop).is_err());
        assert!(e.advance(2.0, v0, f64::NAN, &[], &mut nop).is_err());
        assert!(matches!(
            e.advance(2.0, v0, v0, &[1.5, 1.2], &mut nop),
            Err(KineticError::Integration(_))
        ));
        assert!(e.advance(1.0, v0, v0, &[1.0], &mut nop).is_err());
        e.advance(1.0, v0, v0, &[], &mut nop).unwrap();
        let tight = SolverConfig {
            max_steps: 3,
            ..cfg
        };
        let mut e2 = KineticEngine::new(p, tight, 1.0, 1e-7, 1e-7).unwrap();
        assert!(matches!(
            e2.advance(100.0, v0, v0, &[], &mut nop),
            Err(KineticError::Integration(
                crate::ode::OdeError::MaxSteps { .. }
            ))
        ));
        for eng in [&e, &e2] {
            assert_eq!(eng.time(), 1.0);
            assert_eq!(eng.temperature(), 1e-7);
            assert!(rel(eng.tz(), 1e-7) < 1e-15);
        }
    }

    #[test]
    fn solver_config_deserializes_with_defaults() {
        let c: SolverConfig = toml::from_str("method = \"dormand_prince\"").unwrap();
        assert_eq!(c.method, Method::DormandPrince);
        assert_eq!(c.rtol, SolverConfig::default().rtol);
        let c: SolverConfig = toml::from_str("method = \"rosenbrock\"\nrtol = 1e-6").unwrap();
        assert_eq!((c.method, c.rtol), (Method::Rosenbrock, 1e-6));
        assert!(toml::from_str::<SolverConfig>("rtoll = 1e-6").is_err());
        assert!(toml::from_str::<SolverConfig>("method = \"euler\"").is_err());
    }
}
