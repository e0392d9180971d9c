//! Physical parameters of the kinetic model and its stationary state in SI units.

use serde::{Deserialize, Serialize};

use super::KineticError;
use super::theory::{Coefficients, LinearTheory};

/// The gravitational acceleration in `Γ = A ω² / g`, as in the paper.
pub const GRAVITY: f64 = 9.8;

/// `N_max σ²/L²` for hexagonal close packing, the normalisation of `ρ_2D = N/N_max`.
const CLOSE_PACKING: f64 = std::f64::consts::PI / (2.0 * 1.732_050_807_568_877_2);

/// The layer: grains, gap and filling. [`Default`] is the paper's simulation set (Appendix B).
///
/// Missing fields in a scene file take the default; unknown ones are an error, so a typo
/// cannot silently leave a parameter at its default.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct KineticParams {
    /// Coefficient of normal restitution, in `(0, 1)`.
    pub alpha: f64,
    /// Plate separation in sphere diameters, `h/σ ∈ (1, 2]`: `ε = h/σ − 1`.
    pub h_over_sigma: f64,
    /// Filling `ρ_2D = N/N_max ∈ (0, 1]`, with `N_max σ²/S = π/(2√3)` (close packing).
    pub rho_2d: f64,
    /// Sphere diameter `σ`, m.
    pub sigma: f64,
    /// Density of the grains' material, kg/m³ (`m = ρ π σ³/6`).
    pub material_density: f64,
    /// `v₀ = factor · A ω = factor · Γ g/ω`: the model's sawtooth wall is only a stand-in for
    /// the sinusoidal plate, and this is where the two are matched.
    pub wall_velocity_factor: f64,
}

impl Default for KineticParams {
    fn default() -> Self {
        Self {
            alpha: 0.95,
            h_over_sigma: 2.0,
            rho_2d: 0.433,
            sigma: 1.190_625e-3,
            material_density: 7833.4,
            wall_velocity_factor: 1.0,
        }
    }
}

impl KineticParams {
    /// Checks every field, naming the first one out of range.
    pub fn validate(&self) -> Result<(), KineticError> {
        let bad = |field, value, reason| {
            Err(KineticError::InvalidParameter {
                field,
                value,
                reason,
            })
        };
        if !(self.alpha > 0.0 && self.alpha < 1.0) {
            return bad(
                "alpha",
                self.alpha,
                "must be in (0, 1): at alpha = 1 nothing dissipates and no stationary state exists",
            );
        }
        if !(self.h_over_sigma > 1.0 && self.h_over_sigma <= 2.0) {
            return bad(
                "h_over_sigma",
                self.h_over_sigma,
                "must be in (1, 2]: grains must fit the gap but not stack",
            );
        }
        if !(self.rho_2d > 0.0 && self.rho_2d <= 1.0) {
            return bad("rho_2d", self.rho_2d, "must be in (0, 1] (N/N_max)");
        }
        for (field, value) in [
            ("sigma", self.sigma),
            ("material_density", self.material_density),
            ("wall_velocity_factor", self.wall_velocity_factor),
        ] {
            if !(value.is_finite() && value > 0.0) {
                return bad(field, value, "must be finite and positive");
            }
        }
        // The ε limit, r − c > 0 (ε² < 8/(1 − α)); implied by the ranges above, kept so the
        // ranges can be widened safely.
        let r_minus_c = self.coefficients().r_minus_c;
        if r_minus_c.is_nan() || r_minus_c <= 0.0 {
            return bad(
                "h_over_sigma",
                self.h_over_sigma,
                "eps^2 >= 8/(1 - alpha): no stationary state",
            );
        }
        Ok(())
    }

    /// `ε = (h − σ)/σ`.
    pub fn eps(&self) -> f64 {
        self.h_over_sigma - 1.0
    }

    /// Grain mass `ρ π σ³/6`, kg.
    pub fn mass(&self) -> f64 {
        self.material_density * std::f64::consts::PI * self.sigma.powi(3) / 6.0
    }

    /// `n = N/(S (h − σ))`, m⁻³.
    pub fn number_density(&self) -> f64 {
        self.rho_2d * CLOSE_PACKING / (self.sigma.powi(2) * self.eps() * self.sigma)
    }

    /// `v₀ = factor · Γ g / ω` for a drive of `gamma` at `frequency_hz`, m/s.
    pub fn wall_velocity(&self, gamma: f64, frequency_hz: f64) -> f64 {
        self.wall_velocity_factor * gamma * GRAVITY / (std::f64::consts::TAU * frequency_hz)
    }

    /// `(T_s, T_z,s)` in J for a wall velocity `v0 ≥ 0` (see [`super::theory`] for the
    /// derivation); `(0, 0)` for a stopped shaker, NaNs for a negative or NaN `v0` (the
    /// formula squares `v0` and would otherwise hide the sign error). Assumes validated
    /// parameters.
    pub fn stationary(&self, v0: f64) -> (f64, f64) {
        if v0.is_nan() || v0 < 0.0 {
            return (f64::NAN, f64::NAN);
        }
        let k = self.coefficients();
        // √(π T_s/m) = (2 v₀/(ε σ)) r / [(2/3)(1+α) ε³ n σ² (r − c)]
        let speed = self.wall_gain() * v0 * k.r
            / (2.0 / 3.0 * (1.0 + self.alpha) * k.eps2 * self.eps_n_sigma2() * k.r_minus_c);
        let t_s = self.mass() / std::f64::consts::PI * speed * speed;
        (t_s, k.r * t_s)
    }

