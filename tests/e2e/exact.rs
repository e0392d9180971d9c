//! The protocol against exact answers: on the noiseless kinetic scene the five steps must return
//! what the scene's own two-temperature model gives when it is integrated directly, with the
//! switch to Gamma_w exactly where T crosses T_s*(Gamma_w), up to the frame grid.

use crate::common::{block_on, run_protocol};
use kovacs_run::Protocol;
use kovacs_run::protocol::config::PAPER_SIMULATION;
use kovacs_sim::kinetic::{KineticEngine, KineticParams, SolverConfig};
use kovacs_sim::{Scene, SimPool};
use std::sync::Arc;

/// What a direct integration gives for one Gamma_w.
#[derive(Debug, Clone, Copy)]
pub struct ExactHump {
    /// When the switch happened, s after the quench.
    pub t_w: f64,
    /// T at the switch, relative to T_s*: 0 for a switch at the crossing.
    pub mismatch: f64,
    pub h_min: f64,
    pub t_min: f64,
}

/// The scene's model at t = 0 in its exact steady state at `gamma_0`, integrated at rtol
/// 1e-12: the reference every exactness test starts from.
pub fn from_steady(k: &KineticParams, nu: f64, gamma_0: f64) -> KineticEngine {
    let (t0, tz0) = k.stationary(k.wall_velocity(gamma_0, nu));
    let solver = SolverConfig {
        rtol: 1e-12,
        ..SolverConfig::default()
    };
    KineticEngine::new(*k, solver, 0.0, t0, tz0).unwrap()
}

/// The scene's model from the steady state at Gamma_0, quenched to Gamma_s at t = 0 and
/// switched to Gamma_w at `switch_at`, or where T first reaches T_s*(Gamma_w) = T_s(Gamma_w);
/// sampled every microsecond, the minimum refined by a parabola.
pub fn exact_hump(
    k: &KineticParams,
    nu: f64,
    (gamma_0, gamma_s, gamma_w): (f64, f64, f64),
    record: f64,
    switch_at: Option<f64>,
) -> ExactHump {
    let v = |g: f64| k.wall_velocity(g, nu);
    let t_star = k.stationary(v(gamma_w)).0;
    let dt = 1e-6;
    // The crossing, on a fine grid and then by interpolation.
    let mut e = from_steady(k, nu, gamma_0);
    let t0 = e.temperature();
    let grid: Vec<f64> = (1..=(2.0 / dt) as usize).map(|i| i as f64 * dt).collect();
    let mut prev = (0.0, t0);
    let mut t_w = None;
    e.advance(2.0, v(gamma_s), v(gamma_s), &grid, &mut |t, temp, _| {
        if t_w.is_none() && temp <= t_star {
            let (ta, xa) = prev;
            t_w = Some(ta + (xa - t_star) / (xa - temp) * (t - ta));
        }
        prev = (t, temp);
    })
    .unwrap();
    let t_w = switch_at.unwrap_or_else(|| t_w.expect("the relaxation crosses T_s*"));
    // The Kovacs run: the same quench, switched at t_w.
    let mut e = from_steady(k, nu, gamma_0);
    e.advance(t_w, v(gamma_s), v(gamma_s), &[], &mut |_, _, _| {})
        .unwrap();
    let mismatch = e.temperature() / t_star - 1.0;
    let grid: Vec<f64> = (1..=(record / dt) as usize)
        .map(|i| t_w + i as f64 * dt)
        .collect();
    let mut h = Vec::with_capacity(grid.len());
    e.advance(
        t_w + record,
        v(gamma_w),
        v(gamma_w),
        &grid,
        &mut |_, temp, _| h.push(temp / t_star - 1.0),
    )
    .unwrap();
    let i = (1..h.len() - 1)
        .min_by(|&a, &b| h[a].total_cmp(&h[b]))
        .unwrap();
    let (a, b, c) = (h[i - 1], h[i], h[i + 1]);
    let shift = 0.5 * (a - c) / (a - 2.0 * b + c);
    ExactHump {
        t_w,
        mismatch,
        h_min: b - 0.25 * (a - c) * shift,
        t_min: (i as f64 + 1.0 + shift) * dt,
    }
}

