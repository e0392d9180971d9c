//! Closed forms of the kinetic model, in dimensionless variables.
//!
//! # Derivation
//!
//! Write the model as (with `κ = (1+α) ε n σ² √(π/m)`, `g = 2 v₀/(ε σ)`)
//!
//! ```text
//! dT/dt   = κ √T ( −a T + b T_z )
//! dT_z/dt = (2/3) ε² κ √T ( c T − T_z ) + g T_z
//! a = (1−α) + ε² (5α−1)/12,   b = ε² (3α+1)/12,   c = (1+α)/2
//! ```
//!
//! **Stationary ratio.** `dT/dt = 0` with `T > 0` forces `T_z = (a/b) T`, so
//! `r = T_z,s/T_s = a/b`, whatever `v₀` (`v₀` is absent from `dT/dt`).
//!
//! **Stationary temperature.** `dT_z/dt = 0` at `T_z = r T`:
//! `(2/3) ε² κ √T_s (r − c) = g r`, i.e.
//! `√(π T_s/m) = (2 v₀/(ε σ)) r / [ (2/3)(1+α) ε³ n σ² (r − c) ]`. It needs `r > c`.
//! Subtracting, with `(5α−1)/(3α+1) − (1+α)/2 = −3(1−α)²/(2(3α+1))`:
//!
//! ```text
//! r − c = 12(1−α)/(ε²(3α+1)) − 3(1−α)²/(2(3α+1)) = 3(1−α) [4/ε² − (1−α)/2] / (3α+1)
//! ```
//!
//! positive for `0 < α < 1` whenever `ε² < 8/(1−α)`, so for every gap `h ≤ 2σ` (`ε ≤ 1`). At
//! `α = 1` it vanishes: nothing dissipates and `T_s` is infinite. The closed form is also the
//! cancellation-free way to evaluate `r − c` as `α → 1`.
//!
//! **Dimensionless form.** With `x = T/T_s`, `z = T_z/T_s` and the collision-count time
//! `ds = κ √T_s dt = (1+α) n σ² ε √(π T_s/m) dt`, and using the stationarity condition to
//! write `g/(κ √T_s) = (2/3) ε² (r−c)/r`:
//!
//! ```text
//! dx/ds = √x ( −a x + b z )
//! dz/ds = (2/3) ε² [ √x ( c x − z ) + ((r−c)/r) z ]
//! ```
//!
//! **Linearisation** at `(1, r)`: `∂_x(√x(−ax+bz)) = (−a + b r)/2 − a = −a`, `∂_z = b`;
//! `∂_x = (2/3) ε² [(c − r)/2 + c] = ε² (3c − r)/3`, `∂_z = (2/3) ε² [−1 + (r−c)/r] =
//! −(2/3) ε² c/r`:
//!
//! ```text
//! J = [ −a               b           ]
//!     [ ε² (3c − r)/3   −(2/3) ε² c/r ]
//! tr J = −a − (2/3) ε² c/r < 0,   det J = (2/3) ε² a c/r − b ε² (3c − r)/3 = b ε² (r − c)/3 > 0
//! ```
//!
//! (using `a = b r`). So both eigenvalues have negative real part, and
//! `λ₁,₂ = (tr ± √(tr² − 4 det))/2`. They are **real only when** `tr² > 4 det`: true for the
//! paper's parameters, but not everywhere (at `ε = 1` the discriminant is negative for
//! `α ≲ 0.498`, where the relaxation is a damped spiral and the hump formula below does not
//! describe a single minimum); [`LinearTheory::new`] refuses that case. As `α → 1`,
//! `det → 0` while `tr` stays finite, so `λ₁ ≈ det/tr → 0`: the slow, hydrodynamic mode.
//! `λ₁` is evaluated as `det/λ₂`, free of the cancellation in `tr + √(…)`.
//!
//! **The hump.** After a switch at `s = 0` where `x(0) = 1` (T already equals the *new*
//! stationary temperature) and `z(0) ≠ r`, `H = x − 1` obeys `H'' − tr H' + det H = 0` with
//! `H(0) = 0`, `H'(0) = J₁₁·0 + J₁₂ (z(0) − r) = b (z(0) − r)`. Hence
//!
//! ```text
//! H(s) = H'(0) (e^{λ₁ s} − e^{λ₂ s}) / (λ₁ − λ₂)
//! ```
//!
//! with the sign of `H'(0)` throughout (cooling protocol: `z(0) < r`, `H < 0`). `H'(s) = 0` at
//! `λ₁ e^{λ₁ s} = λ₂ e^{λ₂ s}`, i.e. `s_min = ln(λ₂/λ₁)/(λ₁ − λ₂) > 0`, independent of the
//! waiting time, and `H_min = H(s_min)` is proportional to `H'(0)`.

