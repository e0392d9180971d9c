//! The explicit Dormand–Prince 5(4) pair (7 stages, first-same-as-last), advancing with the
//! order-5 solution (local extrapolation), with Shampine's order-4 continuous extension.
//!
//! Coefficients: J. R. Dormand & P. J. Prince, J. Comput. Appl. Math. 6 (1980) 19–26; the
//! dense-output coefficients `D1..D7` (Shampine 1986) as in Hairer's `dopri5` (E. Hairer,
//! S. P. Nørsett & G. Wanner, *Solving Ordinary Differential Equations I*, 2nd ed., §II.6).

use super::OdeSystem;
use super::SolverStats;
use super::driver::{Dense, Scheme, Trial};

const C2: f64 = 1.0 / 5.0;
const C3: f64 = 3.0 / 10.0;
const C4: f64 = 4.0 / 5.0;
const C5: f64 = 8.0 / 9.0;

const A21: f64 = 1.0 / 5.0;
const A31: f64 = 3.0 / 40.0;
const A32: f64 = 9.0 / 40.0;
const A41: f64 = 44.0 / 45.0;
const A42: f64 = -56.0 / 15.0;
const A43: f64 = 32.0 / 9.0;
const A51: f64 = 19372.0 / 6561.0;
const A52: f64 = -25360.0 / 2187.0;
const A53: f64 = 64448.0 / 6561.0;
const A54: f64 = -212.0 / 729.0;
const A61: f64 = 9017.0 / 3168.0;
const A62: f64 = -355.0 / 33.0;
const A63: f64 = 46732.0 / 5247.0;
const A64: f64 = 49.0 / 176.0;
const A65: f64 = -5103.0 / 18656.0;
const A71: f64 = 35.0 / 384.0;
const A73: f64 = 500.0 / 1113.0;
const A74: f64 = 125.0 / 192.0;
const A75: f64 = -2187.0 / 6784.0;
const A76: f64 = 11.0 / 84.0;

// Order-5 weights minus order-4 weights.
const E1: f64 = 71.0 / 57600.0;
const E3: f64 = -71.0 / 16695.0;
const E4: f64 = 71.0 / 1920.0;
const E5: f64 = -17253.0 / 339200.0;
const E6: f64 = 22.0 / 525.0;
const E7: f64 = -1.0 / 40.0;

const D1: f64 = -12715105075.0 / 11282082432.0;
const D3: f64 = 87487479700.0 / 32700410799.0;
const D4: f64 = -10690763975.0 / 1880347072.0;
const D5: f64 = 701980252875.0 / 199316789632.0;
const D6: f64 = -1453857185.0 / 822651844.0;
const D7: f64 = 69997945.0 / 29380423.0;

/// `y + h Σ c_j k_j`.
fn step_with<const N: usize>(y: &[f64; N], h: f64, terms: &[(f64, &[f64; N])]) -> [f64; N] {
    std::array::from_fn(|i| y[i] + h * terms.iter().map(|(c, k)| c * k[i]).sum::<f64>())
}

/// The stage-1 derivative at the current point, carried over from the previous step's
/// last stage when there was one.
#[derive(Default)]
pub(super) struct DormandPrince<const N: usize> {
    k1: Option<[f64; N]>,
    fsal: Option<[f64; N]>,
}

/// Hairer's `CONTD5` form:
/// `y(θ) = r1 + θ (r2 + (1 − θ)(r3 + θ (r4 + (1 − θ) r5)))`.
pub(super) struct DormandPrinceDense<const N: usize> {
    r: [[f64; N]; 5],
}

impl<const N: usize> Dense<N> for DormandPrinceDense<N> {
    fn eval(&self, theta: f64) -> [f64; N] {
        let s = 1.0 - theta;
        let r = &self.r;
        std::array::from_fn(|i| {
            r[0][i] + theta * (r[1][i] + s * (r[2][i] + theta * (r[3][i] + s * r[4][i])))
        })
    }
}

impl<const N: usize> Scheme<N> for DormandPrince<N> {
    type Dense = DormandPrinceDense<N>;
    const ORDER: i32 = 5;
    const ERROR_EXPONENT: i32 = 5;

    fn begin<S: OdeSystem<N>>(
        &mut self,
        system: &S,
        t: f64,
        y: &[f64; N],
        stats: &mut SolverStats,
    ) {
        self.k1 = Some(match self.fsal.take() {
            Some(f) => f,
            None => {
                stats.rhs_evals += 1;
                system.rhs(t, y)
            }
        });
    }

    fn derivative(&self) -> [f64; N] {
        self.k1.expect("begin() runs before any step")
    }

    fn attempt<S: OdeSystem<N>>(
        &mut self,
        system: &S,
        t: f64,
        y: &[f64; N],
        h: f64,
        stats: &mut SolverStats,
    ) -> Option<Trial<N, Self::Dense>> {
        let k1 = self.derivative();
        let k2 = system.rhs(t + C2 * h, &step_with(y, h, &[(A21, &k1)]));
        let k3 = system.rhs(t + C3 * h, &step_with(y, h, &[(A31, &k1), (A32, &k2)]));
        let k4 = system.rhs(
            t + C4 * h,
            &step_with(y, h, &[(A41, &k1), (A42, &k2), (A43, &k3)]),
        );
        let k5 = system.rhs(
            t + C5 * h,
            &step_with(y, h, &[(A51, &k1), (A52, &k2), (A53, &k3), (A54, &k4)]),
        );
        let k6 = system.rhs(
            t + h,
            &step_with(
                y,
                h,
                &[(A61, &k1), (A62, &k2), (A63, &k3), (A64, &k4), (A65, &k5)],
            ),
        );
        let y1 = step_with(
            y,
            h,
            &[(A71, &k1), (A73, &k3), (A74, &k4), (A75, &k5), (A76, &k6)],
        );
        let k7 = system.rhs(t + h, &y1);
        stats.rhs_evals += 6;

        let err = step_with(
            &[0.0; N],
            h,
            &[
                (E1, &k1),
                (E3, &k3),
                (E4, &k4),
                (E5, &k5),
                (E6, &k6),
                (E7, &k7),
            ],
        );
        let r1 = *y;
        let r2: [f64; N] = std::array::from_fn(|i| y1[i] - y[i]);
        let r3: [f64; N] = std::array::from_fn(|i| h * k1[i] - r2[i]);
        let r4: [f64; N] = std::array::from_fn(|i| r2[i] - h * k7[i] - r3[i]);
        let r5 = step_with(
            &[0.0; N],
            h,
            &[
                (D1, &k1),
                (D3, &k3),
                (D4, &k4),
                (D5, &k5),
                (D6, &k6),
                (D7, &k7),
            ],
        );
        Some(Trial {
            y: y1,
            err,
            dense: DormandPrinceDense {
                r: [r1, r2, r3, r4, r5],
            },
            f_end: Some(k7),
        })
    }

    fn accept(&mut self, trial: &Trial<N, Self::Dense>) {
        self.fsal = trial.f_end;
    }
}