/// The paper's simulation protocol with one realization (the scene is noiseless, so every
/// realization is the same) and no bootstrap.
fn protocol() -> Protocol {
    let text = PAPER_SIMULATION.replace("realizations = 100", "realizations = 1")
        + "\n[bootstrap]\nresamples = 0\n";
    Protocol::from_toml(&text, "exact").unwrap()
}

#[test]
fn the_humps_on_the_noiseless_scene_are_the_models_own() {
    let p = protocol();
    let scene = Scene::default_kinetic();
    assert_eq!(scene.camera.temperature_noise, 0.0, "a noiseless scene");
    let pool = Arc::new(SimPool::new(Arc::new(scene.clone()), 2, None));
    let (outcome, _) = block_on(run_protocol::<kovacs_sim::Sim, _>(
        pool,
        &p,
        &scene,
        &scene.name,
        "exact.mcap",
    ));
    let results = outcome.unwrap();
    let frame = 1.0 / p.camera_fps.value();
    for st in &results.steady {
        let v = scene.kinetic.wall_velocity(st.gamma, p.frequency.value());
        let exact = scene.kinetic.stationary(v).0;
        eprintln!(
            "steady {} at {}: {:.6e} exact {:.6e} ({:+.2e})",
            st.role,
            st.gamma,
            st.temperature,
            exact,
            st.temperature / exact - 1.0
        );
    }
    for row in &results.kovacs {
        let exact = exact_hump(
            &scene.kinetic,
            p.frequency.value(),
            (p.gamma_0.value(), p.gamma_s.value(), row.gamma_w),
            p.kovacs.record,
            None,
        );
        let rel = row.h_min / exact.h_min - 1.0;
        eprintln!(
            "Gamma_w = {:5.2}: H_min {:.6e} exact {:.6e} ({:+.3} %), t_min {:.5} exact {:.5}, \
             t_w {:.5} exact {:.5}, T at switch {:+.2e}",
            row.gamma_w,
            row.h_min,
            exact.h_min,
            100.0 * rel,
            row.t_min,
            exact.t_min,
            row.t_w,
            exact.t_w,
            row.switch_mismatch
        );
        assert!(
            rel.abs() < 2e-3,
            "Gamma_w = {}: H_min off by {rel:+.2e}",
            row.gamma_w
        );
        assert!(
            (row.t_min - exact.t_min).abs() < frame,
            "Gamma_w = {}",
            row.gamma_w
        );
        assert!(
            (row.t_w - exact.t_w).abs() < frame,
            "Gamma_w = {}",
            row.gamma_w
        );
    }
}

