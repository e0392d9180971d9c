//! The step-down and manifold protocols on the kinetic scene, where the linearised kinetic
//! model predicts their answers: near the stationary state every relaxation is
//! c e^{lambda_1 s} once the fast mode has died out, so the collapse shifts are
//! ln(c_ref/c_i)/(|lambda_1| ds/dt), and Tz/Tz_s - 1 = k (T/T_s - 1) along the slow
//! eigenvector, k = (lambda_1 + a)/(b r).

use kovacs_run::Ctx;
use kovacs_run::experiment::family::run_family;
use kovacs_run::protocol::family::{FamilyData, FamilyProtocol};
use kovacs_run::protocol::manifold::ManifoldResults;
use kovacs_run::protocol::stepdown::StepDownResults;
use kovacs_run::recorder::{Recorder, RunInfo};
use kovacs_sim::{Scene, Sim, SimPool};
use std::sync::Arc;
use tokio_util::sync::CancellationToken;

pub const NU: f64 = 643.217;
pub const GAMMA_S: f64 = 5.0;

/// (slow time 1/(|lambda_1| ds/dt), fast time 1/(|lambda_2| ds/dt)) at Gamma_s, s.
fn times(scene: &Scene) -> (f64, f64) {
    let p = &scene.kinetic;
    let th = p.linear_theory().unwrap();
    let (t_s, _) = p.stationary(p.wall_velocity(GAMMA_S, NU));
    let rate = p.s_rate(t_s);
    (1.0 / (-th.lambda1 * rate), 1.0 / (-th.lambda2 * rate))
}

/// The steady criterion of these tests: windows of 10 ms agreeing to 1e-7, a 50 ms average.
const STEADY: &str = "window = 0.01
rel_tol = 1e-7
z = 3.0
consecutive = 3
max_wait = 200.0
average = 0.05
level_cycles = 64
level_tolerance = 0.05";

fn protocol(kind: &str, gamma_0: &str, record: f64, section: &str) -> FamilyProtocol {
    protocol_with(kind, gamma_0, record, section, STEADY)
}

/// A family protocol of one realization per curve on the kinetic scene, with the `[steady]`
/// table `steady`.
pub fn protocol_with(
    kind: &str,
    gamma_0: &str,
    record: f64,
    section: &str,
    steady: &str,
) -> FamilyProtocol {
    let text = format!(
        r#"
kind = "{kind}"
name = "kinetic-{kind}"
frequency = {NU}
gamma_0 = {gamma_0}
gamma_s = {GAMMA_S}
realizations = 1
camera_fps = 1000.0
[steady]
{steady}
[relaxation]
pre = 0.005
record = {record}
{section}
"#
    );
    FamilyProtocol::from_toml(&text, "test").unwrap()
}

/// Runs the family on the simulated rig, recording to a temporary file.
pub fn run(scene: &Scene, p: FamilyProtocol, name: &str) -> (FamilyProtocol, FamilyData) {
    let path = std::env::temp_dir().join(format!("{name}-{}.mcap", std::process::id()));
    let recorder = Recorder::create(
        &path,
        &RunInfo {
            run_id: name.into(),
            protocol_name: p.name.clone(),
            protocol_toml: p.source.clone(),
            scene_name: scene.name.clone(),
            scene_toml: scene.source.clone(),
            software_version: "test".into(),
        },
    )
    .unwrap();
    let pool = Arc::new(SimPool::new(Arc::new(scene.clone()), 2, None));
    let p = Arc::new(p);
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let data = rt
        .block_on(async {
            let ctx = Ctx::new(
                p.acquisition(),
                p.seed,
                recorder.clone(),
                CancellationToken::new(),
                scene.name.clone(),
            );
            let d = run_family::<Sim, _>(pool, &ctx, &p).await;
            recorder.finish().await.unwrap();
            d
        })
        .expect("the family runs on the kinetic scene");
    let _ = std::fs::remove_file(&path);
    (Arc::try_unwrap(p).unwrap(), data)
}

#[test]
fn step_down_shifts_are_the_slow_modes_log_ratio() {
    let scene = Scene::default_kinetic();
    let (slow, fast) = times(&scene);
    let gammas = [5.1, 5.05, 5.025];
    let p = protocol(
        "step-down",
        "[5.1, 5.05, 5.025]",
        4.0 * slow,
        &format!(
            "[collapse]\nskip = {}\nfloor = 2e-4\nnoise_z = 3.0",
            10.0 * fast
        ),
    );
    let (p, data) = run(&scene, p, "stepdown-kinetic");
    let r = StepDownResults::of(&p, &scene.name, data).unwrap();
    // Stationary T scales as v0^2, so every initial deviation is (g^2 - 1)(1, r) with
    // g = Gamma_0/Gamma_s: the same direction, amplitudes in the ratio of g^2 - 1.
    let amp = |g: f64| (g / GAMMA_S).powi(2) - 1.0;
    assert_eq!(r.collapse.reference_gamma_0, 5.1);
    for (s, &g) in r.collapse.shifts.iter().zip(&gammas).skip(1) {
        let want = (amp(5.1) / amp(g)).ln() * slow;
        eprintln!(
            "Gamma_0 = {g}: t_Gamma = {:.6} s, linear theory {want:.6} s",
            s.t_gamma
        );
        assert!(
            (s.t_gamma - want).abs() < 0.03 * want,
            "Gamma_0 = {g}: t_Gamma = {} s, linear theory {want} s",
            s.t_gamma
        );
    }
    assert!(
        r.collapse.rms_after < 0.02 * r.collapse.rms_before,
        "{:?}",
        r.collapse
    );
}

#[test]
fn tz_follows_the_slow_eigenvector_after_the_transient() {
    let scene = Scene::default_kinetic();
    let (slow, fast) = times(&scene);
    let p = protocol(
        "manifold",
        "[4.9, 4.95, 5.05, 5.1]",
        2.0 * slow,
        &format!("[transient]\nskip = {}\nbins = 16", 10.0 * fast),
    );
    let (p, data) = run(&scene, p, "manifold-kinetic");
    let r = ManifoldResults::of(&p, &scene.name, data).unwrap();
    let m = &r.manifold;
    assert!(
        m.spread_after < 0.1 * m.spread_all,
        "spread {} after the transient, {} with it",
        m.spread_after,
        m.spread_all
    );
    // The universal curve's slope through the stationary state, heating and cooling points
    // together so that the quadratic term cancels.
    let (mut sxx, mut sxz) = (0.0, 0.0);
    for (x, z) in m.x.iter().zip(&m.z) {
        sxx += (x - 1.0).powi(2);
        sxz += (x - 1.0) * (z - 1.0);
    }
    let slope = sxz / sxx;
    let th = scene.kinetic.linear_theory().unwrap();
    let k = (th.lambda1 + th.a) / (th.b * th.r);
    eprintln!(
        "slope {slope:.5}, slow eigenvector {k:.5}; spread {:.2e} after, {:.2e} with the transient",
        m.spread_after, m.spread_all
    );
    // The initial states lie on slope 1 (Tz_0 = r T_0): the test tells k ~ 0.95 from it.
    assert!(
        (slope - k).abs() < 0.01 * k,
        "slope {slope}, slow eigenvector {k}"
    );
}
