//! The model's right-hand side: in physical variables (the reference for tests) and in the
//! variables the engine integrates.
//!
//! # Why logarithms
//!
//! The engine integrates `u = (ln(T/T_ref), ln(T_z/T_ref))`. In SI, `T` is ~1e-7 J in a driven
//! layer and spans many decades (a layer starting nearly at rest heats up; a stopped shaker lets
//! it cool by Haff's law, `T ∝ t⁻²`, without bound). In logarithms:
//!
//! - positivity holds by construction: no `√` of a round-off negative, no clamping;
//! - an absolute tolerance on `u` *is* a relative tolerance on `T` and `T_z`, uniformly over
//!   all decades, so no absolute floor (and no choice of one) is needed; `T_ref` (the engine's
//!   initial temperature) only keeps `u` of order one;
//! - the wall term becomes additive and depends on `t` only, `d ln T_z/dt ∋ 2 v₀(t)/(ε σ)`, so
//!   `∂f/∂t` of a linear shaker ramp is a constant.
//!
//! The linearisation is similar to the physical one (`J_u = D⁻¹ J D` with `D = diag(T, T_z)`
//! at a fixed point), so its eigenvalues, and the stiffness, are the same.

use super::params::KineticParams;
use super::theory::Coefficients;
use crate::ode::OdeSystem;

/// `(dT/dt, dT_z/dt)` in J/s at wall velocity `v0`.
#[cfg(test)]
pub(crate) fn physical_rhs(p: &KineticParams, v0: f64, t: f64, tz: f64) -> [f64; 2] {
    let k = p.coefficients();
    let rate = p.collision_coefficient() * t.max(0.0).sqrt();
    [
        rate * (-k.a * t + k.b * tz),
        2.0 / 3.0 * k.eps2 * rate * (k.c * t - tz) + p.wall_gain() * v0 * tz,
    ]
}

/// The Jacobian of [`physical_rhs`] with respect to `(T, T_z)`, in s⁻¹.
#[cfg(test)]
pub(crate) fn physical_jacobian(p: &KineticParams, v0: f64, t: f64, tz: f64) -> [[f64; 2]; 2] {
    let k = p.coefficients();
    let kappa = p.collision_coefficient();
    let sq = t.sqrt();
    [
        [
            kappa * (-3.0 * k.a * t + k.b * tz) / (2.0 * sq),
            kappa * k.b * sq,
        ],
        [
            2.0 / 3.0 * k.eps2 * kappa * (3.0 * k.c * t - tz) / (2.0 * sq),
            -2.0 / 3.0 * k.eps2 * kappa * sq + p.wall_gain() * v0,
        ],
    ]
}

/// The model in `u = (ln(T/T_ref), ln(T_z/T_ref))` with a wall velocity linear in time:
///
/// ```text
/// du₀/dt = κ_ref e^{u₀/2} (−a + b e^{u₁−u₀})
/// du₁/dt = (2/3) ε² κ_ref e^{u₀/2} (c e^{u₀−u₁} − 1) + (2/(ε σ)) v₀(t)
/// ```
///
/// with `κ_ref = κ √T_ref` the collision rate at `T_ref`.
pub(crate) struct LogSystem {
    k: Coefficients,
    kappa_ref: f64,
    wall_gain: f64,
    /// `v₀(t) = v0_at_t0 + v0_slope (t − t0)`.
    t0: f64,
    v0_at_t0: f64,
    v0_slope: f64,
}

impl LogSystem {
    pub(crate) fn new(
        p: &KineticParams,
        t_ref: f64,
        (t0, v0_start): (f64, f64),
        (t1, v0_end): (f64, f64),
    ) -> Self {
        let v0_slope = if v0_end == v0_start {
            0.0
        } else {
            (v0_end - v0_start) / (t1 - t0)
        };
        Self {
            k: p.coefficients(),
            kappa_ref: p.collision_coefficient() * t_ref.sqrt(),
            wall_gain: p.wall_gain(),
            t0,
            v0_at_t0: v0_start,
            v0_slope,
        }
    }

