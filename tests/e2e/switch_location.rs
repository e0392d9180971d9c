//! Switch instants located in the scope trace, against the simulated truth, on a rig whose
//! shaker ramps and whose instruments are noisy.

use crate::common::{recorder, small_protocol, temp_path};
use kovacs_drivers::Gamma;
use kovacs_run::Ctx;
use kovacs_run::measure::record_switches;
use kovacs_sim::{Scene, build_rig};
use std::sync::Arc;
use tokio_util::sync::CancellationToken;

fn noisy_scene() -> Scene {
    Scene::from_toml(
        include_str!("../../sim-backend/scenes/kinetic-ramp-noisy.toml"),
        "kinetic-ramp-noisy",
    )
    .unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn located_switches_are_within_a_frame_of_the_truth() {
    let scene = Arc::new(noisy_scene());
    assert!(scene.shaker.ramp_rate > 0.0 && scene.scope.noise > 0.0);
    let protocol = small_protocol();
    let frame = 1.0 / protocol.camera_fps.value();
    let path = temp_path("switches.mcap");
    let rec = recorder(&path, &protocol, &scene);
    let ctx = Ctx::new(
        protocol.acquisition(),
        protocol.seed,
        rec.clone(),
        CancellationToken::new(),
        scene.name.clone(),
    );
    let gamma_w = Gamma::new(8.5).unwrap();
    let mut worst: f64 = 0.0;
    for seed in 1..=6u64 {
        let mut rig = build_rig(scene.clone(), seed, None).unwrap();
        // A quench, then a switch to Gamma_w 0.2 s later, as in a Kovacs run.
        let series = record_switches(
            &mut rig,
            &ctx,
            "test",
            seed as u32,
            protocol.gamma_0,
            false,
            &[(0.0, protocol.gamma_s), (0.2, gamma_w)],
            protocol.relaxation.pre,
            0.3,
        )
        .await
        .unwrap();
        let truth = rig.clock.truth();
        let trigger = *truth.trigger_edges.last().unwrap();
        let changes: Vec<_> = truth.drive_changes.iter().rev().take(2).rev().collect();
        assert_eq!(changes[0].to, protocol.gamma_s.value());
        assert_eq!(changes[1].to, 8.5);
        for (located, change) in series.switches.iter().zip(&changes) {
            let true_offset = change.onset - trigger;
            let err = (located - true_offset).abs();
            worst = worst.max(err);
            assert!(
                err < frame,
                "seed {seed}: located {located} s, truth {true_offset} s (error {err} s)"
            );
        }
        // The frames' zero is the located second switch: the frame nearest t = 0 is less
        // than a frame from it.
        let nearest = series
            .t
            .iter()
            .map(|t| t.abs())
            .fold(f64::INFINITY, f64::min);
        assert!(nearest <= frame / 2.0 + 1e-9);
        // The located ramp durations are the ramp's: |dGamma| / rate.
        let ramp = (12.5 - 5.0) / scene.shaker.ramp_rate;
        assert!(
            (series.ramps[0] - ramp).abs() < frame,
            "{} vs {ramp}",
            series.ramps[0]
        );
    }
    rec.finish().await.unwrap();
    eprintln!("worst switch location error: {worst:.2e} s (one frame: {frame:.0e} s)");
}
