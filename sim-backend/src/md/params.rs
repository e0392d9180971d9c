//! The model's parameters (Appendix B) and the constants derived from them: the sphere's mass,
//! the binary contact times and restitution coefficients of the linear spring-dashpot law, the
//! time step and the periodic box.

use super::MdError;
use serde::{Deserialize, Serialize};

/// Gravity, m/s^2, along -z.
pub const GRAVITY: f64 = 9.8;

/// The smallest accepted `dt_divisor`: below t_c/5 a contact is resolved by fewer than five
/// force evaluations and the integrator's restitution error exceeds a few per cent.
pub const MIN_DT_DIVISOR: f64 = 5.0;

/// The largest accepted `7 gamma_s dt`: the fastest tangential relaxation rate (a pair contact,
/// see [`ContactConstants::tangential_rate_pair`]) must be resolved like the normal one.
pub const MAX_TANGENTIAL_RATE_DT: f64 = 0.5;

/// Parameters of the vibrated layer. Forces are per unit mass (Y in s^-2, gamma in s^-1), as in
/// Appendix B, so that the mass enters only the observables.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MdParams {
    /// Number of spheres.
    pub n: usize,
    /// N / N_max, with N_max the hexagonal close-packed count of one layer: the close-packed
    /// area fraction N_max (pi sigma^2/4) / L^2 is pi/(2 sqrt 3).
    pub rho_2d: f64,
    /// Sphere diameter, m.
    pub sigma: f64,
    /// Material density, kg/m^3.
    pub density: f64,
    /// Plate gap h in diameters; sigma < h <= 2 sigma.
    pub h_over_sigma: f64,
    /// Y, s^-2: restoring force Y m (sigma - r).
    pub stiffness: f64,
    /// gamma_n, s^-1: normal dissipation -gamma_n m v_n.
    pub gamma_n: f64,
    /// gamma_s, s^-1: tangential dissipation -gamma_s m v_t.
    pub gamma_s: f64,
    /// dt = t_c / dt_divisor, t_c the pair contact time.
    pub dt_divisor: f64,
    /// Drive frequency until [`super::MdSystem::set_drive`] says otherwise, Hz.
    pub frequency: f64,
    /// Verlet-list skin in diameters: pairs closer than (1 + skin) sigma are listed, and the
    /// list is rebuilt once a sphere has moved skin/2.
    pub skin_over_sigma: f64,
}

impl Default for MdParams {
    fn default() -> Self {
        MdParams {
            n: 1000,
            rho_2d: 0.433,
            sigma: 1.190625e-3, // 3/64 in
            density: 7833.4,
            h_over_sigma: 2.0,
            stiffness: 1e7,
            gamma_n: 200.0,
            gamma_s: 100.0,
            dt_divisor: 50.0,
            frequency: 643.217,
            skin_over_sigma: 0.15,
        }
    }
}

/// The analytic binary collision of the contact law, for a pair and for a sphere on a plate.
///
/// Pair (reduced mass m/2, overlap xi = sigma - r): (m/2) xi'' = -Y m xi - gamma_n m xi', i.e.
/// xi'' + 2 gamma_n xi' + 2Y xi = 0: damped frequency sqrt(2Y - gamma_n^2), contact time
/// t_c = pi / sqrt(2Y - gamma_n^2), restitution e_n = exp(-gamma_n t_c).
///
/// Wall (the plate's mass is infinite, reduced mass m): xi'' + gamma_n xi' + Y xi = 0:
/// t_c,w = pi / sqrt(Y - gamma_n^2/4), e_n,w = exp(-gamma_n t_c,w / 2).
///
/// Both are the times from touching to the overlap's return to zero, with the force allowed to
/// turn slightly attractive at the end of contact as the linear law says.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct ContactConstants {
    pub t_c_pair: f64,
    pub e_n_pair: f64,
    pub t_c_wall: f64,
    pub e_n_wall: f64,
    /// 7 gamma_s: decay rate of the tangential contact velocity of two equal spheres,
    /// 2 gamma_s (1 + m R^2/I) with I = m sigma^2/10, R = sigma/2.
    pub tangential_rate_pair: f64,
    /// 3.5 gamma_s: the same for a sphere on a plate, gamma_s (1 + m R^2/I).
    pub tangential_rate_wall: f64,
}

impl MdParams {
    /// Sphere mass, kg.
    pub fn mass(&self) -> f64 {
        self.density * std::f64::consts::PI * self.sigma.powi(3) / 6.0
    }

    pub fn gap(&self) -> f64 {
        self.h_over_sigma * self.sigma
    }

    /// Side of the periodic square: N = rho_2d N_max, N_max = 2 L^2 / (sqrt 3 sigma^2).
    pub fn box_size(&self) -> f64 {
        self.sigma * (3f64.sqrt() * self.n as f64 / (2.0 * self.rho_2d)).sqrt()
    }

    /// Requires 2Y > gamma_n^2 (see [`MdParams::validate`]).
    pub fn contact(&self) -> ContactConstants {
        let y = self.stiffness;
        let g = self.gamma_n;
        let t_c_pair = std::f64::consts::PI / (2.0 * y - g * g).sqrt();
        let t_c_wall = std::f64::consts::PI / (y - g * g / 4.0).sqrt();
        ContactConstants {
            t_c_pair,
            e_n_pair: (-g * t_c_pair).exp(),
            t_c_wall,
            e_n_wall: (-g * t_c_wall / 2.0).exp(),
            tangential_rate_pair: 7.0 * self.gamma_s,
            tangential_rate_wall: 3.5 * self.gamma_s,
        }
    }

