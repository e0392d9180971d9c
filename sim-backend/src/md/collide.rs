//! The binary collision, run through the engine and compared with the contact law's analytic
//! restitution and contact time ([`super::ContactConstants`]).
//!
//! A contact switches on and off between steps, and the dashpot force jumps when it does: a
//! single collision carries an error of order gamma_n dt that depends on where in its step the
//! contact began. In a gas collisions come at every such phase and that term averages out; the
//! experiment therefore averages over `phases` evenly spaced contact phases, which leaves the
//! integrator's own second-order error. Gravity is off, so that the analytic values hold.

use super::{MdError, MdParams, MdSystem};
use serde::Serialize;

/// What hits what.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum CollisionKind {
    /// Two spheres head on, in free space.
    Pair,
    /// A sphere on the resting bottom plate.
    Wall,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Compared {
    pub measured: f64,
    pub analytic: f64,
}

impl Compared {
    pub fn relative_error(&self) -> f64 {
        (self.measured - self.analytic).abs() / self.analytic
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct CollisionReport {
    pub kind: CollisionKind,
    pub dt: f64,
    pub e_n: Compared,
    pub t_c: Compared,
}

/// Approach speed, m/s (the linear law makes e_n and t_c independent of it).
const APPROACH: f64 = 0.1;

/// Measured e_n and t_c, averaged over `phases` contact phases within a step.
pub fn binary_collision(
    params: &MdParams,
    kind: CollisionKind,
    phases: usize,
) -> Result<CollisionReport, MdError> {
    params.validate()?;
    if phases == 0 {
        return Err(MdError::Measurement("at least one phase is needed"));
    }
    let (mut e_sum, mut t_sum) = (0.0, 0.0);
    for k in 0..phases {
        let theta = (k as f64 + 0.5) / phases as f64;
        let (e, t) = one_collision(params, kind, theta)?;
        e_sum += e;
        t_sum += t;
    }
    let c = params.contact();
    let (e_an, t_an) = match kind {
        CollisionKind::Pair => (c.e_n_pair, c.t_c_pair),
        CollisionKind::Wall => (c.e_n_wall, c.t_c_wall),
    };
    Ok(CollisionReport {
        kind,
        dt: params.dt(),
        e_n: Compared {
            measured: e_sum / phases as f64,
            analytic: e_an,
        },
        t_c: Compared {
            measured: t_sum / phases as f64,
            analytic: t_an,
        },
    })
}

/// One collision whose contact starts `theta` of a step after t = 0: (e_n, t_c).
fn one_collision(
    params: &MdParams,
    kind: CollisionKind,
    theta: f64,
) -> Result<(f64, f64), MdError> {
    let sigma = params.sigma;
    let r = 0.5 * sigma;
    let l = 8.0 * sigma;
    let dt = params.dt();
    let gap0 = APPROACH * theta * dt;
    let mut sys = match kind {
        CollisionKind::Pair => MdSystem::from_state(
            params,
            l,
            false,
            0.0,
            [
                vec![
                    0.5 * l - 0.5 * (sigma + gap0),
                    0.5 * l + 0.5 * (sigma + gap0),
                ],
                vec![0.5 * l; 2],
                vec![sigma; 2],
            ],
            [
                vec![0.5 * APPROACH, -0.5 * APPROACH],
                vec![0.0; 2],
                vec![0.0; 2],
            ],
        )?,
        CollisionKind::Wall => MdSystem::from_state(
            params,
            l,
            true,
            0.0,
            [vec![0.5 * l], vec![0.5 * l], vec![r + gap0]],
            [vec![0.0], vec![0.0], vec![-APPROACH]],
        )?,
    };
    // Overlap of the contact and the separating normal velocity.
    let probe = |s: &MdSystem| -> (f64, f64) {
        let (x, _, z) = s.positions();
        let (vx, _, vz) = s.velocities();
        match kind {
            CollisionKind::Pair => {
                let d = x[1] - x[0];
                (sigma - d.abs(), vx[1] - vx[0])
            }
            CollisionKind::Wall => (r - z[0], vz[0]),
        }
    };
    let crossing = |t0: f64, xi0: f64, xi1: f64| t0 + dt * (-xi0) / (xi1 - xi0);
    let max_steps = (20.0 * params.contact().t_c_wall / dt) as u64 + 100;
    let (mut prev, _) = probe(&sys);
    let mut t_in = None;
    for _ in 0..max_steps {
        let t0 = sys.time();
        sys.run_steps(1)?;
        let (xi, vn) = probe(&sys);
        match t_in {
            None if xi > 0.0 => t_in = Some(crossing(t0, prev, xi)),
            Some(t_start) if xi <= 0.0 => {
                let t_out = crossing(t0, prev, xi);
                return Ok((vn / APPROACH, t_out - t_start));
            }
            _ => {}
        }
        prev = xi;
    }
    Err(MdError::Measurement("the collision did not end"))
}
