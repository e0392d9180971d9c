//! Checks of both methods against exact solutions.

use super::dormand_prince::DormandPrince;
use super::driver::{Dense, Scheme};
use super::rosenbrock::Rodas4P2;
use super::*;

/// A manufactured non-autonomous, nonlinear problem: `y' = g(y) + φ'(t) − g(φ(t))` has the exact
/// solution `φ` for any `g`. With `g` nonlinear and coupled and `φ` non-polynomial, every
/// elementary differential (and the `∂f/∂t` terms of a Rosenbrock method) is exercised.
struct Manufactured;

impl Manufactured {
    fn g(y: &[f64; 2]) -> [f64; 2] {
        [-y[0] * y[0] + y[1], -y[0] * y[1] - 2.0 * y[1]]
    }
    fn g_jac(y: &[f64; 2]) -> [[f64; 2]; 2] {
        [[-2.0 * y[0], 1.0], [-y[1], -y[0] - 2.0]]
    }
    fn phi(t: f64) -> [f64; 2] {
        [1.0 / (1.0 + t), (-t).exp() * (2.0 + t.sin())]
    }
    fn dphi(t: f64) -> [f64; 2] {
        [
            -1.0 / (1.0 + t).powi(2),
            (-t).exp() * (t.cos() - 2.0 - t.sin()),
        ]
    }
    fn ddphi(t: f64) -> [f64; 2] {
        [2.0 / (1.0 + t).powi(3), (-t).exp() * (2.0 - 2.0 * t.cos())]
    }
}

impl OdeSystem<2> for Manufactured {
    fn rhs(&self, t: f64, y: &[f64; 2]) -> [f64; 2] {
        let (g, gp, dp) = (Self::g(y), Self::g(&Self::phi(t)), Self::dphi(t));
        [g[0] + dp[0] - gp[0], g[1] + dp[1] - gp[1]]
    }
    fn jacobian(&self, _t: f64, y: &[f64; 2]) -> [[f64; 2]; 2] {
        Self::g_jac(y)
    }
    fn dfdt(&self, t: f64, _y: &[f64; 2]) -> [f64; 2] {
        // d/dt [φ'(t) − g(φ(t))] = φ'' − g'(φ) φ'.
        let (jp, dp, ddp) = (Self::g_jac(&Self::phi(t)), Self::dphi(t), Self::ddphi(t));
        [
            ddp[0] - (jp[0][0] * dp[0] + jp[0][1] * dp[1]),
            ddp[1] - (jp[1][0] * dp[0] + jp[1][1] * dp[1]),
        ]
    }
}

#[test]
fn manufactured_derivatives_are_consistent() {
    // Guards the test problem itself: ddphi against a central difference of dphi, and dfdt
    // against a central difference of rhs.
    let m = Manufactured;
    for &t in &[0.0, 0.4, 1.3] {
        let e = 1e-5;
        let (a, b) = (Manufactured::dphi(t + e), Manufactured::dphi(t - e));
        let y = [0.3, -0.7];
        let (fa, fb) = (m.rhs(t + e, &y), m.rhs(t - e, &y));
        for i in 0..2 {
            assert!(((a[i] - b[i]) / (2.0 * e) - Manufactured::ddphi(t)[i]).abs() < 1e-8);
            assert!(((fa[i] - fb[i]) / (2.0 * e) - m.dfdt(t, &y)[i]).abs() < 1e-8);
        }
    }
}

/// Fixed-step integration over `[0, 1]` in `n` steps; returns the end-point error and the
/// largest continuous-extension error at interior points of the steps.
fn fixed_step<M: Scheme<2>>(mut scheme: M, n: u32) -> (f64, f64, f64) {
    let sys = Manufactured;
    let h = 1.0 / f64::from(n);
    let mut y = Manufactured::phi(0.0);
    let mut stats = SolverStats::default();
    let (mut dense_err, mut est) = (0.0_f64, 0.0_f64);
    for k in 0..n {
        let t = f64::from(k) * h;
        scheme.begin(&sys, t, &y, &mut stats);
        let trial = scheme.attempt(&sys, t, &y, h, &mut stats).unwrap();
        for theta in [0.2, 0.5, 0.8] {
            let exact = Manufactured::phi(t + theta * h);
            let got = trial.dense.eval(theta);
            dense_err = dense_err.max((got[0] - exact[0]).abs().max((got[1] - exact[1]).abs()));
        }
        est = est.max(trial.err[0].abs().max(trial.err[1].abs()));
        scheme.accept(&trial);
        y = trial.y;
    }
    let exact = Manufactured::phi(1.0);
    (
        (y[0] - exact[0]).abs().max((y[1] - exact[1]).abs()),
        dense_err,
        est,
    )
}