    /// `ds/dt = (1+α) n σ² ε √(π T_s/m)` in s⁻¹: converts real time to the collision-count
    /// time `s` of the linear theory at stationary temperature `t_s` (J).
    pub fn s_rate(&self, t_s: f64) -> f64 {
        self.collision_coefficient() * t_s.max(0.0).sqrt()
    }

    /// The linear theory at these parameters.
    pub fn linear_theory(&self) -> Result<LinearTheory, KineticError> {
        LinearTheory::new(self.alpha, self.eps())
    }

    pub(crate) fn coefficients(&self) -> Coefficients {
        Coefficients::new(self.alpha, self.eps())
    }

    /// `ε n σ² = ρ_2D π/(2√3)/σ` (independent of the gap), m⁻¹.
    fn eps_n_sigma2(&self) -> f64 {
        self.rho_2d * CLOSE_PACKING / self.sigma
    }

    /// `κ = (1+α) ε n σ² √(π/m)`: `ds/dt = κ √T`.
    pub(crate) fn collision_coefficient(&self) -> f64 {
        (1.0 + self.alpha) * self.eps_n_sigma2() * (std::f64::consts::PI / self.mass()).sqrt()
    }

    /// `2/(ε σ)`: the wall heats `T_z` at the rate `(2 v₀/(ε σ))`.
    pub(crate) fn wall_gain(&self) -> f64 {
        2.0 / (self.eps() * self.sigma)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rel(a: f64, b: f64) -> f64 {
        ((a - b) / b).abs()
    }

    #[test]
    fn defaults_are_the_paper_values_and_valid() {
        let p = KineticParams::default();
        p.validate().unwrap();
        assert_eq!(p.eps(), 1.0);
        // m = 7833.4 π (1.190625e-3)³ / 6.
        assert!(rel(p.mass(), 6.922_7e-6) < 1e-4, "{}", p.mass());
        // ε n σ² = ρ π/(2√3)/σ from the definition n = N/(S(h − σ)).
        assert!(
            rel(
                p.number_density() * p.sigma.powi(2) * p.eps(),
                p.eps_n_sigma2()
            ) < 1e-15
        );
        assert!(rel(CLOSE_PACKING, std::f64::consts::PI / 12.0_f64.sqrt()) < 1e-15);
    }

    #[test]
    fn wall_velocity_is_gamma_g_over_omega() {
        let p = KineticParams::default();
        let v = p.wall_velocity(5.0, 643.217);
        assert!(rel(v, 5.0 * 9.8 / (2.0 * std::f64::consts::PI * 643.217)) < 1e-15);
        let half = KineticParams {
            wall_velocity_factor: 0.5,
            ..p
        };
        assert!(rel(half.wall_velocity(5.0, 643.217), v / 2.0) < 1e-15);
    }

    #[test]
    fn stationary_temperature_scales_with_v0_squared() {
        let p = KineticParams::default();
        let (t1, z1) = p.stationary(0.01);
        let (t2, z2) = p.stationary(0.02);
        assert!(rel(t2, 4.0 * t1) < 1e-14 && rel(z2, 4.0 * z1) < 1e-14);
        assert!(rel(z1 / t1, p.coefficients().r) < 1e-15);
        assert_eq!(p.stationary(0.0), (0.0, 0.0));
        assert!(p.stationary(-0.01).0.is_nan());
        // Cross-check the balance of the T_z equation at the stationary state.
        let k = p.coefficients();
        let gain = p.wall_gain() * 0.01 * z1;
        let loss = 2.0 / 3.0 * k.eps2 * p.collision_coefficient() * t1.sqrt() * (z1 - k.c * t1);
        assert!(rel(gain, loss) < 1e-13);
    }

    #[test]
    fn validate_names_the_offending_field() {
        let p = KineticParams::default();
        let cases: [(&str, KineticParams); 9] = [
            ("alpha", KineticParams { alpha: 1.0, ..p }),
            ("alpha", KineticParams { alpha: 0.0, ..p }),
            (
                "alpha",
                KineticParams {
                    alpha: f64::NAN,
                    ..p
                },
            ),
            (
                "h_over_sigma",
                KineticParams {
                    h_over_sigma: 1.0,
                    ..p
                },
            ),
            (
                "h_over_sigma",
                KineticParams {
                    h_over_sigma: 2.5,
                    ..p
                },
            ),
            ("rho_2d", KineticParams { rho_2d: 0.0, ..p }),
            ("sigma", KineticParams { sigma: -1.0, ..p }),
            (
                "material_density",
                KineticParams {
                    material_density: f64::INFINITY,
                    ..p
                },
            ),
            (
                "wall_velocity_factor",
                KineticParams {
                    wall_velocity_factor: 0.0,
                    ..p
                },
            ),
        ];
        for (field, bad) in cases {
            match bad.validate() {
                Err(KineticError::InvalidParameter { field: f, .. }) => assert_eq!(f, field),
                other => panic!("{field}: {other:?}"),
            }
        }
    }

    #[test]
    fn deserializes_with_defaults_and_refuses_unknown_fields() {
        let p: KineticParams = toml::from_str("alpha = 0.9\nh_over_sigma = 1.75").unwrap();
        assert_eq!(p.alpha, 0.9);
        assert_eq!(p.rho_2d, KineticParams::default().rho_2d);
        assert!(toml::from_str::<KineticParams>("alpah = 0.9").is_err());
    }
}