use serde::Serialize;

use super::KineticError;

/// The model's dimensionless coefficients.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Coefficients {
    pub a: f64,
    pub b: f64,
    pub c: f64,
    pub eps2: f64,
    /// `r = a/b`.
    pub r: f64,
    /// `r − c`, from its cancellation-free closed form.
    pub r_minus_c: f64,
}

impl Coefficients {
    pub(crate) fn new(alpha: f64, eps: f64) -> Self {
        let eps2 = eps * eps;
        let a = (1.0 - alpha) + eps2 * (5.0 * alpha - 1.0) / 12.0;
        let b = eps2 * (3.0 * alpha + 1.0) / 12.0;
        let r_minus_c =
            3.0 * (1.0 - alpha) * (4.0 / eps2 - (1.0 - alpha) / 2.0) / (3.0 * alpha + 1.0);
        Self {
            a,
            b,
            c: (1.0 + alpha) / 2.0,
            eps2,
            r: a / b,
            r_minus_c,
        }
    }
}

/// The linear theory of the hump, in the collision-count time `s`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LinearTheory {
    /// Coefficient of normal restitution.
    pub alpha: f64,
    /// Reduced gap `(h − σ)/σ`.
    pub eps: f64,
    /// Stationary ratio `T_z,s / T_s = a/b`.
    pub r: f64,
    /// `a = (1−α) + ε²(5α−1)/12`, the relaxation rate of `T` at fixed `T_z`.
    pub a: f64,
    /// `b = ε²(3α+1)/12`, the gain of `T` from `T_z`: `H'(0) = b (z(0) − r)`.
    pub b: f64,
    /// The slow (hydrodynamic) eigenvalue, `λ₂ < λ₁ < 0`.
    pub lambda1: f64,
    /// The fast (kinetic) eigenvalue.
    pub lambda2: f64,
    /// Where the hump is extreme: `ln(λ₂/λ₁)/(λ₁ − λ₂)`.
    pub s_min: f64,
}

impl LinearTheory {
    /// The theory at `alpha` and `eps`; an error where no stationary state exists
    /// (`r ≤ c`, e.g. `α = 1`) or the eigenvalues are complex (a spiral, no single hump).
    pub fn new(alpha: f64, eps: f64) -> Result<Self, KineticError> {
        let refuse = |reason| KineticError::NoLinearTheory { alpha, eps, reason };
        if !(alpha > 0.0 && alpha < 1.0) {
            return Err(refuse(
                "alpha must be in (0, 1): at alpha = 1 nothing dissipates",
            ));
        }
        if !(eps.is_finite() && eps > 0.0) {
            return Err(refuse("eps must be finite and positive"));
        }
        let k = Coefficients::new(alpha, eps);
        // Written so that NaN also refuses.
        if k.r_minus_c.is_nan() || k.r_minus_c <= 0.0 {
            return Err(refuse(
                "r - c <= 0 (eps^2 >= 8/(1 - alpha)): no stationary state",
            ));
        }
        let trace = -k.a - 2.0 / 3.0 * k.eps2 * k.c / k.r;
        let det = k.b * k.eps2 * k.r_minus_c / 3.0;
        let disc = trace * trace - 4.0 * det;
        if disc.is_nan() || disc <= 0.0 {
            return Err(refuse(
                "complex eigenvalues: the relaxation spirals, no single hump",
            ));
        }
        let lambda2 = (trace - disc.sqrt()) / 2.0;
        let lambda1 = det / lambda2;
        Ok(Self {
            alpha,
            eps,
            r: k.r,
            a: k.a,
            b: k.b,
            lambda1,
            lambda2,
            s_min: (lambda2 / lambda1).ln() / (lambda1 - lambda2),
        })
    }