    /// The time step, s: the pair contact time (the shorter of the two) over `dt_divisor`.
    pub fn dt(&self) -> f64 {
        self.contact().t_c_pair / self.dt_divisor
    }

    /// Refuses what the engine cannot run faithfully; each error names the parameter.
    pub fn validate(&self) -> Result<(), MdError> {
        let bad = |name, value, reason| {
            Err(MdError::InvalidParameter {
                name,
                value,
                reason,
            })
        };
        let positive = [
            ("rho_2d", self.rho_2d),
            ("sigma", self.sigma),
            ("density", self.density),
            ("stiffness", self.stiffness),
            ("dt_divisor", self.dt_divisor),
            ("frequency", self.frequency),
            ("skin_over_sigma", self.skin_over_sigma),
            ("h_over_sigma", self.h_over_sigma),
        ];
        for (name, v) in positive {
            if !(v.is_finite() && v > 0.0) {
                return bad(name, v, "must be finite and > 0");
            }
        }
        for (name, v) in [("gamma_n", self.gamma_n), ("gamma_s", self.gamma_s)] {
            if !(v.is_finite() && v >= 0.0) {
                return bad(name, v, "must be finite and >= 0");
            }
        }
        if self.n == 0 {
            return bad("n", 0.0, "must be at least 1");
        }
        if self.rho_2d > 1.0 {
            return bad(
                "rho_2d",
                self.rho_2d,
                "must be <= 1 (1 is a close-packed layer)",
            );
        }
        if self.skin_over_sigma > 1.0 {
            return bad("skin_over_sigma", self.skin_over_sigma, "must be <= 1");
        }
        // h = 2 sigma exactly (the paper's value) is the marginal one-sphere-thick layer: two
        // spheres stacked against both plates just touch.
        if !(self.h_over_sigma > 1.0 && self.h_over_sigma <= 2.0 + 1e-12) {
            return Err(MdError::GapOutOfRange {
                h_over_sigma: self.h_over_sigma,
            });
        }
        let two_y = 2.0 * self.stiffness;
        let gamma_n_sq = self.gamma_n * self.gamma_n;
        if gamma_n_sq >= two_y {
            return Err(MdError::Overdamped { gamma_n_sq, two_y });
        }
        let c = self.contact();
        if self.dt_divisor < MIN_DT_DIVISOR {
            return Err(MdError::TimeStepTooLarge {
                dt: self.dt(),
                limit: c.t_c_pair / MIN_DT_DIVISOR,
                min_divisor: MIN_DT_DIVISOR,
            });
        }
        let rate_dt = c.tangential_rate_pair * self.dt();
        if rate_dt > MAX_TANGENTIAL_RATE_DT {
            return Err(MdError::TangentialTooStiff {
                rate_dt,
                limit: MAX_TANGENTIAL_RATE_DT,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn appendix_b_constants() {
        let p = MdParams::default();
        p.validate().unwrap();
        assert!((p.sigma - 1.190625e-3).abs() < 1e-12);
        let c = p.contact();
        // Y = 1e7, gamma_n = 200: 2Y - gamma_n^2 = 1.996e7.
        assert!((c.t_c_pair - std::f64::consts::PI / 1.996e7f64.sqrt()).abs() < 1e-15);
        assert!((c.e_n_pair - (-200.0 * c.t_c_pair).exp()).abs() < 1e-15);
        assert!((c.t_c_wall - std::f64::consts::PI / 9.99e6f64.sqrt()).abs() < 1e-15);
        // A plate contact lasts sqrt(2) times longer than a pair contact (nearly).
        assert!((c.t_c_wall / c.t_c_pair - 2f64.sqrt()).abs() < 2e-3);
        // N = 1000 at rho_2d = 0.433: L^2 = sqrt3 N sigma^2 / (2 rho).
        let l = p.box_size() / p.sigma;
        assert!((l * l - 3f64.sqrt() * 1000.0 / 0.866).abs() < 1e-9);
    }

    #[test]
    fn refusals_name_the_problem() {
        let big_dt = MdParams {
            dt_divisor: 4.0,
            ..MdParams::default()
        };
        let e = big_dt.validate().unwrap_err();
        assert!(matches!(e, MdError::TimeStepTooLarge { .. }), "{e}");
        assert!(e.to_string().contains("dt_divisor"), "{e}");
        for h in [0.9, 1.0, 2.01, 3.0] {
            let p = MdParams {
                h_over_sigma: h,
                ..MdParams::default()
            };
            assert!(matches!(p.validate(), Err(MdError::GapOutOfRange { .. })));
        }
        let neg = MdParams {
            stiffness: -1.0,
            ..MdParams::default()
        };
        assert!(
            neg.validate()
                .unwrap_err()
                .to_string()
                .contains("stiffness")
        );
        let over = MdParams {
            gamma_n: 5000.0,
            ..MdParams::default()
        };
        assert!(matches!(over.validate(), Err(MdError::Overdamped { .. })));
        let stiff_t = MdParams {
            gamma_s: 1e6,
            ..MdParams::default()
        };
        assert!(matches!(
            stiff_t.validate(),
            Err(MdError::TangentialTooStiff { .. })
        ));
    }
}
