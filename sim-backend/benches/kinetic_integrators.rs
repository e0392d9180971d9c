//! Speed against error of the kinetic model's two integrators; prints the Markdown tables of
//! `BENCHMARKS.md`.
//!
//! ```text
//! cargo bench -p kovacs-sim --bench kinetic_integrators
//! ```
//!
//! Three workloads, all at the paper's simulation parameters unless stated:
//!
//! 1. **Small quench**: start at `T = T_s`, `T_z = T_z,s (1 − 1e-5)` (Γ = 5) and measure the hump
//!    minimum `H_min` against the linear theory's closed form. The theory is exact only to
//!    first order in the quench, so the error saturates at the nonlinear correction (printed
//!    under the table).
//! 2. **Kovacs protocol**: stationary at Γ = 12.5, quench to Γ = 5, switch to Γ_w = 8.5 when `T`
//!    reaches `T_s(8.5)`; `H_min` against a Rosenbrock run at rtol 1e-13, and the worst relative
//!    error of the sampled `T(t)` curve (2500 samples through both segments) against the same
//!    reference.
//! 3. **Stiff cases** (α = 0.99999; ε = 0.001): relaxation after a 2× temperature quench over
//!    20 slow relaxation times, where `λ₂/λ₁ ≈ 10⁵`.
//!
//! Times are the best of several repeats (wall clock, one thread).

use std::time::{Duration, Instant};

use kovacs_sim::kinetic::{KineticEngine, KineticParams, Method, SolverConfig, SolverStats};

/// The MD simulations' drive frequency (paper, Fig. 3b).
const FREQ: f64 = 643.217;
const METHODS: [Method; 2] = [Method::Rosenbrock, Method::DormandPrince];
const SWEEP: [f64; 9] = [1e-3, 1e-4, 1e-5, 1e-6, 1e-7, 1e-8, 1e-9, 1e-10, 1e-11];

fn config(method: Method, rtol: f64) -> SolverConfig {
    SolverConfig {
        method,
        rtol,
        max_steps: 50_000_000,
    }
}

fn rel(a: f64, b: f64) -> f64 {
    ((a - b) / b).abs()
}

/// Runs `f` until 0.3 s have passed (at least 3, at most 20 times); the best time.
fn best_time<R>(mut f: impl FnMut() -> R) -> (R, Duration) {
    let start = Instant::now();
    let mut best = Duration::MAX;
    let mut runs = 0;
    loop {
        let t = Instant::now();
        let r = std::hint::black_box(f());
        best = best.min(t.elapsed());
        runs += 1;
        if runs >= 20 || (runs >= 3 && start.elapsed() > Duration::from_millis(300)) {
            return (r, best);
        }
    }
}

fn fmt_time(d: Duration) -> String {
    let us = d.as_secs_f64() * 1e6;
    if us < 1000.0 {
        format!("{us:.0} µs")
    } else if us < 1e6 {
        format!("{:.2} ms", us / 1e3)
    } else {
        format!("{:.2} s", us / 1e6)
    }
}

/// The minimum of equally spaced samples, refined by the parabola through the lowest sample
/// and its neighbours; `None` if the minimum sits at the window's edge.
fn minimum(points: &[(f64, f64)]) -> Option<(f64, f64)> {
    let i = (0..points.len()).min_by(|&i, &j| points[i].1.total_cmp(&points[j].1))?;
    if i == 0 || i + 1 == points.len() {
        return None;
    }
    let ((x0, y0), (x1, y1), (_, y2)) = (points[i - 1], points[i], points[i + 1]);
    let curv = y0 - 2.0 * y1 + y2;
    Some((
        x1 + (x1 - x0) * (y0 - y2) / (2.0 * curv),
        y1 - (y0 - y2).powi(2) / (8.0 * curv),
    ))
}

fn grid(t0: f64, t1: f64, n: u32) -> Vec<f64> {
    (1..=n)
        .map(|i| t0 + (t1 - t0) * f64::from(i) / f64::from(n))
        .collect()
}

struct Run {
    h_min: f64,
    curve: Vec<f64>,
    stats: SolverStats,
}