/// Observed orders (log2 of successive error ratios under step halving) of the end-point
/// error, the continuous extension and the local error estimate.
fn observed_orders<M: Scheme<2>>(make: impl Fn() -> M) -> Vec<(f64, f64, f64)> {
    let runs: Vec<_> = [8, 16, 32, 64]
        .iter()
        .map(|&n| fixed_step(make(), n))
        .collect();
    runs.windows(2)
        .map(|w| {
            (
                (w[0].0 / w[1].0).log2(),
                (w[0].1 / w[1].1).log2(),
                (w[0].2 / w[1].2).log2(),
            )
        })
        .collect()
}

#[test]
fn rodas4p2_converges_with_order_4() {
    let orders = observed_orders(Rodas4P2::<2>::default);
    let (global, dense, est) = *orders.last().unwrap();
    // Order 4 step; order-3 extension (local error h⁴, so ≈ 4 observed); the estimate is the
    // difference to the order-3 solution, a local error of h⁴.
    assert!((global - 4.0).abs() < 0.3, "{orders:?}");
    assert!(dense > 3.7, "{orders:?}");
    assert!((est - 4.0).abs() < 0.3, "{orders:?}");
}

#[test]
fn dormand_prince_converges_with_order_5() {
    let orders = observed_orders(DormandPrince::<2>::default);
    let (global, dense, est) = *orders.last().unwrap();
    // Order 5 step; order-4 extension (local error h⁵); estimate = difference to the
    // order-4 solution, a local error of h⁵.
    assert!((global - 5.0).abs() < 0.3, "{orders:?}");
    assert!(dense > 4.7, "{orders:?}");
    assert!((est - 5.0).abs() < 0.3, "{orders:?}");
}

fn solver(method: Method, rtol: f64, atol: f64) -> Solver<2> {
    Solver {
        method,
        tolerances: Tolerances::uniform(rtol, atol),
        max_steps: 100_000,
        max_step: None,
    }
}

#[test]
fn adaptive_dense_output_tracks_the_exact_solution() {
    for method in [Method::Rosenbrock, Method::DormandPrince] {
        let tol = 1e-9;
        let samples: Vec<f64> = (1..=1000).map(|i| f64::from(i) * 0.004).collect();
        let mut worst = 0.0_f64;
        let mut count = 0;
        let seg = Segment {
            t0: 0.0,
            y0: Manufactured::phi(0.0),
            t_end: 4.0,
            step_hint: None,
        };
        let outcome = solver(method, tol, tol)
            .integrate(&Manufactured, &seg, &samples, &mut |t, y| {
                let e = Manufactured::phi(t);
                worst = worst.max((y[0] - e[0]).abs().max((y[1] - e[1]).abs()));
                count += 1;
            })
            .unwrap();
        assert_eq!(count, samples.len());
        // Far fewer steps than samples: the samples come from the continuous extension.
        assert!(outcome.stats.steps < 400, "{method}: {:?}", outcome.stats);
        assert!(worst < 50.0 * tol, "{method}: dense error {worst:e}");
        let e = Manufactured::phi(4.0);
        assert!((outcome.y[0] - e[0]).abs() < 50.0 * tol, "{method}");
    }
}

/// `y' = A y` with `A = P diag(−1, −10⁶) P⁻¹`, a coupled system whose fast mode is 10⁶ times
/// faster than the slow one.
struct StiffLinear;

const P: [[f64; 2]; 2] = [[1.0, 1.0], [1.0, 2.0]];
const P_INV: [[f64; 2]; 2] = [[2.0, -1.0], [-1.0, 1.0]];
const LAMBDA: [f64; 2] = [-1.0, -1e6];

impl StiffLinear {
    fn a() -> [[f64; 2]; 2] {
        std::array::from_fn(|i| {
            std::array::from_fn(|j| (0..2).map(|k| P[i][k] * LAMBDA[k] * P_INV[k][j]).sum())
        })
    }
    fn exact(t: f64, y0: &[f64; 2]) -> [f64; 2] {
        let w: [f64; 2] = std::array::from_fn(|k| {
            (LAMBDA[k] * t).exp() * (P_INV[k][0] * y0[0] + P_INV[k][1] * y0[1])
        });
        std::array::from_fn(|i| P[i][0] * w[0] + P[i][1] * w[1])
    }
}

impl OdeSystem<2> for StiffLinear {
    fn rhs(&self, _t: f64, y: &[f64; 2]) -> [f64; 2] {
        let a = Self::a();
        [
            a[0][0] * y[0] + a[0][1] * y[1],
            a[1][0] * y[0] + a[1][1] * y[1],
        ]
    }
    fn jacobian(&self, _t: f64, _y: &[f64; 2]) -> [[f64; 2]; 2] {
        Self::a()
    }
}

