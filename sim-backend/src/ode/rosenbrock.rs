//! RODAS4P2 (G. Steinebach 2020): a 6-stage, order-4, stiffly accurate and L-stable
//! Rosenbrock method with an embedded order-3 solution and an order-3 continuous extension.
//!
//! Why this member of the RODAS family: the kinetic model, once its fast mode has decayed, is a
//! stiff component slaved to a slowly moving one, the situation of the Prothero–Robinson test
//! problem. Hairer & Wanner's classic RODAS4 suffers order reduction there (on
//! `y' = −10⁶ (y − cos t) − sin t` at tolerance 1e-10 it needs over 10⁴ steps where RODAS4P2
//! needs 65) and its continuous extension is not accurate for such components. RODAS4P2 was
//! built to satisfy the extra Prothero–Robinson conditions for both the step and the dense
//! output. Also rejected: ROS3P (A- but not L-stable: the fast mode, 10⁵ times faster than the
//! slow one in the stiff cases, would be damped poorly at the steps the slow mode allows) and
//! ode23s (order 2: far more steps at the 1e-8 tolerances the Kovacs hump needs).
//!
//! Coefficients: G. Steinebach, "Improvement of Rosenbrock–Wanner method RODASP", in *Progress
//! in Differential-Algebraic Equations II* (Springer, 2020), pp. 165–184, as tabulated in
//! RosenbrockTableaus / OrdinaryDiffEq.jl (`RODAS4P2A`, `RODAS4P2C`, `RODAS4P2c`, `RODAS4P2d`,
//! `RODAS4P2H`). An older OrdinaryDiffEq.jl listing of the dense-output row has the opposite
//! signs on `h24`, `h32`, `h35`; those signs drop the extension to order 1, which the
//! convergence tests in `ode::tests` would catch. Those tests check the order of the step (4),
//! of the error estimate (local h⁴) and of the extension (local h⁴), and the stability
//! function's modulus on the imaginary axis and at infinity.
//!
//! In the transformed form (stage increments `k_i`, iteration matrix `W = I/(hγ) − J`):
//!
//! ```text
//! W k_i = f(t + c_i h, y + Σ_{j<i} a_ij k_j) + Σ_{j<i} (C_ij / h) k_j + d_i h ∂f/∂t
//! ```
//!
//! Stiff accuracy makes stage 6's argument plus `k_6` the solution and stage 6's argument
//! (stage 5's plus `k_5`) the embedded one, so `k_6` itself is the error estimate.

use super::OdeSystem;
use super::SolverStats;
use super::driver::{Dense, Scheme, Trial};
use crate::math::Lu;

/// A 6-stage stiffly accurate Rosenbrock method in transformed form.
struct Tableau {
    gamma: f64,
    /// `a[i][j]`, `j < i`; row 5 is row 4 plus `a[5][4] = 1` (stiff accuracy).
    a: [[f64; 5]; 6],
    /// `C[i][j]`, `j < i`.
    c_mat: [[f64; 5]; 6],
    /// Stage times `α_i`.
    c: [f64; 6],
    /// `γ_i = Σ_j γ_ij`, the weights of `∂f/∂t`.
    d: [f64; 6],
    /// Continuous-extension weights on `k_1..k_5`.
    h: [[f64; 5]; 2],
}

// Laid out as the source tables, row by row, for checking against them.
#[rustfmt::skip]
const RODAS4P2: Tableau = Tableau {
    gamma: 0.25,
    a: [
        [0.0; 5],
        [3.0, 0.0, 0.0, 0.0, 0.0],
        [0.906377755268814, -0.189707390391685, 0.0, 0.0, 0.0],
        [3.758617027739064, 1.161741776019525, -0.849258085312803, 0.0, 0.0],
        [7.089566927282776, 4.573591406461604, -8.423496976860259, -0.959280113459775, 0.0],
        [7.089566927282776, 4.573591406461604, -8.423496976860259, -0.959280113459775, 1.0],
    ],
    c_mat: [
        [0.0; 5],
        [-12.0, 0.0, 0.0, 0.0, 0.0],
        [-6.354581592719008, 0.338972550544623, 0.0, 0.0, 0.0],
        [-8.575016317114033, -7.606483992117508, 12.22499765012482, 0.0, 0.0],
        [-5.888975457523102, -8.157_396_617_841_82, 24.805546872612922, 12.790_401_512_796_98, 0.0],
        [-4.408651676063871, -6.692003137674639, 24.625568527593117, 16.627521966636085, -5.714285714285718],
    ],
    c: [0.0, 0.75, 0.321448134013046, 0.519745732277726, 1.0, 1.0],
    d: [0.25, -0.5, -0.189532918363016, 0.085612108792769, 0.0, 0.0],
    h: [
        [-5.323528268423303, -10.042123754867493, 17.175254928256965, -5.079931171878093, -0.016185991706112],
        [6.984505741529879, 6.914061169603662, -0.849178943070653, 18.104410789349338, -3.516963011559032],
    ],
};