    fn v0(&self, t: f64) -> f64 {
        // Never below zero, even by round-off at the end of a ramp down to a stop.
        (self.v0_at_t0 + self.v0_slope * (t - self.t0)).max(0.0)
    }
}

impl OdeSystem<2> for LogSystem {
    fn rhs(&self, t: f64, u: &[f64; 2]) -> [f64; 2] {
        let k = &self.k;
        let rate = self.kappa_ref * (0.5 * u[0]).exp();
        let w = (u[1] - u[0]).exp();
        [
            rate * (-k.a + k.b * w),
            2.0 / 3.0 * k.eps2 * rate * (k.c / w - 1.0) + self.wall_gain * self.v0(t),
        ]
    }

    fn jacobian(&self, _t: f64, u: &[f64; 2]) -> [[f64; 2]; 2] {
        let k = &self.k;
        let rate = self.kappa_ref * (0.5 * u[0]).exp();
        let w = (u[1] - u[0]).exp();
        let vert = 2.0 / 3.0 * k.eps2 * rate;
        [
            [-0.5 * rate * (k.a + k.b * w), rate * k.b * w],
            [vert * (1.5 * k.c / w - 0.5), -vert * k.c / w],
        ]
    }

    fn dfdt(&self, _t: f64, _u: &[f64; 2]) -> [f64; 2] {
        [0.0, self.wall_gain * self.v0_slope]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    fn lookup() -> (KineticParams, f64, f64, f64) {
        let p = KineticParams::default();
        let v0 = p.wall_velocity(5.0, 643.217);
        let (t_s, tz_s) = p.stationary(v0);
        (p, v0, t_s, tz_s)
    }

    #[test]
    fn physical_rhs_vanishes_at_the_closed_form_stationary_state() {
        for params in [
            KineticParams::default(),
            KineticParams {
                alpha: 0.99999,
                ..Default::default()
            },
            KineticParams {
                h_over_sigma: 1.001,
                ..Default::default()
            },
            KineticParams {
                alpha: 0.7,
                h_over_sigma: 1.5,
                ..Default::default()
            },
        ] {
            let v0 = params.wall_velocity(5.0, 643.217);
            let (t_s, tz_s) = params.stationary(v0);
            let f = physical_rhs(&params, v0, t_s, tz_s);
            // Each term is of order (rate at T_s) × T_s: compare with the largest term.
            let k = params.coefficients();
            let scale_t = params.s_rate(t_s) * k.a * t_s;
            // The T_z equation balances terms that are each much larger than its net wall
            // and collision parts when r − c is small (α → 1): compare with those.
            let scale_z = (2.0 / 3.0 * k.eps2 * params.s_rate(t_s) * tz_s)
                .max(params.wall_gain() * v0 * tz_s);
            assert!(
                f[0].abs() < 1e-13 * scale_t,
                "{params:?}: {f:?} {scale_t:e}"
            );
            assert!(
                f[1].abs() < 1e-13 * scale_z,
                "{params:?}: {f:?} {scale_z:e}"
            );
        }
    }

    #[test]
    fn eigenvalues_of_the_model_jacobian_match_the_linear_theory() {
        for params in [
            KineticParams::default(),
            KineticParams {
                alpha: 0.8,
                h_over_sigma: 1.3,
                ..Default::default()
            },
        ] {
            let th = params.linear_theory().unwrap();
            let v0 = params.wall_velocity(8.5, 643.217);
            let (t_s, tz_s) = params.stationary(v0);
            let rate = params.s_rate(t_s);
            let j = physical_jacobian(&params, v0, t_s, tz_s);
            // In collision-count time, and T, T_z both scaled by T_s: J / (ds/dt).
            let js = j.map(|row| row.map(|v| v / rate));
            let ev = crate::math::eigenvalues_2x2(&js);
            assert!(rel(ev[0].0, th.lambda1) < 1e-10, "{ev:?} {th:?}");
            assert!(rel(ev[1].0, th.lambda2) < 1e-10, "{ev:?} {th:?}");
            // Entry by entry against the closed-form Jacobian.
            let jt = th.jacobian();
            for (row, row_t) in js.iter().zip(jt) {
                for (v, vt) in row.iter().zip(row_t) {
                    assert!((v - vt).abs() < 1e-12 * vt.abs().max(1e-3), "{js:?} {jt:?}");
                }
            }

            // The integrator's system, at the same point: same eigenvalues.
            let sys = LogSystem::new(&params, t_s, (0.0, v0), (1.0, v0));
            let u = [0.0, (tz_s / t_s).ln()];
            let f = sys.rhs(0.0, &u);
            assert!(
                f[0].abs() < 1e-13 * rate && f[1].abs() < 1e-13 * rate,
                "{f:?}"
            );
            let ju = sys.jacobian(0.0, &u).map(|row| row.map(|v| v / rate));
            let ev = crate::math::eigenvalues_2x2(&ju);
            assert!(rel(ev[0].0, th.lambda1) < 1e-10, "{ev:?} {th:?}");
            assert!(rel(ev[1].0, th.lambda2) < 1e-10, "{ev:?} {th:?}");
        }
    }

    #[test]
    fn log_system_is_the_physical_system_transformed() {
        // du/dt = (dT/dt)/T, and J_u = D⁻¹ J D + diag-terms, checked away from the fixed point.
        let (p, v0, t_s, tz_s) = lookup();
        let t_ref = 0.37 * t_s;
        let (t, tz) = (1.9 * t_s, 0.6 * tz_s);
        let sys = LogSystem::new(&p, t_ref, (0.0, v0), (1.0, v0));
        let u = [(t / t_ref).ln(), (tz / t_ref).ln()];
        let f = sys.rhs(0.5, &u);
        let fp = physical_rhs(&p, v0, t, tz);
        assert!(rel(f[0], fp[0] / t) < 1e-13 && rel(f[1], fp[1] / tz) < 1e-13);
        // ∂(f_i/y_i)/∂ln y_j = J_ij y_j / y_i − δ_ij f_i / y_i.
        let jp = physical_jacobian(&p, v0, t, tz);
        let y = [t, tz];
        let ju = sys.jacobian(0.5, &u);
        for i in 0..2 {
            for j in 0..2 {
                let delta = if i == j { fp[i] / y[i] } else { 0.0 };
                let want = jp[i][j] * y[j] / y[i] - delta;
                assert!(
                    (ju[i][j] - want).abs() < 1e-12 * want.abs().max(1.0),
                    "{i}{j}"
                );
            }
        }
    }

    #[test]
    fn log_jacobian_and_time_derivative_match_finite_differences() {
        let (p, v0, t_s, _) = lookup();
        let sys = LogSystem::new(&p, t_s, (0.0, v0), (0.01, 3.0 * v0));
        let u = [0.3, -0.2];
        let ju = sys.jacobian(0.004, &u);
        let e = 1e-6;
        for j in 0..2 {
            let (mut up, mut um) = (u, u);
            up[j] += e;
            um[j] -= e;
            let (fp, fm) = (sys.rhs(0.004, &up), sys.rhs(0.004, &um));
            for i in 0..2 {
                let fd = (fp[i] - fm[i]) / (2.0 * e);
                assert!((fd - ju[i][j]).abs() < 1e-7 * ju[i][j].abs().max(1.0));
            }
        }
        let et = 1e-5;
        let (fp, fm) = (sys.rhs(0.004 + et, &u), sys.rhs(0.004 - et, &u));
        let ft = sys.dfdt(0.004, &u);
        assert!(ft[0] == 0.0 && (fp[0] - fm[0]).abs() < 1e-9);
        assert!(rel((fp[1] - fm[1]) / (2.0 * et), ft[1]) < 1e-6);
    }
}
