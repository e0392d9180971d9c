//! The step-down and manifold experiments against exact answers: on the noiseless kinetic
//! scene every averaged curve is the scene's model integrated directly from the exact steady
//! state at its Gamma_0, and the collapse's shifts and the universal Tz(T) are those of the
//! exact curves.

use crate::exact::from_steady;
use crate::family_kinetic::{GAMMA_S, NU, protocol_with, run};
use kovacs_run::analysis::AveragedCurve;
use kovacs_run::protocol::manifold::manifold;
use kovacs_run::protocol::stepdown::collapse;
use kovacs_sim::Scene;

/// Windows of 0.1 s agreeing to 1e-6 and a 0.5 s average: the steady values to 1e-6.
const STEADY: &str = "window = 0.1
rel_tol = 1e-6
z = 3.0
consecutive = 3
max_wait = 60.0
average = 0.5
level_cycles = 64
level_tolerance = 0.05";

/// The exact (T, Tz) curves of the relaxation from `gamma_0`, on the grid of `like`.
fn exact_curves(
    scene: &Scene,
    gamma_0: f64,
    like: &AveragedCurve,
) -> (AveragedCurve, AveragedCurve) {
    let k = scene.kinetic;
    let v = |g: f64| k.wall_velocity(g, NU);
    let mut e = from_steady(&k, NU, gamma_0);
    let (t0, tz0) = (e.temperature(), e.tz());
    let after: Vec<f64> = like.t.iter().copied().filter(|&t| t > 0.0).collect();
    let (mut temp, mut tz): (Vec<f64>, Vec<f64>) = like
        .t
        .iter()
        .filter(|&&t| t <= 0.0)
        .map(|_| (t0, tz0))
        .unzip();
    let end = *after.last().unwrap();
    e.advance(end, v(GAMMA_S), v(GAMMA_S), &after, &mut |_, x, z| {
        temp.push(x);
        tz.push(z);
    })
    .unwrap();
    let curve = |mean: Vec<f64>| AveragedCurve {
        t: like.t.clone(),
        stderr: vec![0.0; mean.len()],
        count: vec![1; mean.len()],
        mean,
    };
    (curve(temp), curve(tz))
}

/// The largest relative difference of two curves on one grid from `from` seconds on.
fn worst(a: &AveragedCurve, b: &AveragedCurve, from: f64) -> f64 {
    a.t.iter()
        .zip(a.mean.iter().zip(&b.mean))
        .filter(|(t, _)| **t >= from)
        .map(|(_, (x, y))| (x / y - 1.0).abs())
        .fold(0.0, f64::max)
}

#[test]
fn step_down_curves_and_shifts_are_the_models_own() {
    let scene = Scene::default_kinetic();
    let (p, data) = run(
        &scene,
        protocol_with(
            "step-down",
            "[12.5, 10.5, 8.5]",
            0.6,
            "[collapse]\nskip = 0.02\nfloor = 0.05\nnoise_z = 3.0",
            STEADY,
        ),
        "exact-step-down",
    );
    let t_s = scene
        .kinetic
        .stationary(scene.kinetic.wall_velocity(GAMMA_S, NU))
        .0;
    assert!((data.steady_s.temperature / t_s - 1.0).abs() < 1e-6);
    let mut exact = Vec::new();
    for c in &data.curves {
        let measured = &c.curves["T"];
        let (t, tz) = exact_curves(&scene, c.gamma_0, measured);
        // Away from the quench's kink in slope (the cubics between frames span it for two
        // frames), the measured curves are the model's, to within the prepared steady
        // state's own accuracy (the criterion stops within about 1e-5 of it).
        let (et, etz) = (worst(measured, &t, 3e-3), worst(&c.curves["Tz"], &tz, 3e-3));
        eprintln!(
            "Gamma_0 = {}: T within {et:.1e}, Tz within {etz:.1e}",
            c.gamma_0
        );
        assert!(et < 5e-5 && etz < 5e-5, "Gamma_0 = {}", c.gamma_0);
        exact.push((c.gamma_0, t));
    }
    let measured: Vec<(f64, &AveragedCurve)> = data
        .curves
        .iter()
        .map(|c| (c.gamma_0, &c.curves["T"]))
        .collect();
    let ours = collapse(&measured, data.steady_s.temperature, 0.0, &p.collapse).unwrap();
    let refs: Vec<(f64, &AveragedCurve)> = exact.iter().map(|(g, c)| (*g, c)).collect();
    let theirs = collapse(&refs, t_s, 0.0, &p.collapse).unwrap();
    for (a, b) in ours.shifts.iter().zip(&theirs.shifts) {
        eprintln!(
            "Gamma_0 = {}: t_Gamma {:.6e}, exact {:.6e}",
            a.gamma_0, a.t_gamma, b.t_gamma
        );
        assert!((a.t_gamma - b.t_gamma).abs() < 1e-5, "{a:?} against {b:?}");
    }
}

#[test]
fn manifold_curves_are_the_models_own() {
    let scene = Scene::default_kinetic();
    let (p, data) = run(
        &scene,
        protocol_with(
            "manifold",
            "[12.5, 8.5, 2.5]",
            0.6,
            "[transient]\nskip = 0.02\nbins = 20",
            STEADY,
        ),
        "exact-manifold",
    );
    let k = scene.kinetic;
    let (t_s, tz_s) = k.stationary(k.wall_velocity(GAMMA_S, NU));
    let mut exact = Vec::new();
    for c in &data.curves {
        let (t, tz) = exact_curves(&scene, c.gamma_0, &c.curves["T"]);
        let (et, etz) = (
            worst(&c.curves["T"], &t, 3e-3),
            worst(&c.curves["Tz"], &tz, 3e-3),
        );
        eprintln!(
            "Gamma_0 = {}: T within {et:.1e}, Tz within {etz:.1e}",
            c.gamma_0
        );
        assert!(et < 5e-5 && etz < 5e-5, "Gamma_0 = {}", c.gamma_0);
        exact.push((t, tz));
    }
    let measured: Vec<(&AveragedCurve, &AveragedCurve)> = data
        .curves
        .iter()
        .map(|c| (&c.curves["T"], &c.curves["Tz"]))
        .collect();
    let steady = data.steady_s;
    let ours = manifold(
        &measured,
        steady.temperature,
        steady.tz.unwrap(),
        &p.transient,
    )
    .unwrap();
    let refs: Vec<(&AveragedCurve, &AveragedCurve)> = exact.iter().map(|(a, b)| (a, b)).collect();
    let theirs = manifold(&refs, t_s, tz_s, &p.transient).unwrap();
    assert_eq!(ours.x.len(), theirs.x.len());
    for ((x, z), (xe, ze)) in ours
        .x
        .iter()
        .zip(&ours.z)
        .zip(theirs.x.iter().zip(&theirs.z))
    {
        assert!(
            (x / xe - 1.0).abs() < 5e-5 && (z / ze - 1.0).abs() < 5e-5,
            "({x}, {z}) against ({xe}, {ze})"
        );
    }
}