    /// The Jacobian of `(dx/ds, dz/ds)` at the stationary point `(1, r)`.
    pub fn jacobian(&self) -> [[f64; 2]; 2] {
        let k = Coefficients::new(self.alpha, self.eps);
        [
            [-k.a, k.b],
            [
                k.eps2 * (3.0 * k.c - k.r) / 3.0,
                -2.0 / 3.0 * k.eps2 * k.c / k.r,
            ],
        ]
    }

    /// `H'(0) = b (z(0) − r)` for a switch at which `T = T_s` and `T_z = z0 · T_s`.
    pub fn initial_slope(&self, z0: f64) -> f64 {
        self.b * (z0 - self.r)
    }

    /// `H(s) = H'(0) (e^{λ₁ s} − e^{λ₂ s}) / (λ₁ − λ₂)`, with `slope0 = H'(0)`.
    pub fn hump(&self, s: f64, slope0: f64) -> f64 {
        let gap = self.lambda1 - self.lambda2;
        // e^{λ₁s} − e^{λ₂s} = −e^{λ₁s} expm1(−(λ₁−λ₂)s): exact near s = 0, no overflow for
        // large s.
        -slope0 * (self.lambda1 * s).exp() * (-gap * s).exp_m1() / gap
    }

    /// `H_min = H(s_min)`: the hump's extreme value (a minimum when `slope0 < 0`).
    pub fn hump_min(&self, slope0: f64) -> f64 {
        self.hump(self.s_min, slope0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn paper() -> LinearTheory {
        LinearTheory::new(0.95, 1.0).unwrap()
    }

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    #[test]
    fn closed_forms_at_the_paper_values() {
        let th = paper();
        // Hand-evaluated: a = 0.05 + 3.75/12, b = 3.85/12.
        assert!(rel(th.a, 0.3625) < 1e-15);
        assert!(rel(th.b, 3.85 / 12.0) < 1e-15);
        assert!(rel(th.r, 0.3625 * 12.0 / 3.85) < 1e-15);
        // The closed form of r − c against the plain difference (no cancellation at 0.95).
        let k = Coefficients::new(0.95, 1.0);
        assert!(rel(k.r_minus_c, k.r - k.c) < 1e-13);
        assert!(th.lambda2 < th.lambda1 && th.lambda1 < 0.0);
        assert!(th.s_min > 0.0);
    }

    #[test]
    fn eigenvalues_match_the_jacobian() {
        for (alpha, eps) in [(0.95, 1.0), (0.7, 0.5), (0.99999, 1.0), (0.95, 1e-3)] {
            let th = LinearTheory::new(alpha, eps).unwrap();
            let ev = crate::math::eigenvalues_2x2(&th.jacobian());
            assert_eq!(ev[0].1, 0.0);
            // Schur's absolute accuracy is ~1e-16 |J|, so the slow eigenvalue's relative
            // accuracy degrades as λ₁/λ₂ shrinks.
            let slow_tol = 1e-13 * (th.lambda2 / th.lambda1).abs();
            assert!(
                rel(ev[0].0, th.lambda1) < slow_tol,
                "{alpha} {eps}: {ev:?} {th:?}"
            );
            assert!(
                rel(ev[1].0, th.lambda2) < 1e-12,
                "{alpha} {eps}: {ev:?} {th:?}"
            );
            // Vieta, independently of how λ₁ was computed.
            let j = th.jacobian();
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            assert!(rel(th.lambda1 * th.lambda2, det) < 1e-10, "{alpha} {eps}");
            assert!(rel(th.lambda1 + th.lambda2, j[0][0] + j[1][1]) < 1e-14);
        }
    }

    #[test]
    fn determinant_closed_form() {
        for (alpha, eps) in [(0.95, 1.0), (0.6, 0.9), (0.8, 0.3)] {
            let th = LinearTheory::new(alpha, eps).unwrap();
            let k = Coefficients::new(alpha, eps);
            let j = th.jacobian();
            let det = j[0][0] * j[1][1] - j[0][1] * j[1][0];
            assert!(rel(det, k.b * k.eps2 * (k.r - k.c) / 3.0) < 1e-12);
        }
    }

    #[test]
    fn slow_eigenvalue_vanishes_in_the_elastic_limit() {
        let mut last = f64::NEG_INFINITY;
        for alpha in [0.9, 0.99, 0.999, 0.9999, 0.99999] {
            let l1 = LinearTheory::new(alpha, 1.0).unwrap().lambda1;
            assert!(l1 < 0.0 && l1 > last, "{alpha}: {l1}");
            last = l1;
        }
        // At ε = 1 and α → 1: b → 1/3, r − c → 3(1−α), so det → (1−α)/3, while tr → −1:
        // λ₁ ≈ det/tr → −(1−α)/3.
        assert!(rel(last, -(1.0 - 0.99999) / 3.0) < 1e-3, "{last}");
    }

    #[test]
    fn hump_solves_the_linear_system() {
        // Integrate u' = J u from (0, z0 − r) exactly via the eigen-decomposition and compare
        // the first component with H(s).
        let th = paper();
        let j = th.jacobian();
        let dz = -1e-3;
        let slope0 = th.initial_slope(th.r + dz);
        assert!(rel(slope0, j[0][1] * dz) < 1e-12);
        for &s in &[0.0, 0.1, 1.0, th.s_min, 10.0, 100.0] {
            // Cayley–Hamilton for a 2×2 with distinct real eigenvalues:
            // e^{Js} = (λ₁ e^{λ₂s} − λ₂ e^{λ₁s})/(λ₁−λ₂) I + (e^{λ₁s} − e^{λ₂s})/(λ₁−λ₂) J.
            let (l1, l2) = (th.lambda1, th.lambda2);
            let beta = ((l1 * s).exp() - (l2 * s).exp()) / (l1 - l2);
            let x = beta * j[0][1] * dz; // the identity part acts on u₁(0) = 0
            let h = th.hump(s, slope0);
            assert!((h - x).abs() <= 1e-12 * slope0.abs(), "s = {s}: {h} vs {x}");
        }
        // The extreme is where H' = 0, and it is a minimum for a negative slope.
        let e = 1e-4;
        let (hm, hl, hr) = (
            th.hump_min(slope0),
            th.hump(th.s_min - e, slope0),
            th.hump(th.s_min + e, slope0),
        );
        assert!(hm < 0.0 && hm < hl && hm < hr);
        assert!(((hr - hl) / (2.0 * e)).abs() < 1e-9 * hm.abs());
    }

    #[test]
    fn refuses_where_the_theory_does_not_apply() {
        assert!(LinearTheory::new(1.0, 1.0).is_err());
        assert!(LinearTheory::new(0.0, 1.0).is_err());
        assert!(LinearTheory::new(0.95, 0.0).is_err());
        assert!(LinearTheory::new(f64::NAN, 1.0).is_err());
        // Beyond ε² = 8/(1−α) there is no stationary state.
        assert!(LinearTheory::new(0.5, 4.1).is_err());
        // Strong inelasticity at ε = 1: complex eigenvalues.
        let err = LinearTheory::new(0.3, 1.0).unwrap_err();
        assert!(err.to_string().contains("complex"), "{err}");
    }

    #[test]
    fn serializes_for_the_cli() {
        let v = serde_json::to_value(paper()).unwrap();
        for key in ["alpha", "eps", "r", "lambda1", "lambda2", "s_min"] {
            assert!(v.get(key).is_some_and(|x| x.is_f64()), "{key}");
        }
    }
}
