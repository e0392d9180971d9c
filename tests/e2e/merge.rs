//! A run split into slices of realizations (two phases, two merges) gives exactly the results
//! of one machine with the same seeds, and the merges refuse parts that do not make a run.

use crate::common::{block_on, recorder, temp_path};
use kovacs_run::experiment::kovacs::run_kovacs;
use kovacs_run::results::Results;
use kovacs_run::scaleout::{
    self, KovacsPart, Origin, Plan, RelaxationPart, ScaleoutError, kovacs_phase, relaxation_phase,
};
use kovacs_run::{Ctx, Protocol};
use kovacs_sim::{Scene, Sim, SimPool};
use std::sync::Arc;
use tokio_util::sync::CancellationToken;

const N: u32 = 6;

fn protocol() -> Protocol {
    let text = format!(
        r#"
name = "merge-test"
frequency = 643.217
gamma_0 = 12.5
gamma_s = 5.0
gamma_w = [10.5, 8.5]
realizations = {N}
camera_fps = 1000.0
seed = 11

[steady]
window = 0.05
rel_tol = 3e-3
z = 3.0
consecutive = 2
max_wait = 20.0
average = 0.1
level_cycles = 64
level_tolerance = 0.05

[relaxation]
pre = 0.02
record = 0.6

[kovacs]
record = 0.3

[bootstrap]
resamples = 100
"#
    );
    Protocol::from_toml(&text, "merge-test").unwrap()
}

fn scene() -> Scene {
    Scene::load(
        &std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../sim-backend/scenes/kinetic-tracked.toml"),
    )
    .unwrap()
}

fn ctx(p: &Protocol, scene: &Scene, name: &str) -> (Ctx, kovacs_run::recorder::Recorder) {
    let rec = recorder(&temp_path(name), p, scene);
    let ctx = Ctx::new(
        p.acquisition(),
        p.seed,
        rec.clone(),
        CancellationToken::new(),
        scene.name.clone(),
    );
    (ctx, rec)
}

fn pool(scene: &Scene, jobs: usize) -> Arc<SimPool> {
    Arc::new(SimPool::new(Arc::new(scene.clone()), jobs, None))
}

/// Through JSON, as the files between the phases carry them.
macro_rules! via_file {
    ($x:expr, $t:ty) => {
        serde_json::from_slice::<$t>(&serde_json::to_vec($x).unwrap()).unwrap()
    };
}

fn comparable(r: &Results) -> String {
    let mut v = serde_json::to_value(r).unwrap();
    v["run_id"] = "".into();
    v["mcap"] = "".into();
    serde_json::to_string(&v).unwrap()
}

struct Split {
    plan: Plan,
    kovacs: Vec<KovacsPart>,
}

/// Phase 1 on `slices_1`, merge, phase 2 on `slices_2`, each slice on its own pool.
fn split_run(
    tag: &str,
    p: &Protocol,
    scene: &Scene,
    slices_1: &[(u32, u32)],
    slices_2: &[(u32, u32)],
) -> Split {
    let origin = Origin::new(p, &scene.name, &scene.source);
    block_on(async {
        let mut parts: Vec<RelaxationPart> = Vec::new();
        for (i, &(a, b)) in slices_1.iter().enumerate() {
            let (c, rec) = ctx(p, scene, &format!("merge-{tag}-relax-{a}-{b}.mcap"));
            let part =
                relaxation_phase::<Sim, _>(pool(scene, 1 + i % 3), c, p, origin.clone(), a..b)
                    .await
                    .unwrap();
            rec.finish().await.unwrap();
            assert_eq!(
                part.steady.is_some(),
                a == 0,
                "steps 1-2 in the slice of realization 0 only"
            );
            parts.push(via_file!(&part, RelaxationPart));
        }
        parts.reverse();
        let plan = via_file!(&scaleout::merge_relaxation(parts).unwrap(), Plan);
        let mut kovacs = Vec::new();
        for (i, &(a, b)) in slices_2.iter().enumerate() {
            let (c, rec) = ctx(p, scene, &format!("merge-{tag}-kovacs-{a}-{b}.mcap"));
            let (_, _, waiting) = plan.unpack().unwrap();
            let part = kovacs_phase::<Sim, _>(pool(scene, 1 + i % 2), c, p, &plan, &waiting, a..b)
                .await
                .unwrap();
            rec.finish().await.unwrap();
            kovacs.push(via_file!(&part, KovacsPart));
        }
        Split { plan, kovacs }
    })
}

#[test]
fn merged_slices_equal_one_machine_bit_for_bit() {
    let (p, scene) = (protocol(), scene());
    let single = block_on(async {
        let (c, rec) = ctx(&p, &scene, "merge-single.mcap");
        let r = run_kovacs::<Sim, _>(pool(&scene, 2), c, &p).await.unwrap();
        rec.finish().await.unwrap();
        r
    });
    let split = split_run(
        "equal",
        &p,
        &scene,
        &[(0, 1), (1, 4), (4, 6)],
        &[(0, 2), (2, 3), (3, 6)],
    );
    let mut parts = split.kovacs.clone();
    parts.swap(0, 2);
    let merged = scaleout::merge_kovacs(&split.plan, parts).unwrap();
    assert_eq!(comparable(&merged), comparable(&single));
    assert_eq!(merged.kovacs.len(), 2);

    // The realizations differ (frame noise), so the equality above is one of order and seeds,
    // not of identical series: the hump has a spread, and the bootstrap sees it.
    let k = &merged.kovacs[0];
    let boot = k.bootstrap.as_ref().unwrap().h_min.unwrap();
    assert!(k.h_min_err > 0.0 && boot.stderr > 0.0, "{k:?}");
    assert!(boot.lo68 <= boot.hi68);

    // The bootstrap error of a mean is the standard error times sqrt((n - 1)/n): check it on
    // the relaxation's T(t), averaged over the record to beat the resampling noise.
    let t = &merged.curves.relaxation["T"];
    let band = merged.curves.relaxation_t_bootstrap.as_ref().unwrap();
    let shrink = (f64::from(N - 1) / f64::from(N)).sqrt();
    let ratios: Vec<f64> = t
        .stderr
        .iter()
        .zip(&band.stderr)
        .filter(|(s, b)| **s > 0.0 && b.is_finite())
        .map(|(s, b)| b / (s * shrink))
        .collect();
    let mean = ratios.iter().sum::<f64>() / ratios.len() as f64;
    assert!(
        ratios.len() > 100 && (mean - 1.0).abs() < 0.1,
        "{mean} over {}",
        ratios.len()
    );
}

#[test]
fn merges_refuse_parts_that_do_not_make_a_run() {
    let (p, scene) = (protocol(), scene());
    let split = split_run("refuse", &p, &scene, &[(0, 3), (3, 6)], &[(0, 3), (3, 6)]);
    // A slice missing.
    let e = scaleout::merge_kovacs(&split.plan, split.kovacs[..1].to_vec()).unwrap_err();
    assert!(matches!(e, ScaleoutError::Coverage { .. }), "{e}");
    // A slice twice.
    let twice = vec![
        split.kovacs[0].clone(),
        split.kovacs[0].clone(),
        split.kovacs[1].clone(),
    ];
    assert!(scaleout::merge_kovacs(&split.plan, twice).is_err());
    // A plan altered after the parts ran from it.
    let mut other = split.plan.clone();
    other.relaxation.swap(0, 1);
    other.digest = "0".repeat(16);
    let e = scaleout::merge_kovacs(&other, split.kovacs.clone()).unwrap_err();
    assert!(matches!(e, ScaleoutError::Mismatch { .. }), "{e}");
}
