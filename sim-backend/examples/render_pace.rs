//! Wall time of one second of the image scene: the MD layer and a rendered frame every
//! millisecond, as the emulated Phantom asks for in real time.
use kovacs_rig::{Camera, CameraTrigger, Clock, Drive, Gamma, Hertz, Shaker};
use kovacs_sim::{Scene, build_rig};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn main() {
    let scene = Scene::load(std::path::Path::new(
        "sim-backend/scenes/md-small-images.toml",
    ))
    .unwrap();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .unwrap();
    rt.block_on(async {
        let mut rig = build_rig(Arc::new(scene), 1, None).unwrap();
        rig.shaker
            .set_drive(Drive {
                gamma: Gamma::new(12.5).unwrap(),
                frequency: Hertz::new(643.217).unwrap(),
            })
            .await
            .unwrap();
        rig.clock.sleep(Duration::from_secs_f64(0.5)).await.unwrap();
        let t = Instant::now();
        rig.clock.sleep(Duration::from_secs_f64(1.0)).await.unwrap();
        let md = t.elapsed().as_secs_f64();
        rig.camera.start(Hertz::new(1000.0).unwrap()).await.unwrap();
        rig.trigger.fire().await.unwrap();
        let t = Instant::now();
        rig.clock.sleep(Duration::from_secs_f64(1.0)).await.unwrap();
        let clip = rig.camera.stop().await.unwrap();
        println!(
            "1 s of MD: {md:.3} s wall; 1 s with {} rendered frames: {:.3} s wall",
            clip.frames.len(),
            t.elapsed().as_secs_f64()
        );
    });
}