/// State at the current point: what the retries after a rejection can reuse.
pub(super) struct Rodas4P2<const N: usize> {
    f0: [f64; N],
    jac: [[f64; N]; N],
    dfdt: [f64; N],
}

impl<const N: usize> Default for Rodas4P2<N> {
    fn default() -> Self {
        Self {
            f0: [0.0; N],
            jac: [[0.0; N]; N],
            dfdt: [0.0; N],
        }
    }
}

/// `y(θ) = (1 − θ) y0 + θ (y1 + (1 − θ)(q1 + θ q2))`.
pub(super) struct Rodas4P2Dense<const N: usize> {
    y0: [f64; N],
    y1: [f64; N],
    q1: [f64; N],
    q2: [f64; N],
}

impl<const N: usize> Dense<N> for Rodas4P2Dense<N> {
    fn eval(&self, theta: f64) -> [f64; N] {
        let s = 1.0 - theta;
        std::array::from_fn(|i| {
            s * self.y0[i] + theta * (self.y1[i] + s * (self.q1[i] + theta * self.q2[i]))
        })
    }
}

impl<const N: usize> Scheme<N> for Rodas4P2<N> {
    type Dense = Rodas4P2Dense<N>;
    const ORDER: i32 = 4;
    const ERROR_EXPONENT: i32 = 4;

    fn begin<S: OdeSystem<N>>(
        &mut self,
        system: &S,
        t: f64,
        y: &[f64; N],
        stats: &mut SolverStats,
    ) {
        self.f0 = system.rhs(t, y);
        self.jac = system.jacobian(t, y);
        self.dfdt = system.dfdt(t, y);
        stats.rhs_evals += 1;
        stats.jacobian_evals += 1;
    }

    fn derivative(&self) -> [f64; N] {
        self.f0
    }

    fn attempt<S: OdeSystem<N>>(
        &mut self,
        system: &S,
        t: f64,
        y: &[f64; N],
        h: f64,
        stats: &mut SolverStats,
    ) -> Option<Trial<N, Self::Dense>> {
        let tab = &RODAS4P2;
        let diag = 1.0 / (h * tab.gamma);
        let w: [[f64; N]; N] = std::array::from_fn(|i| {
            std::array::from_fn(|j| if i == j { diag } else { 0.0 } - self.jac[i][j])
        });
        stats.lu_decompositions += 1;
        let lu = Lu::new(&w)?;
        let inv_h = 1.0 / h;
        let mut k = [[0.0; N]; 6];
        for i in 0..6 {
            let f = if i == 0 {
                self.f0
            } else {
                let u: [f64; N] = std::array::from_fn(|n| {
                    y[n] + (0..i).map(|j| tab.a[i][j] * k[j][n]).sum::<f64>()
                });
                stats.rhs_evals += 1;
                system.rhs(t + tab.c[i] * h, &u)
            };
            let rhs: [f64; N] = std::array::from_fn(|n| {
                f[n] + tab.d[i] * h * self.dfdt[n]
                    + inv_h * (0..i).map(|j| tab.c_mat[i][j] * k[j][n]).sum::<f64>()
            });
            k[i] = lu.solve(&rhs);
        }
        // Stiff accuracy: the solution is the last stage's argument plus k_6.
        let y1: [f64; N] = std::array::from_fn(|n| {
            y[n] + (0..5).map(|j| tab.a[5][j] * k[j][n]).sum::<f64>() + k[5][n]
        });
        let q = |row: &[f64; 5]| -> [f64; N] {
            std::array::from_fn(|n| (0..5).map(|j| row[j] * k[j][n]).sum())
        };
        Some(Trial {
            y: y1,
            err: k[5],
            dense: Rodas4P2Dense {
                y0: *y,
                y1,
                q1: q(&tab.h[0]),
                q2: q(&tab.h[1]),
            },
            f_end: None,
        })
    }

    fn accept(&mut self, _trial: &Trial<N, Self::Dense>) {}
}