/// A controller that changes the amplitude only once per drive cycle: quench and switch land
/// on refresh instants, the switch up to a cycle off the crossing, T at the switch misses
/// T_s*, and the hump must still be the one of the actual switch, located in the scope trace.
#[test]
fn with_a_per_cycle_refresh_the_hump_is_the_actual_switchs() {
    let text = PAPER_SIMULATION
        .replace("realizations = 100", "realizations = 1")
        .replace(
            "gamma_w = [11.5, 10.5, 9.5, 8.5, 7.5, 6.5, 5.5]",
            "gamma_w = [11.5, 8.5]",
        )
        + "\n[bootstrap]\nresamples = 0\n";
    let p = Protocol::from_toml(&text, "refresh").unwrap();
    let mut scene = Scene::default_kinetic();
    scene.shaker.refresh_cycles = 1;
    let pool = Arc::new(SimPool::new(Arc::new(scene.clone()), 2, None));
    let (outcome, _) = block_on(run_protocol::<kovacs_sim::Sim, _>(
        pool,
        &p,
        &scene,
        &scene.name,
        "exact-refresh.mcap",
    ));
    let results = outcome.unwrap();
    let (nu, frame) = (p.frequency.value(), 1.0 / p.camera_fps.value());
    let mut late = 0.0f64;
    for row in &results.kovacs {
        let levels = (p.gamma_0.value(), p.gamma_s.value(), row.gamma_w);
        let crossing = exact_hump(&scene.kinetic, nu, levels, p.kovacs.record, None);
        let actual = exact_hump(
            &scene.kinetic,
            nu,
            levels,
            p.kovacs.record,
            Some(row.t_w_located),
        );
        eprintln!(
            "Gamma_w = {:5.2}: switched {:+.1} us off the crossing, T at switch {:+.3e} \
             (exact {:+.3e}); H_min {:.6e}, exact for that switch {:.6e}",
            row.gamma_w,
            1e6 * (row.t_w_located - crossing.t_w),
            row.switch_mismatch,
            actual.mismatch,
            row.h_min,
            actual.h_min
        );
        // Quench and switch each wait for a refresh: the span between them is off by up to a
        // cycle either way.
        let moved = row.t_w_located - crossing.t_w;
        assert!(moved.abs() <= 1.0 / nu + 1e-6, "{moved}");
        late = late.max(moved.abs());
        assert!(
            (row.switch_mismatch - actual.mismatch).abs() < 2e-5,
            "{row:?}"
        );
        assert!((row.h_min / actual.h_min - 1.0).abs() < 2e-3, "{row:?}");
        assert!((row.t_min - actual.t_min).abs() < frame, "{row:?}");
    }
    assert!(late > 0.05 / nu, "the refresh moved a switch ({late} s)");
}

/// The protocol's error against the direct integration as a function of the frame rate, and
/// what a run costs: a table for BENCHMARKS.md, not a check (`cargo test --release -p
/// kovacs-tests --test e2e -- --ignored frame_rate --nocapture`).
#[test]
#[ignore]
fn frame_rate_table() {
    let scene = Scene::default_kinetic();
    println!(
        "| fps | max abs rel. error of H_min | Gamma_w there | max t_min error (s) | max t_w error (s) | wall s |"
    );
    println!("|---:|---:|---:|---:|---:|---:|");
    for fps in [250.0, 500.0, 1000.0, 2000.0] {
        let text = PAPER_SIMULATION
            .replace("realizations = 100", "realizations = 1")
            .replace("camera_fps = 1000.0", &format!("camera_fps = {fps:.1}"))
            + "\n[bootstrap]\nresamples = 0\n";
        let p = Protocol::from_toml(&text, "fps").unwrap();
        let pool = Arc::new(SimPool::new(Arc::new(scene.clone()), 2, None));
        let start = std::time::Instant::now();
        let (outcome, _) = block_on(run_protocol::<kovacs_sim::Sim, _>(
            pool,
            &p,
            &scene,
            &scene.name,
            &format!("fps-{fps}.mcap"),
        ));
        let wall = start.elapsed().as_secs_f64();
        let results = outcome.unwrap();
        let (mut worst, mut at, mut dt_min, mut dt_w) = (0.0f64, 0.0, 0.0f64, 0.0f64);
        for row in &results.kovacs {
            let exact = exact_hump(
                &scene.kinetic,
                p.frequency.value(),
                (p.gamma_0.value(), p.gamma_s.value(), row.gamma_w),
                p.kovacs.record,
                None,
            );
            let rel = (row.h_min / exact.h_min - 1.0).abs();
            if rel > worst {
                (worst, at) = (rel, row.gamma_w);
            }
            dt_min = dt_min.max((row.t_min - exact.t_min).abs());
            dt_w = dt_w.max((row.t_w - exact.t_w).abs());
        }
        println!("| {fps} | {worst:.2e} | {at} | {dt_min:.1e} | {dt_w:.1e} | {wall:.2} |");
    }
}
