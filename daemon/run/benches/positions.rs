//! Recording the lab's positions: 4711 spheres per frame at 1000 fps must be written faster
//! than the camera makes them. Writes clips of 1000 frames of 4711 random positions (a layer
//! in a 1024 px plate, f32 metres) through the recorder, as the analysis does after each clip,
//! and prints frames per second written (encode, queue, zstd, file) against the 1000 the
//! camera delivers.
//!
//! `cargo bench -p kovacs-run --bench positions` (`KOVACS_BENCH_FRAMES` frames, default 10000).

use kovacs_drivers::RigTime;
use kovacs_run::positions::PositionFrame;
use kovacs_run::recorder::{Recorder, RunInfo};
use rand::{Rng, SeedableRng};
use std::time::Instant;

const SPHERES: usize = 4711;
const CLIP: usize = 1000;

fn main() {
    let frames: usize = std::env::var("KOVACS_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let plate = 1024.0 * 2.50792e-4_f32;
    // One clip's frames: each sphere drifts a little from frame to frame, as tracked ones do.
    let mut x: Vec<f32> = (0..SPHERES).map(|_| rng.random::<f32>() * plate).collect();
    let mut y: Vec<f32> = (0..SPHERES).map(|_| rng.random::<f32>() * plate).collect();
    let clip: Vec<PositionFrame> = (0..CLIP)
        .map(|k| {
            for v in x.iter_mut().chain(y.iter_mut()) {
                *v += (rng.random::<f32>() - 0.5) * 1e-4;
            }
            PositionFrame {
                index: k as u64,
                t: k as f64 * 1e-3,
                x: x.clone(),
                y: y.clone(),
            }
        })
        .collect();
    let path = std::env::temp_dir().join(format!(
        "kovacs-bench-positions-{}.mcap",
        std::process::id()
    ));
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()
        .unwrap();
    let (elapsed, bytes) = runtime.block_on(async {
        let recorder = Recorder::create(
            &path,
            &RunInfo {
                run_id: "bench".into(),
                protocol_name: "bench".into(),
                protocol_toml: String::new(),
                scene_name: "lab".into(),
                scene_toml: String::new(),
                software_version: "bench".into(),
            },
        )
        .unwrap();
        let start = Instant::now();
        let mut written = 0;
        let mut realization = 0;
        while written < frames {
            let n = CLIP.min(frames - written);
            let trigger = RigTime::from_secs(realization as f64 * 10.0);
            recorder
                .positions_at(
                    realization,
                    "3-relaxation",
                    trigger,
                    [plate as f64; 2],
                    &clip[..n],
                )
                .await;
            written += n;
            realization += 1;
        }
        recorder.finish().await.unwrap();
        (
            start.elapsed().as_secs_f64(),
            std::fs::metadata(&path).unwrap().len(),
        )
    });
    let _ = std::fs::remove_file(&path);
    let raw = (frames * SPHERES * 8) as f64;
    println!(
        "positions: {frames} frames of {SPHERES} spheres in {elapsed:.2} s: {:.0} frames/s \
         ({:.1}x the camera's 1000 fps), {:.0} MB/s raw, file {:.1} MB ({:.2} of raw)",
        frames as f64 / elapsed,
        frames as f64 / elapsed / 1000.0,
        raw / elapsed / 1e6,
        bytes as f64 / 1e6,
        bytes as f64 / raw
    );
}