#[test]
fn rosenbrock_takes_few_steps_on_a_stiff_linear_problem() {
    let y0 = [1.0, 0.0];
    let seg = Segment {
        t0: 0.0,
        y0,
        t_end: 10.0,
        step_hint: None,
    };
    let samples = [1e-6, 1e-3, 0.5, 2.0, 7.5];
    let mut worst = 0.0_f64;
    let out = solver(Method::Rosenbrock, 1e-7, 1e-10)
        .integrate(&StiffLinear, &seg, &samples, &mut |t, y| {
            let e = StiffLinear::exact(t, &y0);
            let scale = e[0].abs().max(e[1].abs());
            worst = worst.max((y[0] - e[0]).abs().max((y[1] - e[1]).abs()) / scale);
        })
        .unwrap();
    let e = StiffLinear::exact(10.0, &y0);
    let rel = (out.y[0] - e[0]).abs().max((out.y[1] - e[1]).abs()) / e[0].abs();
    assert!(rel < 1e-6, "end error {rel:e}");
    assert!(worst < 1e-5, "sample error {worst:e}");
    // The stability limit of an explicit method would be ≈ 3.3e-6: 3·10⁶ steps.
    assert!(out.stats.steps < 400, "{:?}", out.stats);
}

#[test]
fn explicit_method_hits_the_step_guard_on_the_stiff_problem() {
    let seg = Segment {
        t0: 0.0,
        y0: [1.0, 0.0],
        t_end: 10.0,
        step_hint: None,
    };
    let mut s = solver(Method::DormandPrince, 1e-7, 1e-10);
    s.max_steps = 20_000;
    let err = s
        .integrate(&StiffLinear, &seg, &[], &mut |_, _| {})
        .unwrap_err();
    assert!(
        matches!(err, OdeError::MaxSteps { max_steps: 20_000, t, .. } if t < 1.0),
        "{err}"
    );
}

/// Prothero–Robinson: `y' = −λ (y − cos t) − sin t`, exact `y = cos t`, λ = 10⁶. Stiff *and*
/// non-autonomous, so a Rosenbrock method that mishandled `∂f/∂t` loses its accuracy here.
struct ProtheroRobinson;

impl OdeSystem<1> for ProtheroRobinson {
    fn rhs(&self, t: f64, y: &[f64; 1]) -> [f64; 1] {
        [-1e6 * (y[0] - t.cos()) - t.sin()]
    }
    fn jacobian(&self, _t: f64, _y: &[f64; 1]) -> [[f64; 1]; 1] {
        [[-1e6]]
    }
    fn dfdt(&self, t: f64, _y: &[f64; 1]) -> [f64; 1] {
        [-1e6 * t.sin() - t.cos()]
    }
}

fn prothero_robinson(rtol: f64, samples: &[f64]) -> (f64, f64, SolverStats) {
    let solver = Solver {
        method: Method::Rosenbrock,
        tolerances: Tolerances::uniform(rtol, rtol * 1e-2),
        max_steps: 10_000,
        max_step: None,
    };
    let seg = Segment {
        t0: 0.0,
        y0: [1.0],
        t_end: 10.0,
        step_hint: None,
    };
    let mut worst = 0.0_f64;
    let out = solver
        .integrate(&ProtheroRobinson, &seg, samples, &mut |t, y| {
            worst = worst.max((y[0] - t.cos()).abs());
        })
        .unwrap();
    ((out.y[0] - 10f64.cos()).abs(), worst, out.stats)
}

#[test]
fn rosenbrock_handles_a_stiff_non_autonomous_problem() {
    let samples: Vec<f64> = (1..=1000).map(|i| f64::from(i) * 0.01).collect();
    for (rtol, max_steps) in [(1e-6, 20), (1e-8, 40), (1e-10, 120)] {
        let (end, dense, stats) = prothero_robinson(rtol, &samples);
        // No order reduction: the step count grows like rtol^(-1/4), not explodes (RODAS4
        // needs > 10⁴ steps at 1e-10).
        assert!(stats.steps < max_steps, "{rtol:e}: {stats:?}");
        assert!(end < rtol, "{rtol:e}: {end:e}");
        // The order-3 extension across steps this long (h ≈ 0.5 at 1e-8) is the weak point,
        // but it converges.
        assert!(dense < 1e4 * rtol.powf(0.8), "{rtol:e}: {dense:e}");
    }
}

