//! The whole five-step protocol on the MD scene: spheres between vibrating plates, a camera
//! that sees their positions, temperatures from frame differences as in the lab, and the exact
//! moments recorded beside them so that the frame-difference bias is measured.

use crate::common::{block_on, run_protocol};
use kovacs_run::protocol::Protocol;
use kovacs_sim::{Scene, Sim, SimPool};
use std::sync::Arc;

/// The cheapest protocol the MD scene can answer: one Gamma_w, two realizations, windows long
/// enough that 64 spheres' temperature fluctuations do not pass for drifts.
const MD_SMOKE: &str = include_str!("md_smoke.toml");

/// Runs MD_SMOKE on `scene`; returns the results and the mean bias of the measured T against
/// the exact one over the recorded clips.
fn run_on(scene: Scene, file: &str) -> (kovacs_run::results::Results, f64) {
    let protocol = Protocol::from_toml(MD_SMOKE, "md-smoke").unwrap();
    let pool = Arc::new(SimPool::new(Arc::new(scene.clone()), 2, None));
    let (outcome, mcap) = block_on(run_protocol::<Sim, _>(
        pool,
        &protocol,
        &scene,
        &scene.name,
        file,
    ));
    let results = outcome.expect("the protocol runs to its end on the MD scene");

    // Steady states: hotter at the stronger drive, in the kinetic regime's order of magnitude
    // (T of order m (A omega)^2).
    let t_of = |role: &str| {
        results
            .steady
            .iter()
            .find(|s| s.role == role)
            .unwrap()
            .temperature
    };
    let (t0, ts) = (t_of("gamma_0"), t_of("gamma_s"));
    assert!(t0 > 1.5 * ts, "T_0 = {t0:e}, T_s = {ts:e}");
    let w = &results.waiting_times[0];
    assert!(
        w.t_s_star > ts && w.t_s_star < t0,
        "T_s*(8.5) = {:e} between T_s and T_0",
        w.t_s_star
    );
    assert!(w.t_w > 0.0 && w.t_w < 1.0, "t_w = {}", w.t_w);
    let k = &results.kovacs[0];
    assert_eq!(k.realizations, 2);
    assert!(k.h_min.is_finite() && k.t_min.is_finite());

    // The camera's frames were positions: the recording holds the exact moments beside the
    // frame-difference ones, and their bias is small (1 ms is short against the mean free
    // time) and negative (collisions within the interval shorten the displacement).
    let bytes = std::fs::read(&mcap).unwrap();
    let mut biases = Vec::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        if m.channel.topic == "/camera/exact" {
            let v: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
            let measured = v["measured"].as_array().unwrap();
            let exact = v["exact"].as_array().unwrap();
            assert_eq!(measured.len(), exact.len());
            assert!(!measured.is_empty());
            biases.push(v["bias"].as_f64().unwrap());
        }
    }
    assert!(!biases.is_empty(), "no /camera/exact messages");
    let mean = biases.iter().sum::<f64>() / biases.len() as f64;
    eprintln!(
        "{}: T bias over {} clips: mean {mean:.3e}",
        scene.name,
        biases.len()
    );
    (results, mean)
}

#[test]
fn the_five_steps_run_on_particles_with_frame_difference_temperatures() {
    let scene = Scene::from_toml(
        include_str!("../../sim-backend/scenes/md-small.toml"),
        "md-small",
    )
    .unwrap();
    let (_, bias) = run_on(scene, "md-protocol.mcap");
    assert!(bias < 0.0 && bias > -0.1, "bias {bias}");
}

/// The lab's whole path on the twin: rendered frames, spheres located and linked by the
/// tracker, T from the linked displacements, and the protocol on top.
#[test]
fn the_five_steps_run_on_rendered_images_through_the_tracker() {
    let scene = Scene::from_toml(
        include_str!("../../sim-backend/scenes/md-small-images.toml"),
        "md-small-images",
    )
    .unwrap();
    let (results, bias) = run_on(scene, "md-images.mcap");
    // The tracked T has the clip's localisation-noise floor taken off and the centroids that
    // jump between overlapping spheres left out (kovacs_tracking::temperature): within 3 % of
    // the exact T over the protocol's range of T on this scene, -0.3 % over this run's 52
    // clips, whose means scatter by a few per cent as the tracked spheres are a sample of the
    // 96 (the uncorrected T was about +30 %; docs/TRACKING.md). A wrong pixel size or frame
    // interval, or mislinked spheres, would put it far outside this band.
    assert!(bias.abs() < 0.05, "bias {bias}");
    assert_eq!(results.kovacs.len(), 1);
}