/// Workload 1: the small quench; `H_min` in units of the stationary temperature.
fn small_quench(solver: SolverConfig) -> Run {
    let p = KineticParams::default();
    let th = p.linear_theory().unwrap();
    let v0 = p.wall_velocity(5.0, FREQ);
    let (t_s, tz_s) = p.stationary(v0);
    let rate = p.s_rate(t_s);
    let mut e = KineticEngine::new(p, solver, 0.0, t_s, tz_s * (1.0 - 1e-5)).unwrap();
    let times = grid(0.0, 3.0 * th.s_min / rate, 3000);
    let mut pts = Vec::with_capacity(times.len());
    e.advance(*times.last().unwrap(), v0, v0, &times, &mut |t, temp, _| {
        pts.push((t * rate, temp / t_s - 1.0));
    })
    .unwrap();
    Run {
        h_min: minimum(&pts).expect("minimum inside the window").1,
        curve: pts.iter().map(|p| p.1).collect(),
        stats: e.stats(),
    }
}

/// The Kovacs protocol's drive and timing.
struct Protocol {
    params: KineticParams,
    t_w: f64,
    window: f64,
}

impl Protocol {
    fn new() -> Self {
        let params = KineticParams::default();
        let th = params.linear_theory().unwrap();
        let (t_target, _) = params.stationary(params.wall_velocity(8.5, FREQ));
        // t_w: where T(t) = T_s(8.5) on the quench to Γ = 5, by bisection on reference runs.
        let reference = config(Method::Rosenbrock, 1e-13);
        let temperature_at = |t: f64| {
            let (t0, tz0) = params.stationary(params.wall_velocity(12.5, FREQ));
            let mut e = KineticEngine::new(params, reference, 0.0, t0, tz0).unwrap();
            let v = params.wall_velocity(5.0, FREQ);
            e.advance(t, v, v, &[], &mut |_, _, _| {}).unwrap();
            e.temperature()
        };
        let (mut lo, mut hi) = (0.0, 1e-3);
        while temperature_at(hi) > t_target {
            (lo, hi) = (hi, 2.0 * hi);
        }
        for _ in 0..60 {
            let mid = 0.5 * (lo + hi);
            if temperature_at(mid) > t_target {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        Self {
            params,
            t_w: 0.5 * (lo + hi),
            window: 4.0 * th.s_min / params.s_rate(t_target),
        }
    }

    fn run(&self, solver: SolverConfig) -> Run {
        let p = self.params;
        let v = |g| p.wall_velocity(g, FREQ);
        let (t0, tz0) = p.stationary(v(12.5));
        let (t_w_s, _) = p.stationary(v(8.5));
        let rate = p.s_rate(t_w_s);
        let mut e = KineticEngine::new(p, solver, 0.0, t0, tz0).unwrap();
        let cooling = grid(0.0, self.t_w, 500);
        let hump = grid(self.t_w, self.t_w + self.window, 2000);
        let mut curve = Vec::with_capacity(cooling.len() + hump.len());
        e.advance(self.t_w, v(5.0), v(5.0), &cooling, &mut |_, temp, _| {
            curve.push(temp / t_w_s - 1.0);
        })
        .unwrap();
        let mut pts = Vec::with_capacity(hump.len());
        e.advance(
            self.t_w + self.window,
            v(8.5),
            v(8.5),
            &hump,
            &mut |t, temp, _| {
                pts.push(((t - self.t_w) * rate, temp / t_w_s - 1.0));
                curve.push(temp / t_w_s - 1.0);
            },
        )
        .unwrap();
        Run {
            h_min: minimum(&pts).expect("minimum inside the window").1,
            curve,
            stats: e.stats(),
        }
    }
}

/// Workload 3: relaxation after a 2× quench; the final relative distance from `T_s`.
fn stiff_relaxation(p: KineticParams, solver: SolverConfig) -> (f64, SolverStats) {
    let th = p.linear_theory().unwrap();
    let v0 = p.wall_velocity(5.0, FREQ);
    let (t_s, tz_s) = p.stationary(v0);
    let mut e = KineticEngine::new(p, solver, 0.0, 2.0 * t_s, 2.0 * tz_s).unwrap();
    let t_end = 20.0 / (-th.lambda1 * p.s_rate(t_s));
    e.advance(t_end, v0, v0, &[], &mut |_, _, _| {}).unwrap();
    (rel(e.temperature(), t_s), e.stats())
}

fn curve_error(a: &[f64], b: &[f64]) -> f64 {
    // Curves are H = T/T_s − 1; compare T itself.
    a.iter()
        .zip(b)
        .map(|(x, y)| rel(1.0 + x, 1.0 + y))
        .fold(0.0, f64::max)
}

fn sweep_table(title: &str, what: &str, mut run: impl FnMut(SolverConfig) -> Run, h_ref: f64) {
    let reference = run(config(Method::Rosenbrock, 1e-13));
    println!("### {title}\n");
    println!(
        "| method | rtol | steps | rejected | rhs evals | LU | time | rel. error of H_min ({what}) | max rel. error of T(t) samples |"
    );
    println!("|---|---:|---:|---:|---:|---:|---:|---:|---:|");
    for method in METHODS {
        for rtol in SWEEP {
            let (r, time) = best_time(|| run(config(method, rtol)));
            println!(
                "| {method} | {rtol:.0e} | {} | {} | {} | {} | {} | {:.1e} | {:.1e} |",
                r.stats.steps,
                r.stats.rejected,
                r.stats.rhs_evals,
                r.stats.lu_decompositions,
                fmt_time(time),
                rel(r.h_min, h_ref),
                curve_error(&r.curve, &reference.curve),
            );
        }
    }
    println!();
}

fn main() {
    let started = Instant::now();
    println!("## Kinetic integrator: speed against error\n");

    let p = KineticParams::default();
    let th = p.linear_theory().unwrap();
    let h_lin = th.hump_min(th.initial_slope(th.r * (1.0 - 1e-5)));
    let tight = small_quench(config(Method::Rosenbrock, 1e-13)).h_min;
    sweep_table(
        "Small quench (T_z 1e-5 below stationary), against the linear theory",
        "vs linear theory",
        small_quench,
        h_lin,
    );
    println!(
        "Linear theory: H_min = {h_lin:.6e} at s_min = {:.4}; the nonlinear model at rtol 1e-13 gives \
         {tight:.6e}, a relative difference of {:.1e}: the floor of the error column. The curve \
         error is against that rtol-1e-13 run.\n",
        th.s_min,
        rel(tight, h_lin),
    );

    let protocol = Protocol::new();
    let h_ref = protocol.run(config(Method::Rosenbrock, 1e-13)).h_min;
    sweep_table(
        "Kovacs protocol (Γ 12.5 → 5, switch to Γ_w = 8.5 at T = T_s(8.5)), against rtol 1e-13",
        "vs reference",
        |c| protocol.run(c),
        h_ref,
    );
    println!(
        "Reference: t_w = {:.6e} s, H_min = {h_ref:.6e}. Samples: 500 on the quench, 2000 over \
         {:.4e} s after the switch.\n",
        protocol.t_w, protocol.window,
    );

    println!("### Stiff cases: relaxation after a 2× temperature quench, 20 slow times\n");
    println!(
        "| case | λ₂/λ₁ | method | rtol | steps | rejected | rhs evals | LU | time | rel. distance from T_s at the end |"
    );
    println!("|---|---:|---|---:|---:|---:|---:|---:|---:|---:|");
    for (name, params) in [
        (
            "α = 0.99999, ε = 1",
            KineticParams {
                alpha: 0.99999,
                ..Default::default()
            },
        ),
        (
            "α = 0.95, ε = 0.001",
            KineticParams {
                h_over_sigma: 1.001,
                ..Default::default()
            },
        ),
    ] {
        let th = params.linear_theory().unwrap();
        for method in METHODS {
            for rtol in [1e-6, 1e-8, 1e-10] {
                let ((err, stats), time) =
                    best_time(|| stiff_relaxation(params, config(method, rtol)));
                println!(
                    "| {name} | {:.2e} | {method} | {rtol:.0e} | {} | {} | {} | {} | {} | {err:.1e} |",
                    th.lambda2 / th.lambda1,
                    stats.steps,
                    stats.rejected,
                    stats.rhs_evals,
                    stats.lu_decompositions,
                    fmt_time(time),
                );
            }
        }
    }
    println!(
        "\n(e^-20 ≈ 2e-9 of the initial deviation remains after 20 slow times: the last column's floor.)\n"
    );
    eprintln!("bench took {:.1} s", started.elapsed().as_secs_f64());
}