/// `|R(z)|` of one step on `y' = z y`, `z = x + iω`, written as a real 2×2 system.
fn stability_modulus(x: f64, omega: f64) -> f64 {
    struct Rotation(f64, f64);
    impl OdeSystem<2> for Rotation {
        fn rhs(&self, _t: f64, y: &[f64; 2]) -> [f64; 2] {
            [self.0 * y[0] - self.1 * y[1], self.1 * y[0] + self.0 * y[1]]
        }
        fn jacobian(&self, _t: f64, _y: &[f64; 2]) -> [[f64; 2]; 2] {
            [[self.0, -self.1], [self.1, self.0]]
        }
    }
    let sys = Rotation(x, omega);
    let mut scheme = Rodas4P2::<2>::default();
    let mut stats = SolverStats::default();
    scheme.begin(&sys, 0.0, &[1.0, 0.0], &mut stats);
    let y = scheme
        .attempt(&sys, 0.0, &[1.0, 0.0], 1.0, &mut stats)
        .unwrap()
        .y;
    y[0].hypot(y[1])
}

#[test]
fn rodas4p2_is_l_stable() {
    // A-stability on the imaginary axis (the maximum modulus principle covers the rest of the
    // left half-plane, R being analytic there), and R(∞) = 0.
    for k in -40..=60 {
        let omega = 10f64.powf(f64::from(k) / 10.0);
        assert!(stability_modulus(0.0, omega) <= 1.0 + 1e-12, "iω = {omega}");
    }
    for x in [-1e6, -1e9, -1e12] {
        assert!(stability_modulus(x, 0.0) < 1e-4, "{x}");
        assert!(stability_modulus(x, 0.3 * x) < 1e-4, "{x}");
    }
    // And it is a faithful e^z near 0.
    assert!((stability_modulus(-0.01, 0.0) - (-0.01_f64).exp()).abs() < 1e-12);
}

struct Decay;

impl OdeSystem<1> for Decay {
    fn rhs(&self, _t: f64, y: &[f64; 1]) -> [f64; 1] {
        [-y[0]]
    }
    fn jacobian(&self, _t: f64, _y: &[f64; 1]) -> [[f64; 1]; 1] {
        [[-1.0]]
    }
}

#[test]
fn segments_chain_with_the_step_hint() {
    for method in [Method::Rosenbrock, Method::DormandPrince] {
        let solver = Solver {
            method,
            tolerances: Tolerances::uniform(1e-8, 1e-12),
            max_steps: 10_000,
            max_step: None,
        };
        let first = solver
            .integrate(
                &Decay,
                &Segment {
                    t0: 0.0,
                    y0: [1.0],
                    t_end: 1.0,
                    step_hint: None,
                },
                &[],
                &mut |_, _| {},
            )
            .unwrap();
        // The hint reflects the steps taken, not the clipped last one.
        let typical = 1.0 / first.stats.steps as f64;
        assert!(first.step_hint > 0.3 * typical, "{method}: {first:?}");
        let mut last_sample = None;
        let second = solver
            .integrate(
                &Decay,
                &Segment {
                    t0: 1.0,
                    y0: first.y,
                    t_end: 2.0,
                    step_hint: Some(first.step_hint),
                },
                &[2.0],
                &mut |t, y| last_sample = Some((t, y[0])),
            )
            .unwrap();
        assert!(second.stats.rejected <= 1, "{method}: {:?}", second.stats);
        assert!(((second.y[0] - (-2.0_f64).exp()) / second.y[0]).abs() < 1e-7);
        // A sample at t_end is the end point itself.
        assert_eq!(last_sample, Some((2.0, second.y[0])));
    }
}

#[test]
fn bad_inputs_are_typed_errors() {
    let s = solver(Method::Rosenbrock, 1e-6, 1e-9);
    let seg = Segment {
        t0: 0.0,
        y0: [1.0, 0.0],
        t_end: 1.0,
        step_hint: None,
    };
    let run = |s: &Solver<2>, seg: &Segment<2>, samples: &[f64]| {
        s.integrate(&StiffLinear, seg, samples, &mut |_, _| {})
    };
    assert!(matches!(
        run(&s, &seg, &[0.5, 0.2]),
        Err(OdeError::InvalidSamples { sample: 0.2 })
    ));
    assert!(matches!(
        run(&s, &seg, &[0.0]),
        Err(OdeError::InvalidSamples { .. })
    ));
    assert!(matches!(
        run(&s, &seg, &[1.5]),
        Err(OdeError::InvalidSamples { .. })
    ));
    let backwards = Segment { t_end: -1.0, ..seg };
    assert!(matches!(
        run(&s, &backwards, &[]),
        Err(OdeError::InvalidSpan { .. })
    ));
    let nan = Segment {
        y0: [f64::NAN, 0.0],
        ..seg
    };
    assert!(matches!(run(&s, &nan, &[]), Err(OdeError::NonFiniteState)));
    let mut zero_tol = s;
    zero_tol.tolerances = Tolerances::uniform(0.0, 0.0);
    assert!(matches!(
        run(&zero_tol, &seg, &[]),
        Err(OdeError::InvalidTolerance(_))
    ));
}
